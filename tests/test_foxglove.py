"""Watching the node live: `sf-rssm drive --foxglove` serves every topic over the Foxglove WebSocket protocol. A plain
WebSocket client speaking the protocol's documented messages (subprotocol foxglove.sdk.v1: serverInfo, advertise,
subscribe, binary message data) sees each channel advertised with its schema and receives the ROS topics' bytes."""
import json
import re
import struct
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import websocket
from conftest import next_domain_env
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from rclpy_peer import RclpyPeer
from sensor_msgs.msg import Image
from sim_bridge.launch import NODE_BIN, start_bridge, start_node
from std_msgs.msg import Float32

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01
ROOT = Path(__file__).resolve().parents[1]
CONTRACT = {"/clock", "/ego/camera/image_raw", "/ego/odom", "/sim/status", "/ego/cmd_vel", "/sf_rssm/action",
            "/sf_rssm/curiosity", "/sf_rssm/prediction", "/sf_rssm/diagnostics"}
COMPARISON = "/sf_rssm/comparison"  # the viewer's own: camera | prediction | difference
SCENE = "/sf_rssm/scene"  # the viewer's own: the ego and its radar's lead as foxglove.SceneUpdate boxes
STEPS = 360  # of the viewer test: long enough for a loaded machine to match its ROS peer with the bridge


@pytest.fixture(scope="module")
def learned_run(fixture_run, tmp_path_factory):
    """A debug-preset SF-RSSM trained for two updates: it publishes curiosity and predictions."""
    bags, _ = fixture_run
    out = tmp_path_factory.mktemp("foxglove_run")
    subprocess.run([str(NODE_BIN), "train", "--bags", str(bags / "bags"), "--configs", "debug", "--set",
                    "train.steps=2", "--out", str(out)], check=True, capture_output=True, timeout=300)
    return out


def served_port(proc, timeout=60):
    """The port a node or bridge started with `--foxglove 127.0.0.1:0` says it serves on."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = re.search(r"serving Foxglove on ws://127\.0\.0\.1:(\d+)", proc.output())
        if found:
            return int(found.group(1))
        assert proc.popen.poll() is None, proc.output()
        time.sleep(0.1)
    raise AssertionError(f"it never said where it serves:\n{proc.output()}")


def serving_node(env, tmp_path, run):
    """The learned node serving Foxglove on a free port; returns it and the port."""
    node = start_node(env, tmp_path, "--checkpoint", run, "--greedy", "--foxglove", "127.0.0.1:0")
    return node, served_port(node, timeout=30)


def connect(port):
    ws = websocket.create_connection(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], timeout=10)
    assert ws.getsubprotocol() == SUBPROTOCOL
    return ws


def next_op(ws, op):
    """The next JSON message with this `op`, skipping the others."""
    while True:
        frame = ws.recv()
        if isinstance(frame, str) and json.loads(frame)["op"] == op:
            return json.loads(frame)


def stamp_of(cdr):
    """The header stamp of a CDR-encoded message with a header first (4-byte encapsulation, then sec, nanosec)."""
    return struct.unpack_from("<iI", cdr, 4)


def test_a_viewer_sees_every_channel_and_the_bytes_of_the_ros_topics(learned_run, tmp_path):
    env = next_domain_env()
    peer = RclpyPeer(env["ROS_DOMAIN_ID"])
    ros_camera, ros_curiosity = {}, []
    peer.node.create_subscription(Image, "/ego/camera/image_raw", lambda b: ros_camera.__setitem__(stamp_of(b), b),
                                  QoSProfile(depth=100), raw=True)
    peer.node.create_subscription(Float32, "/sf_rssm/curiosity", lambda m: ros_curiosity.append(m.data),
                                  QoSProfile(depth=100))
    node, port = serving_node(env, tmp_path, learned_run)
    ws = None
    try:
        ws = connect(port)
        assert next_op(ws, "serverInfo")["name"] == "sf-rssm"
        advertised = {c["topic"]: c for c in next_op(ws, "advertise")["channels"]}
        assert set(advertised) == CONTRACT | {COMPARISON, SCENE}
        scene = advertised.pop(SCENE)
        assert (scene["encoding"], scene["schemaName"], scene["schemaEncoding"]) == (
            "protobuf", "foxglove.SceneUpdate", "protobuf"), scene
        for channel in advertised.values():
            assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg", channel
            assert "/msg/" in channel["schemaName"] and channel["schema"].strip(), channel
        assert advertised["/ego/camera/image_raw"]["schemaName"] == "sensor_msgs/msg/Image"
        advertised[SCENE] = scene
        subscriptions = {1: "/ego/camera/image_raw", 2: "/sf_rssm/curiosity", 3: COMPARISON, 4: SCENE}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": advertised[topic]["id"]} for sid, topic in subscriptions.items()]}))
        received = {topic: [] for topic in subscriptions.values()}

        def read():
            ws.settimeout(1.0)
            while True:
                try:
                    frame = ws.recv()
                except websocket.WebSocketTimeoutException:
                    continue
                except websocket.WebSocketException:
                    return
                if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                    sid, _log_time = struct.unpack_from("<IQ", frame, 1)
                    received[subscriptions[sid]].append(frame[13:])

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        assert peer.spin_until(peer.matched, 20)
        # The peer discovers the new bridge's publishers while it runs: the first ticks may reach only the node.
        bridge = start_bridge(env, tmp_path, "--max-steps", str(STEPS), "--episode-steps", str(STEPS // 3))
        assert peer.spin_until(lambda: bridge.popen.poll() is not None, 120), bridge.output()
        peer.spin_for(1.0)
        assert bridge.stop() == 0
    finally:
        if ws:
            ws.close()
        node.stop()
        peer.close()
    frames = received["/ego/camera/image_raw"]
    pairs = [(frame, ros_camera[stamp_of(frame)]) for frame in frames if stamp_of(frame) in ros_camera]
    # A loaded machine may take seconds to match the peer with the bridge: CI runs beside a build saw 28 of 120, and
    # once none of 120; hence the longer run.
    assert len(frames) == STEPS and len(pairs) >= 10, (len(frames), len(ros_camera))
    assert all(ours == ros for ours, ros in pairs), "a viewer's camera frame differs from the ROS topic's"
    curiosity = [struct.unpack_from("<f", c, 4)[0] for c in received["/sf_rssm/curiosity"]]
    assert len(curiosity) == STEPS and curiosity == ros_curiosity, (curiosity[:5], ros_curiosity[:5])
    assert len(received[SCENE]) == STEPS and all(received[SCENE]), "one scene per step"
    comparisons = [deserialize_message(c, Image) for c in received[COMPARISON]]
    assert len(comparisons) == STEPS
    for comparison in (c for c in comparisons if (c.header.stamp.sec, c.header.stamp.nanosec) in ros_camera):
        camera = deserialize_message(ros_camera[(comparison.header.stamp.sec, comparison.header.stamp.nanosec)], Image)
        assert (comparison.width, comparison.height) == (3 * camera.width, camera.height)
        rows = np.frombuffer(bytes(comparison.data), np.uint8).reshape(camera.height, 3, camera.width * 3)
        assert np.array_equal(rows[:, 0], np.frombuffer(bytes(camera.data), np.uint8).reshape(camera.height, -1))
        difference = np.abs(rows[:, 0].astype(int) - rows[:, 1].astype(int))
        assert np.array_equal(rows[:, 2], difference), "the third frame is camera minus prediction"


GARBAGE_TEXT_FRAMES = 6


def test_garbage_and_unknown_channels_are_refused_and_the_node_drives_on(learned_run, tmp_path):
    env = next_domain_env()
    node, port = serving_node(env, tmp_path, learned_run)
    ws = None
    try:
        ws = connect(port)
        next_op(ws, "advertise")
        ws.send_binary(bytes(range(256)) * 4)
        for _ in range(GARBAGE_TEXT_FRAMES):
            ws.send("{not json")
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": 99999}]}))
        errors = [next_op(ws, "status") for _ in range(2 + GARBAGE_TEXT_FRAMES)]
        assert all(e["level"] == 2 for e in errors), errors
        assert any("99999" in e["message"] for e in errors), errors
        bridge = start_bridge(env, tmp_path, "--max-steps", "30", "--episode-steps", "30", name="after_garbage")
        assert bridge.wait(120) == 0, bridge.output()
    finally:
        if ws:
            ws.close()
        node.stop()
    summary = json.loads(bridge.summary_path.read_text())
    assert summary["commands_missing"] == 0 and summary["timeouts"] == 0, summary
    # The node says so in its log, the first time and then at powers of two, not once per frame.
    invalid = [line for line in node.output().splitlines() if "foxglove error: Invalid message" in line]
    assert 1 <= len(invalid) <= 3, invalid


def test_the_shipped_layout_shows_only_contract_topics():
    layout = json.loads((ROOT / "configs" / "foxglove" / "sf_rssm.json").read_text())
    shown = re.findall(r'"(/[a-z_/]+)(?:[.\[][^"]*)?"', json.dumps(layout["configById"]))
    assert {"/ego/camera/image_raw", "/sf_rssm/prediction", "/sf_rssm/curiosity", "/sf_rssm/diagnostics"} <= set(shown)
    assert set(shown) <= CONTRACT | {COMPARISON, SCENE}, set(shown) - CONTRACT

    def panels(node):
        return [node] if isinstance(node, str) else panels(node["first"]) + panels(node["second"])

    assert sorted(panels(layout["layout"])) == sorted(layout["configById"]), "every panel placed once"
