<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-17 11:42:48.934867 by Eclipse SUMO random_trips.py v1.28.0
<configuration>
    <net-file value="/tmp/pytest-of-root/pytest-40/nets0/spider.net.xml"/>
    <output-trip-file value="/tmp/sim_bridge_sumo_l96mi4bo/trips-7.xml"/>
    <trip-attributes value="departLane=&quot;best&quot; departSpeed=&quot;max&quot;"/>
    <vehicle-class value="passenger"/>
    <seed value="7"/>
    <end value="128.0"/>
    <insertion-density value="30.0"/>
</configuration>
-->

<!-- generated on 2026-12-17T11:42:48.902866+00:00 by Eclipse SUMO duarouter 1.28.0
<duarouterConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/duarouterConfiguration.xsd">

    <input>
        <net-file value="/tmp/pytest-of-root/pytest-40/nets0/spider.net.xml"/>
        <route-files value="/tmp/sim_bridge_sumo_l96mi4bo/trips-7.xml"/>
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
        <route edges="D3D2 D2C2 C2B2 B2A1 A1B7 B7B6"/>
    </vehicle>
    <vehicle id="1" type="passenger" depart="2.21" departLane="best" departSpeed="max">
        <route edges="F7F6 F6E6 E6D6 D6C6 C6B6 B6A1 A1B3 B3B2"/>
    </vehicle>
    <vehicle id="2" type="passenger" depart="4.42" departLane="best" departSpeed="max">
        <route edges="F1F2 F2E2 E2D2 D2C2 C2B2 B2A1 A1B5 B5C5 C5D5 D5D6"/>
    </vehicle>
    <vehicle id="3" type="passenger" depart="6.63" departLane="best" departSpeed="max">
        <route edges="B2B1 B1A1 A1B6 B6C6 C6D6 D6E6 E6E7"/>
    </vehicle>
    <vehicle id="4" type="passenger" depart="8.83" departLane="best" departSpeed="max">
        <route edges="B1B2 B2C2 C2D2 D2E2 E2E3"/>
    </vehicle>
    <vehicle id="5" type="passenger" depart="11.04" departLane="best" departSpeed="max">
        <route edges="B3A1 A1B4 B4B3"/>
    </vehicle>
    <vehicle id="6" type="passenger" depart="13.25" departLane="best" departSpeed="max">
        <route edges="E2D2 D2D3 D3E3 E3F3 F3G3 G3H3 H3H4"/>
    </vehicle>
    <vehicle id="7" type="passenger" depart="15.46" departLane="best" departSpeed="max">
        <route edges="B6A1 A1B4 B4C4 C4D4"/>
    </vehicle>
    <vehicle id="8" type="passenger" depart="17.67" departLane="best" departSpeed="max">
        <route edges="F6F5 F5G5 G5H5 H5I5 I5I4 I4H4"/>
    </vehicle>
    <vehicle id="9" type="passenger" depart="19.88" departLane="best" departSpeed="max">
        <route edges="F3F4 F4E4 E4D4 D4C4 C4B4 B4A1 A1B7 B7C7 C7D7 D7D1"/>
    </vehicle>
    <vehicle id="10" type="passenger" depart="22.09" departLane="best" departSpeed="max">
        <route edges="I6H6 H6G6 G6F6 F6E6 E6D6 D6C6 C6B6 B6B7 B7B1 B1C1"/>
    </vehicle>
    <vehicle id="11" type="passenger" depart="24.29" departLane="best" departSpeed="max">
        <route edges="H5H4 H4G4 G4F4 F4E4 E4D4 D4C4 C4B4 B4A1 A1B1 B1C1 C1D1 D1D2"/>
    </vehicle>
    <vehicle id="12" type="passenger" depart="26.50" departLane="best" departSpeed="max">
        <route edges="B7B1 B1A1 A1B5 B5C5"/>
    </vehicle>
    <vehicle id="13" type="passenger" depart="28.71" departLane="best" departSpeed="max">
        <route edges="D2D3 D3E3 E3E2 E2F2 F2G2 G2H2 H2I2"/>
    </vehicle>
    <vehicle id="14" type="passenger" depart="30.92" departLane="best" departSpeed="max">
        <route edges="C2C1 C1B1 B1B2 B2B3 B3C3 C3D3 D3E3 E3F3 F3G3"/>
    </vehicle>
    <vehicle id="15" type="passenger" depart="33.13" departLane="best" departSpeed="max">
        <route edges="F7E7 E7D7 D7D6 D6C6"/>
    </vehicle>
    <vehicle id="16" type="passenger" depart="35.34" departLane="best" departSpeed="max">
        <route edges="F1G1 G1G7 G7F7 F7E7 E7D7 D7C7 C7B7 B7B1 B1B2 B2C2"/>
    </vehicle>
    <vehicle id="17" type="passenger" depart="37.55" departLane="best" departSpeed="max">
        <route edges="B2B3 B3C3 C3D3"/>
    </vehicle>
    <vehicle id="18" type="passenger" depart="39.75" departLane="best" departSpeed="max">
        <route edges="G2G1 G1F1 F1E1 E1E2 E2D2"/>
    </vehicle>
    <vehicle id="19" type="passenger" depart="41.96" departLane="best" departSpeed="max">
        <route edges="D2E2 E2E3 E3F3 F3F4 F4E4"/>
    </vehicle>
    <vehicle id="20" type="passenger" depart="44.17" departLane="best" departSpeed="max">
        <route edges="E3E4 E4D4 D4D3 D3D2 D2C2"/>
    </vehicle>
    <vehicle id="21" type="passenger" depart="46.38" departLane="best" departSpeed="max">
        <route edges="H1H7 H7G7 G7F7 F7E7 E7D7 D7C7 C7B7 B7A1 A1B3 B3C3 C3D3 D3E3 E3F3 F3G3 G3G2"/>
    </vehicle>
    <vehicle id="22" type="passenger" depart="48.59" departLane="best" departSpeed="max">
        <route edges="C5D5 D5D4 D4D3 D3E3 E3F3 F3F2"/>
    </vehicle>
    <vehicle id="23" type="passenger" depart="50.80" departLane="best" departSpeed="max">
        <route edges="E7E6 E6F6 F6G6 G6H6 H6H5"/>
    </vehicle>
    <vehicle id="24" type="passenger" depart="53.01" departLane="best" departSpeed="max">
        <route edges="G5F5 F5E5 E5D5 D5C5 C5B5 B5A1 A1B1 B1C1 C1D1 D1D2"/>
    </vehicle>
    <vehicle id="25" type="passenger" depart="55.21" departLane="best" departSpeed="max">
        <route edges="I6I5 I5H5 H5G5 G5F5 F5E5 E5D5 D5C5 C5C4 C4B4 B4B5 B5C5"/>
    </vehicle>
    <vehicle id="26" type="passenger" depart="57.42" departLane="best" departSpeed="max">
        <route edges="E1E7 E7E6 E6F6 F6G6 G6G7"/>
    </vehicle>
    <vehicle id="27" type="passenger" depart="59.63" departLane="best" departSpeed="max">
        <route edges="B7C7 C7C6 C6C5 C5D5 D5E5 E5E6"/>
    </vehicle>
    <vehicle id="28" type="passenger" depart="61.84" departLane="best" departSpeed="max">
        <route edges="B1B2 B2C2 C2C1 C1D1 D1E1 E1F1 F1G1 G1G7"/>
    </vehicle>
    <vehicle id="29" type="passenger" depart="64.05" departLane="best" departSpeed="max">
        <route edges="G7F7 F7E7 E7D7 D7C7 C7B7 B7A1 A1B3 B3C3 C3D3 D3E3 E3F3 F3F2"/>
    </vehicle>
    <vehicle id="30" type="passenger" depart="66.26" departLane="best" departSpeed="max">
        <route edges="H6H5 H5G5 G5F5 F5E5 E5D5 D5C5 C5B5 B5A1 A1B2 B2C2 C2D2 D2E2"/>
    </vehicle>
    <vehicle id="31" type="passenger" depart="68.47" departLane="best" departSpeed="max">
        <route edges="G3F3 F3F4 F4F5"/>
    </vehicle>
    <vehicle id="32" type="passenger" depart="70.67" departLane="best" departSpeed="max">
        <route edges="F3F4 F4E4 E4E3 E3F3"/>
    </vehicle>
    <vehicle id="33" type="passenger" depart="72.88" departLane="best" departSpeed="max">
        <route edges="H4H3 H3I3 I3I4"/>
    </vehicle>
    <vehicle id="34" type="passenger" depart="75.09" departLane="best" departSpeed="max">
        <route edges="E4F4 F4F3 F3F2 F2F1 F1G1 G1G2"/>
    </vehicle>
    <vehicle id="35" type="passenger" depart="77.30" departLane="best" departSpeed="max">
        <route edges="B2B3 B3C3 C3D3 D3E3 E3F3 F3G3 G3G4"/>
    </vehicle>
    <vehicle id="36" type="passenger" depart="79.51" departLane="best" departSpeed="max">
        <route edges="F7F1 F1G1 G1G7 G7H7 H7I7 I7I1"/>
    </vehicle>
    <vehicle id="37" type="passenger" depart="81.72" departLane="best" departSpeed="max">
        <route edges="H3H2 H2G2 G2F2 F2E2 E2D2 D2D1 D1C1"/>
    </vehicle>
    <vehicle id="38" type="passenger" depart="83.93" departLane="best" departSpeed="max">
        <route edges="D6E6 E6E7 E7E1 E1F1 F1G1 G1G7"/>
    </vehicle>
    <vehicle id="39" type="passenger" depart="86.14" departLane="best" departSpeed="max">
        <route edges="A1B6 B6B5 B5C5 C5D5 D5E5 E5E4 E4D4"/>
    </vehicle>
    <vehicle id="40" type="passenger" depart="88.34" departLane="best" departSpeed="max">
        <route edges="C1C7 C7B7 B7A1 A1B5 B5C5"/>
    </vehicle>
    <vehicle id="41" type="passenger" depart="90.55" departLane="best" departSpeed="max">
        <route edges="B2B3 B3A1 A1B7 B7C7 C7D7 D7E7 E7F7 F7G7 G7G1"/>
    </vehicle>
    <vehicle id="42" type="passenger" depart="92.76" departLane="best" departSpeed="max">
        <route edges="B6B5 B5C5 C5C6 C6B6"/>
    </vehicle>
    <vehicle id="43" type="passenger" depart="94.97" departLane="best" departSpeed="max">
        <route edges="D7C7 C7C1 C1D1 D1D7 D7E7 E7F7 F7G7 G7H7 H7H6 H6G6"/>
    </vehicle>
    <vehicle id="44" type="passenger" depart="97.18" departLane="best" departSpeed="max">
        <route edges="B3C3 C3D3 D3E3 E3E2"/>
    </vehicle>
    <vehicle id="45" type="passenger" depart="99.39" departLane="best" departSpeed="max">
        <route edges="F2E2 E2D2 D2C2 C2B2 B2A1 A1B6 B6C6 C6D6 D6E6 E6F6 F6G6 G6H6 H6H7"/>
    </vehicle>
    <vehicle id="46" type="passenger" depart="101.60" departLane="best" departSpeed="max">
        <route edges="H3G3 G3G4 G4G5 G5H5 H5H6"/>
    </vehicle>
    <vehicle id="47" type="passenger" depart="103.80" departLane="best" departSpeed="max">
        <route edges="C7D7 D7D1 D1E1 E1E7"/>
    </vehicle>
    <vehicle id="48" type="passenger" depart="106.01" departLane="best" departSpeed="max">
        <route edges="D5D4 D4C4 C4C5 C5C6 C6D6 D6E6 E6F6 F6G6 G6H6 H6I6"/>
    </vehicle>
    <vehicle id="49" type="passenger" depart="108.22" departLane="best" departSpeed="max">
        <route edges="I4I5 I5H5 H5G5 G5F5 F5E5 E5D5 D5C5 C5B5 B5A1 A1B7 B7B6"/>
    </vehicle>
    <vehicle id="50" type="passenger" depart="110.43" departLane="best" departSpeed="max">
        <route edges="C2B2 B2A1 A1B6 B6C6 C6C5 C5B5"/>
    </vehicle>
    <vehicle id="51" type="passenger" depart="112.64" departLane="best" departSpeed="max">
        <route edges="C5C4 C4B4 B4B5 B5C5 C5D5 D5E5 E5E4"/>
    </vehicle>
    <vehicle id="52" type="passenger" depart="114.85" departLane="best" departSpeed="max">
        <route edges="F4E4 E4D4 D4C4 C4C5 C5C6 C6D6"/>
    </vehicle>
    <vehicle id="53" type="passenger" depart="117.06" departLane="best" departSpeed="max">
        <route edges="A1B1 B1C1 C1D1 D1E1 E1E7"/>
    </vehicle>
    <vehicle id="54" type="passenger" depart="119.26" departLane="best" departSpeed="max">
        <route edges="D5E5 E5E4 E4E3 E3E2 E2F2 F2G2"/>
    </vehicle>
    <vehicle id="55" type="passenger" depart="121.47" departLane="best" departSpeed="max">
        <route edges="I4I3 I3H3 H3G3 G3G2 G2H2"/>
    </vehicle>
    <vehicle id="56" type="passenger" depart="123.68" departLane="best" departSpeed="max">
        <route edges="E7D7 D7D6 D6D5 D5E5 E5F5 F5G5"/>
    </vehicle>
    <vehicle id="57" type="passenger" depart="125.89" departLane="best" departSpeed="max">
        <route edges="G2F2 F2E2 E2D2 D2C2 C2B2 B2B1"/>
    </vehicle>
</routes>
