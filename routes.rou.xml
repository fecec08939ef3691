<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-17 10:09:11.935449 by Eclipse SUMO random_trips.py v1.28.0
<configuration>
    <net-file value="/tmp/pytest-of-root/pytest-34/nets0/left_hand.net.xml"/>
    <output-trip-file value="/tmp/sim_bridge_sumo_q4wxbb6o/trips-2.xml"/>
    <trip-attributes value="departLane=&quot;best&quot; departSpeed=&quot;max&quot;"/>
    <vehicle-class value="passenger"/>
    <seed value="2"/>
    <end value="132.0"/>
    <insertion-density value="30.0"/>
</configuration>
-->

<!-- generated on 2026-12-17T10:09:11.915001+00:00 by Eclipse SUMO duarouter 1.28.0
<duarouterConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/duarouterConfiguration.xsd">

    <input>
        <net-file value="/tmp/pytest-of-root/pytest-34/nets0/left_hand.net.xml"/>
        <route-files value="/tmp/sim_bridge_sumo_q4wxbb6o/trips-2.xml"/>
    </input>

    <output>
        <output-file value="routes.rou.xml"/>
        <alternatives-output value="NUL"/>
    </output>

    <report>
        <no-warnings value="true"/>
        <ignore-errors value="true"/>
        <no-step-log value="true"/>
    </report>

</duarouterConfiguration>
-->

<routes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/routes_file.xsd">
    <vType id="passenger" vClass="passenger"/>
    <vehicle id="0" type="passenger" depart="0.00" departLane="best" departSpeed="max">
        <route edges="C2B2"/>
    </vehicle>
    <vehicle id="1" type="passenger" depart="18.96" departLane="best" departSpeed="max">
        <route edges="A0B0 B0B1 B1A1 A1A0"/>
    </vehicle>
    <vehicle id="2" type="passenger" depart="37.92" departLane="best" departSpeed="max">
        <route edges="C1C0 C0B0"/>
    </vehicle>
    <vehicle id="3" type="passenger" depart="56.88" departLane="best" departSpeed="max">
        <route edges="B2C2 C2C1 C1C0 C0B0 B0A0"/>
    </vehicle>
    <vehicle id="4" type="passenger" depart="75.83" departLane="best" departSpeed="max">
        <route edges="B2A2"/>
    </vehicle>
    <vehicle id="5" type="passenger" depart="94.79" departLane="best" departSpeed="max">
        <route edges="B1C1 C1C0 C0B0 B0A0 A0A1 A1A2"/>
    </vehicle>
    <vehicle id="6" type="passenger" depart="113.75" departLane="best" departSpeed="max">
        <route edges="B1A1 A1A0 A0B0 B0C0"/>
    </vehicle>
</routes>
