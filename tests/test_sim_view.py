"""`sim-bridge --foxglove`: the simulator's own view over the Foxglove WebSocket protocol. A plain WebSocket client
sees `/sim/scene` (foxglove.SceneUpdate) and `/sim/camera` (foxglove.RawImage) advertised with their protobuf
schemas; the scene holds the ego at its pose and the traffic around it, the camera the very frames the bridge
published on ROS; a bad address or a taken port is a clear error before anything runs."""
import json
import signal
import socket
import struct
import subprocess

import numpy as np
import pytest
from sim_bridge.launch import BRIDGE_BIN, start_bridge, start_node
from test_foxglove import MESSAGE_DATA, connect, next_op, served_port

ARGS = ["--scenario", "highway-fast-v0", "--seed", "3", "--episode-steps", "100", "--vehicles", "20"]
SUMO_ARGS = ["--backend", "sumo", "--scenario", "highway-ramp", "--seed", "3", "--episode-steps", "100"]
WANTED = 150  # of each channel


def fields(buf):
    """A protobuf message's fields, {number: [value]}: varints as ints, fixed64/fixed32 and length-delimited as
    bytes (enough wire format to read two foxglove messages without protobuf's runtime)."""
    out, i = {}, 0

    def varint():
        nonlocal i
        value, shift = 0, 0
        while True:
            byte = buf[i]
            i += 1
            value |= (byte & 0x7F) << shift
            shift += 7
            if byte < 0x80:
                return value

    while i < len(buf):
        key = varint()
        number, wire = key >> 3, key & 7
        if wire == 0:
            value = varint()
        else:
            size = {1: 8, 5: 4}.get(wire) or varint()
            value, i = buf[i:i + size], i + size
        out.setdefault(number, []).append(value)
    return out


def stamp_key(timestamp):
    time_fields = fields(timestamp)
    return time_fields.get(1, [0])[0] * 1_000_000_000 + time_fields.get(2, [0])[0]


# highway-env's whole road (its 20 vehicles, every tick); SUMO's vehicles near the ego, which the ramp's flows
# bring in over the first ticks (0 to 4 of them here).
@pytest.mark.parametrize("args, traffic", [(ARGS, lambda n: min(n) == 20), (SUMO_ARGS, lambda n: max(n) >= 2)],
                         ids=["highway-env", "sumo"])
def test_the_bridge_serves_every_vehicle_and_its_camera(domain_env, tmp_path, args, traffic):
    dump = tmp_path / "steps.npz"
    node = start_node(domain_env, tmp_path, "--policy", "scripted")
    # Runs until the viewer has its frames, then is stopped: a viewer that subscribed late or was dropped frames
    # by the SDK (a slow client) gets later ones instead of too few.
    bridge = start_bridge(domain_env, tmp_path, *args, "--max-steps", "100000", "--foxglove", "0",
                          "--dump-steps", dump)
    scenes, cameras = [], []
    try:
        ws = connect(served_port(bridge))
        channels = {c["topic"]: c for c in next_op(ws, "advertise")["channels"]}
        assert channels["/sim/scene"]["schemaName"] == "foxglove.SceneUpdate", channels
        assert channels["/sim/camera"]["schemaName"] == "foxglove.RawImage", channels
        assert all(c["encoding"] == "protobuf" and c["schema"] for c in channels.values()), channels
        ids = {channels[t]["id"]: t for t in ("/sim/scene", "/sim/camera")}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": i} for i in ids]}))
        while len(scenes) < WANTED or len(cameras) < WANTED:
            frame = ws.recv()
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                channel = struct.unpack_from("<I", frame, 1)[0]
                (scenes if ids[channel] == "/sim/scene" else cameras).append(fields(frame[13:]))
        ws.close()
        bridge.popen.send_signal(signal.SIGINT)
        assert bridge.wait(120) == 0, bridge.output()[-3000:]
    finally:
        bridge.stop()
        node.stop()
    steps = np.load(dump)
    row_of = {int(k): i for i, k in enumerate(steps["stamp"])}
    for camera in cameras:
        row = row_of[stamp_key(camera[1][0])]
        assert camera[4] == [b"rgb8"] and struct.unpack("<II", camera[2][0] + camera[3][0]) == (64, 64)
        assert camera[6][0] == steps["image"][row].tobytes(), "the camera as the bridge published it"
    others = []
    for scene in scenes:
        assert fields(scene[1][0])[2] == [1], "each update first clears the last tick's scene"
        entities = [fields(e) for e in scene[2]]
        assert entities[0][3] == [b"ego"] and all(e[2] == [b"map"] for e in entities)
        row = row_of[stamp_key(entities[0][1][0])]
        position = fields(fields(fields(entities[0][8][0])[1][0])[1][0])
        x, y = (struct.unpack("<d", position[k][0])[0] if k in position else 0.0 for k in (1, 2))
        assert abs(x - steps["x"][row]) < 1e-6 and abs(y - steps["y"][row]) < 1e-6, "the ego at its odometry pose"
        others.append(len(entities) - 1)
    assert traffic(others), f"the traffic around the ego, per scene: {others}"


def test_a_bad_address_or_a_taken_port_is_a_clear_error(tmp_path):
    proc = subprocess.run([BRIDGE_BIN, "--foxglove", "localhost:http"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "expected [ADDR:]PORT" in proc.stderr, proc.stderr
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = subprocess.run([BRIDGE_BIN, *ARGS, "--foxglove", str(port), "--wait-for-node", "1"],
                              capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and f"cannot serve Foxglove on 127.0.0.1:{port}" in proc.stderr, proc.stderr[-2000:]
