"""Bags recorded by the node: read by independent readers, recovered after SIGKILL, rejected when broken,
and turned back into the exact steps the bridge published."""
import math
import re
import signal
import subprocess
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from conftest import FIXTURE_STEPS as STEPS
from conftest import next_domain_env
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader, AnyReaderError
from sim_bridge.launch import NODE_BIN, start_bridge, start_node


def bags_of(out):
    bags = sorted((out / "bags").glob("*.mcap"))
    assert bags, "the node wrote no bag"
    return bags


def counts_with_mcap_ros2(paths):
    counts = Counter()
    for path in paths:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            assert reader.get_header().profile == "ros2"
            for _, channel, _, ros_msg in reader.iter_decoded_messages():
                assert ros_msg is not None
                counts[channel.topic] += 1
    return counts


def counts_with_rosbags(paths):
    counts = Counter()
    with AnyReader([Path(p) for p in paths]) as reader:
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            counts[connection.topic] += 1
    return counts


def test_both_independent_readers_decode_every_message_and_counts_match(fixture_run):
    out, run = fixture_run
    bags = bags_of(out)
    ticks, commands = run.bridge["ticks"], run.node["commands"]
    assert ticks == STEPS and commands == STEPS
    for counts in (counts_with_mcap_ros2(bags), counts_with_rosbags(bags)):
        for topic in ("/clock", "/ego/camera/image_raw", "/ego/odom", "/sim/status"):
            assert counts[topic] == ticks, (topic, counts)
        assert counts["/ego/cmd_vel"] == commands and counts["/sf_rssm/action"] == commands, counts
        assert counts["/sf_rssm/diagnostics"] >= 1, counts
        assert sum(counts.values()) == run.node["recorded_messages"]
    assert run.node["record_dropped"] == 0


def test_bag_info_and_check_accept_the_recording(fixture_run):
    out, _ = fixture_run
    bags = [str(b) for b in bags_of(out)]
    check = subprocess.run([NODE_BIN, "bag", "check", *bags], capture_output=True, text=True, timeout=60)
    assert check.returncode == 0, check.stderr
    info = subprocess.run([NODE_BIN, "bag", "info", *bags], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    assert f"steps:      {STEPS} aligned, 0 dropped" in info.stdout, info.stdout
    assert "episodes:   3 (0 begin mid-episode)" in info.stdout, info.stdout
    assert "policy=scripted" in info.stdout and "/ego/camera/image_raw" in info.stdout


def test_dataset_round_trip_gives_back_what_the_bridge_published(fixture_run, tmp_path):
    out, _ = fixture_run
    export = tmp_path / "export"
    proc = subprocess.run([NODE_BIN, "bag", "export", "--out", export, out / "bags"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    got = {name: np.load(export / f"{name}.npy") for name in
           ("images", "actions", "rewards", "is_first", "is_last", "is_terminal", "stamps", "episodes", "steps",
            "measurements", "expert")}
    truth = np.load(out / "bridge_steps.npz")
    assert len(got["images"]) == len(truth["image"]) == STEPS
    np.testing.assert_array_equal(got["stamps"], truth["stamp"])
    np.testing.assert_array_equal(got["images"], truth["image"])
    np.testing.assert_array_equal(got["rewards"], truth["reward"].astype(np.float32))
    np.testing.assert_array_equal(got["episodes"], truth["episode"])
    np.testing.assert_array_equal(got["steps"], truth["step"])
    np.testing.assert_array_equal(got["is_first"], truth["step"] == 0)
    np.testing.assert_array_equal(got["is_last"], truth["terminated"] | truth["truncated"])
    np.testing.assert_array_equal(got["is_terminal"], truth["terminated"])
    assert got["is_first"].sum() == 3 and got["is_last"].sum() == 2
    # The status's lane geometry and the privileged expert's proposal, as the trainer reads them.
    np.testing.assert_allclose(got["measurements"][:, 1], truth["lane_offset"], atol=1e-5)
    np.testing.assert_allclose(got["measurements"][:, 2], truth["heading_error"], atol=1e-6)
    np.testing.assert_allclose(got["expert"], np.stack([truth["expert_accel"], truth["expert_steer"]], 1), atol=1e-5)
    assert np.isfinite(got["expert"]).all(), "highway-env's expert labels every step"
    # Actions: the bridge inverts the command mapping, so its applied controls are the actions in physical units.
    applied = ~np.isnan(truth["accel"])
    np.testing.assert_allclose(got["actions"][applied, 1], truth["accel"][applied] / 5.0, atol=1e-5)
    np.testing.assert_allclose(got["actions"][applied, 0], truth["steer"][applied] / (math.pi / 4), atol=1e-5)
    assert (~applied).sum() == 2, "only the two final ticks of an episode apply no control"


def test_sigkill_then_recover_keeps_all_but_the_last_second(tmp_path):
    env = next_domain_env()
    bags = tmp_path / "bags"
    node = start_node(env, tmp_path, "--policy", "scripted", "--record", bags, "--progress-every", "0.25")
    bridge = start_bridge(env, tmp_path, "--max-steps", "100000", "--command-timeout", "0.2", "--dump-steps",
                          tmp_path / "published.npz")
    try:
        # Drive until the node has answered 80 steps, however slow the machine starts, then a second and a half
        # more: the steps of the last second before the kill may be lost, the 50 before it must not.
        deadline = time.monotonic() + 120
        while steps_answered(node.output()) < 80:
            assert time.monotonic() < deadline, f"the node answered too few steps:\n{node.output()[-2000:]}"
            time.sleep(0.25)
        time.sleep(1.5)
        killed_at_ns = time.time_ns()
        node.popen.send_signal(signal.SIGKILL)
        node.popen.wait(timeout=10)
    finally:
        bridge.stop()
        node.stop()
    (cut,) = sorted(bags.glob("*.mcap"))
    # What a crash leaves: the independent readers refuse the file, the bag tools say why.
    with pytest.raises(AnyReaderError, match="magic"):
        counts_with_rosbags([cut])
    info = subprocess.run([NODE_BIN, "bag", "info", cut], capture_output=True, text=True, timeout=60)
    assert info.returncode == 1 and "cut off while recording" in info.stderr, info.stderr

    recovered = tmp_path / "recovered.mcap"
    proc = subprocess.run([NODE_BIN, "bag", "recover", cut, recovered], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "recovered" in proc.stdout
    counts = counts_with_rosbags([recovered])
    assert counts == counts_with_mcap_ros2([recovered])
    stamps = []
    with open(recovered, "rb") as f:
        for _, channel, _, ros_msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if channel.topic == "/ego/camera/image_raw":
                stamps.append(ros_msg.header.stamp.sec * 10**9 + ros_msg.header.stamp.nanosec)
    published = np.load(tmp_path / "published.npz")
    before_last_second = published["stamp"][published["wall_ns"] < killed_at_ns - 1e9]
    assert len(before_last_second) > 50, "seconds of lockstep driving before the kill"
    assert stamps == [round(i * 0.2e9) for i in range(len(stamps))], "no hole before the cut"
    missing = sorted(set(before_last_second.tolist()) - set(stamps))
    assert not missing, f"{len(missing)} steps published more than a second before the kill are lost"
    check = subprocess.run([NODE_BIN, "bag", "check", recovered], capture_output=True, text=True, timeout=60)
    assert check.returncode == 0, check.stderr


def steps_answered(node_log):
    """The step count of the node's last progress line (`[sf-rssm] N steps, ...`)."""
    counts = re.findall(r"\[sf-rssm\] (\d+) steps,", node_log)
    return int(counts[-1]) if counts else 0


def write_wrong_profile(path):
    from mcap.writer import Writer
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="test")
        writer.finish()


@pytest.mark.parametrize("kind,expected", [
    ("empty", "empty file, not an MCAP bag"),
    ("garbage", "not an MCAP file (bad magic bytes)"),
    ("truncated", "cut off while recording"),
    ("wrong_profile", 'MCAP profile is "", not "ros2"'),
    ("missing", "cannot read"),
])
def test_broken_files_give_one_clear_line_and_a_nonzero_exit(fixture_run, tmp_path, kind, expected):
    out, _ = fixture_run
    path = tmp_path / f"{kind}.mcap"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "garbage":
        path.write_bytes(b"this is not a bag\n" * 100)
    elif kind == "truncated":
        good = bags_of(out)[0].read_bytes()
        path.write_bytes(good[: len(good) // 2])
    elif kind == "wrong_profile":
        write_wrong_profile(path)
    for tool in ("info", "check"):
        proc = subprocess.run([NODE_BIN, "bag", tool, path], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 1, (tool, proc.returncode, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0], (tool, proc.stderr)
        assert "panicked" not in proc.stderr
