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
from diagnostic_msgs.msg import DiagnosticArray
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
STEPS = 120  # of the viewer test


@pytest.fixture(scope="module")
def learned_run(fixture_run, tmp_path_factory):
    """A debug-preset SF-RSSM trained for two updates: it publishes curiosity and predictions."""
    bags, _ = fixture_run
    out = tmp_path_factory.mktemp("foxglove_run")
    subprocess.run([str(NODE_BIN), "train", "--bags", str(bags / "bags"), "--configs", "debug", "--set",
                    "train.steps=2", "--out", str(out)], check=True, capture_output=True, timeout=300)
    return out


def served_port(proc, timeout=120):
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
    return node, served_port(node)


def connect(port):
    ws = websocket.create_connection(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], timeout=60)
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


def image_cdr(frame, key, frame_id="ego/camera"):
    """A sensor_msgs/Image as the bytes a ROS subscriber of the bridge receives: CDR little endian, zero padding."""
    out = bytearray(b"\x00\x01\x00\x00")

    def u32(value):
        out.extend(bytes(-(len(out) - 4) % 4))
        out.extend(struct.pack("<I", value))

    def string(text):
        u32(len(text) + 1)
        out.extend(text.encode() + b"\x00")

    height, width, channels = frame.shape
    out.extend(struct.pack("<iI", key // 1_000_000_000, key % 1_000_000_000))
    string(frame_id)
    u32(height)
    u32(width)
    string("rgb8")
    out.append(0)  # is_bigendian
    u32(width * channels)
    u32(frame.size)
    out.extend(frame.tobytes())
    return bytes(out)


def ros_cameras(dump):
    """{stamp: the camera message's bytes} of every tick the bridge published, from its --dump-steps record."""
    steps = np.load(dump)
    return {(key // 1_000_000_000, key % 1_000_000_000): image_cdr(frame, key)
            for key, frame in zip(steps["stamp"].tolist(), steps["image"])}


def test_a_viewer_sees_every_channel_and_the_bytes_of_the_ros_topics(learned_run, tmp_path):
    """Every camera frame the viewer gets is compared with the bytes of the bridge's ROS message for that tick (from
    its own record of what it published: an rclpy peer of the bridge hears only the ticks after it matched, none of
    120 once on a loaded machine), and the viewer's curiosity with what an rclpy subscriber of the node heard."""
    env = next_domain_env()
    peer = RclpyPeer(env["ROS_DOMAIN_ID"])
    ros_curiosity = peer.subscribe(Float32, "/sf_rssm/curiosity")
    diagnostics = peer.subscribe(DiagnosticArray, "/sf_rssm/diagnostics")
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
        # The node's publishers match the peer before the first step: its diagnostics reach us.
        assert peer.spin_until(lambda: peer.matched() and diagnostics, 60)
        bridge = start_bridge(env, tmp_path, "--max-steps", str(STEPS), "--episode-steps", str(STEPS // 3),
                              "--dump-steps", tmp_path / "published.npz")
        assert peer.spin_until(lambda: bridge.popen.poll() is not None, 300), bridge.output()
        # The last steps' messages, still on their way to the viewer and the peer.
        peer.spin_until(lambda: len(ros_curiosity) >= STEPS and all(len(r) >= STEPS for r in received.values()), 60)
        assert bridge.stop() == 0
    finally:
        if ws:
            ws.close()
        node.stop()
        peer.close()
    ros_camera = ros_cameras(tmp_path / "published.npz")
    frames = received["/ego/camera/image_raw"]
    assert len(frames) == STEPS == len(ros_camera), (len(frames), len(ros_camera))
    assert all(frame == ros_camera[stamp_of(frame)] for frame in frames), "a camera frame differs from the ROS one"
    curiosity = [struct.unpack_from("<f", c, 4)[0] for c in received["/sf_rssm/curiosity"]]
    ros_curiosity = [m.data for m in ros_curiosity]
    assert len(curiosity) == STEPS and curiosity == ros_curiosity, (curiosity[:5], ros_curiosity[:5])
    assert len(received[SCENE]) == STEPS and all(received[SCENE]), "one scene per step"
    comparisons = [deserialize_message(c, Image) for c in received[COMPARISON]]
    assert len(comparisons) == STEPS
    for comparison in comparisons:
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
        assert bridge.wait(300) == 0, bridge.output()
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
