"""The bridge names its topics from msgs/contract.json, the file the node embeds: the names come out per role and
the message classes the bridge publishes are the types the file gives."""
import json

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from sim_bridge.contract import CONTRACT_FILE, topic, type_name


def ros_type(cls):
    """sensor_msgs.msg.Image -> sensor_msgs/msg/Image."""
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def test_the_bridges_topics_come_from_the_contract_file_per_role():
    assert topic("camera", "car7") == "/car7/camera/image_raw"
    assert topic("cmd_vel") == "/ego/cmd_vel" and topic("sim_status", "car7") == "/sim/status"
    assert set(json.loads(CONTRACT_FILE.read_text())["topics"]) == {
        "clock", "camera", "odometry", "sim_status", "cmd_vel", "action", "curiosity", "prediction", "diagnostics"}


def test_the_classes_the_bridge_uses_are_the_contracts_types():
    used = {"clock": Clock, "sim_status": DiagnosticArray, "odometry": Odometry, "camera": Image,
            "cmd_vel": TwistStamped}
    for key, cls in used.items():
        assert ros_type(cls) == type_name(key), key
