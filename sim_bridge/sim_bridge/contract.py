"""The topic contract shared with the node: names and types from `msgs/contract.json`, the file the node's
`msgs::contract` embeds, so both sides name every topic from one place."""
import json
from pathlib import Path

CONTRACT_FILE = Path(__file__).resolve().parents[2] / "msgs" / "contract.json"


def _load():
    try:
        return json.loads(CONTRACT_FILE.read_text())["topics"]
    except (OSError, ValueError, KeyError) as e:
        raise RuntimeError(f"cannot read the topic contract {CONTRACT_FILE} (sim_bridge runs from the sf-rssm "
                           f"checkout, installed with pip install -e): {e}") from e


_TOPICS = _load()


def topic(key, role="ego", namespace=""):
    """The name of contract topic `key` (clock, camera, odometry, sim_status, cmd_vel, action, curiosity,
    prediction, diagnostics) for the ego's `role`, under the ROS `namespace` (e.g. /c0; empty: none), as the
    node's `msgs::contract::Topics::in_namespace` names it."""
    return namespace + _TOPICS[key]["name"].replace("{role}", role)


def type_name(key):
    """The ROS type of contract topic `key`, e.g. sensor_msgs/msg/Image."""
    return _TOPICS[key]["type"]
