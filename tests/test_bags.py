"""Bags recorded by the node: read by independent readers, as files and as rosbag2 bag folders, recovered after
SIGKILL, rejected when broken, and turned back into the exact steps the bridge published."""
import json
import math
import re
import shutil
import signal
import subprocess
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import FIXTURE_STEPS as STEPS
from conftest import next_domain_env
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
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


def counts_with_rosbag2_reader(folder):
    """Per-topic counts of a bag folder read as rosbag2 reads it: its metadata.yaml, then the files it lists. The
    reader matches each file's channels to the metadata's topics by name, type and QoS, so a metadata QoS that
    differs from the channel's would read no messages on that topic."""
    typestore = get_typestore(Stores.ROS2_KILTED)
    counts = Counter()
    with Reader(folder) as reader:
        for connection, _, raw in reader.messages():
            typestore.deserialize_cdr(raw, connection.msgtype)
            counts[connection.topic] += 1
        assert reader.message_count == sum(counts.values())
        assert {topic: info.msgcount for topic, info in reader.topics.items() if info.msgcount} == dict(counts)
    return counts


def metadata_of(folder):
    return yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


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


def test_a_split_recording_is_a_rosbag2_bag_folder_that_opens_while_recording_and_after(tmp_path):
    """`drive --record DIR` splitting every 0.3 s: DIR opens as a rosbag2 bag (rosbags' Reader on its metadata.yaml)
    as soon as its first files are closed, and after a clean stop it reads every message the node recorded, as
    many per topic as the MCAP reader finds in the files; `bag check` and `bag info` take the folder."""
    env = next_domain_env()
    bags = tmp_path / "bags"
    node = start_node(env, tmp_path, "--policy", "scripted", "--record", bags, "--split-minutes", str(0.3 / 60),
                      "--flush-interval", "0.1")
    bridge = start_bridge(env, tmp_path, "--max-steps", "100000")
    try:
        deadline = time.monotonic() + 120
        while not two_files_closed_with_frames(bags):
            assert time.monotonic() < deadline, f"no two files closed with frames:\n{node.output()[-2000:]}"
            assert node.popen.poll() is None, node.output()[-2000:]
            time.sleep(0.1)
        # Mid-recording: the files closed so far, whole, while the node writes the next one.
        while_recording = counts_with_rosbag2_reader(bags)
        assert while_recording["/ego/camera/image_raw"] > 0, while_recording
    finally:
        bridge.stop()
        assert node.stop() == 0, node.output()[-2000:]
    summary = json.loads(node.summary_path.read_text())
    files = [Path(b) for b in summary["bags"]]
    assert len(files) >= 3 and all(f.parent == bags for f in files), files
    metadata = metadata_of(bags)
    assert metadata["version"] == 9 and metadata["storage_identifier"] == "mcap"
    assert metadata["relative_file_paths"] == [f.name for f in files] == [f["path"] for f in metadata["files"]]
    assert metadata["compression_mode"] == "" and metadata["compression_format"] == ""
    assert metadata["custom_data"]["policy"] == "scripted"
    counts = counts_with_rosbag2_reader(bags)
    assert counts == counts_with_mcap_ros2(files)
    assert sum(counts.values()) == metadata["message_count"] == summary["recorded_messages"]
    assert sum(counts.values()) > sum(while_recording.values())
    assert summary["record_dropped"] == 0 and summary["record_errors"] == 0, summary
    for topic in metadata["topics_with_message_count"]:
        assert topic["message_count"] == counts[topic["topic_metadata"]["name"]], topic
        assert topic["topic_metadata"]["serialization_format"] == "cdr"
    reliability = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"][0]["reliability"]
                   for t in metadata["topics_with_message_count"]}
    assert reliability["/clock"] == "best_effort" and reliability["/ego/camera/image_raw"] == "reliable"

    check = subprocess.run([NODE_BIN, "bag", "check", bags], capture_output=True, text=True, timeout=120)
    assert check.returncode == 0, check.stderr
    assert check.stdout.splitlines() == [f"ok {f}" for f in files] + [f"ok {bags}"], check.stdout
    info = subprocess.run([NODE_BIN, "bag", "info", bags], capture_output=True, text=True, timeout=120)
    assert info.returncode == 0, info.stderr
    assert [line.split()[1] for line in info.stdout.splitlines() if line.startswith("file:")] == [str(f) for f in files]


def two_files_closed_with_frames(folder):
    """Whether the folder's metadata.yaml lists two files or more, and camera frames among them (the simulator's
    first ticks can come after the first splits)."""
    if not (folder / "metadata.yaml").exists():
        return False
    metadata = metadata_of(folder)
    frames = sum(t["message_count"] for t in metadata["topics_with_message_count"]
                 if t["topic_metadata"]["name"] == "/ego/camera/image_raw")
    return len(metadata["files"]) >= 2 and frames > 0


def test_recording_into_a_folder_that_holds_a_bag_is_refused(fixture_run, tmp_path):
    """A bag folder's metadata.yaml describes one recording: `drive --record` and `record --out` refuse a folder
    that already holds one, with one line, and leave it as it was."""
    out, _ = fixture_run
    earlier = tmp_path / "earlier"
    shutil.copytree(out / "bags", earlier)
    before = sorted(p.name for p in earlier.iterdir())
    assert "metadata.yaml" in before
    env = next_domain_env()
    for command in (["drive", "--policy", "scripted", "--record", earlier, "--max-steps", "1"],
                    ["record", "--out", earlier, "--duration", "1"]):
        proc = subprocess.run([NODE_BIN, *command], env=env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 1, (command, proc.returncode, proc.stderr)
        assert proc.stderr.strip().splitlines() == [
            f"sf-rssm: error: {earlier}: already holds metadata.yaml and a .mcap file; a bag folder holds one "
            "recording, so give a new folder"], proc.stderr
    assert sorted(p.name for p in earlier.iterdir()) == before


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


def test_sigkill_then_recover_keeps_every_step_the_recorder_had_before_its_last_flush(tmp_path):
    env = next_domain_env()
    bags = tmp_path / "bags"
    node = start_node(env, tmp_path, "--policy", "scripted", "--record", bags, "--progress-every", "0.25")
    bridge = start_bridge(env, tmp_path, "--max-steps", "100000", "--command-timeout", "0.2", "--dump-steps",
                          tmp_path / "published.npz")
    try:
        # Drive until the node has answered 80 steps, however slow the machine starts, then a second and a half more.
        deadline = time.monotonic() + 120
        while steps_answered(node.output()) < 80:
            assert time.monotonic() < deadline, f"the node answered too few steps:\n{node.output()[-2000:]}"
            time.sleep(0.25)
        time.sleep(1.5)
        # The file grows when the recorder hands a chunk to the OS, at least once a flush interval (1 s; it checks
        # at every write). Two flushes, no further apart than that plus its half-interval idle tick, and the kill
        # just after the second: whatever reached the writer before the first is then on disk.
        (recording,) = bags.glob("*.mcap")
        flushes_ns = [wait_for_growth(recording, node) for _ in range(2)]
        apart = (flushes_ns[1] - flushes_ns[0]) / 1e9
        assert apart <= 1.5, f"the recorder flushed {apart:.2f} s apart"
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
    # Events, not the machine's speed, say which steps reached the writer: the node hands a step's messages over in
    # the loop turn that sends its command, and reads the next step only in a later turn; so the bridge publishing
    # step s + 2 (after the command for s + 1) means step s was queued, and queued before the first flush means it
    # was written before the second.
    published = np.load(tmp_path / "published.npz")
    queued_before_first_flush = published["stamp"][:-2][published["wall_ns"][2:] < flushes_ns[0]]
    assert len(queued_before_first_flush) > 50, "seconds of lockstep driving before the kill"
    assert stamps == [round(i * 0.2e9) for i in range(len(stamps))], "no hole before the cut"
    missing = sorted(set(queued_before_first_flush.tolist()) - set(stamps))
    assert not missing, f"{len(missing)} steps queued before the recorder's next-to-last flush are lost"
    check = subprocess.run([NODE_BIN, "bag", "check", recovered], capture_output=True, text=True, timeout=60)
    assert check.returncode == 0, check.stderr

    # The folder: cut off, no file closed whole, so no metadata.yaml yet; recovered, a bag folder rosbags opens.
    check = subprocess.run([NODE_BIN, "bag", "check", bags], capture_output=True, text=True, timeout=60)
    assert check.returncode == 1 and "cut off while recording" in check.stderr, check.stderr
    folder = tmp_path / "recovered_bags"
    proc = subprocess.run([NODE_BIN, "bag", "recover", bags, folder], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in folder.iterdir()) == sorted([cut.name, "metadata.yaml"])
    assert counts_with_rosbag2_reader(folder) == counts
    check = subprocess.run([NODE_BIN, "bag", "check", folder], capture_output=True, text=True, timeout=60)
    assert check.returncode == 0, check.stderr


def wait_for_growth(path, node, timeout=60):
    """Waits for the file to grow; returns when it did (time.time_ns, the bridge's clock for its publish times)."""
    size, deadline = path.stat().st_size, time.monotonic() + timeout
    while path.stat().st_size == size:
        assert time.monotonic() < deadline, f"the recorder never flushed:\n{node.output()[-2000:]}"
        time.sleep(0.002)
    return time.time_ns()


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
    ("missing", "missing.mcap: no such file or folder"),
    ("folder_without_bags", "a folder without .mcap files, not a bag"),
])
def test_broken_files_give_one_clear_line_and_a_nonzero_exit(fixture_run, tmp_path, kind, expected):
    out, _ = fixture_run
    path = tmp_path / f"{kind}.mcap"
    if kind == "folder_without_bags":
        path = folder_without_bags(tmp_path)
    elif kind == "empty":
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


def folder_without_bags(tmp_path):
    path = tmp_path / "not_bags"
    path.mkdir()
    (path / "notes.txt").write_text("no bag here\n")
    return path


@pytest.mark.parametrize("kind", ["missing", "folder_without_bags"])
def test_every_bag_tool_and_training_name_a_bad_path_in_one_line(tmp_path, kind):
    path = folder_without_bags(tmp_path) if kind == "folder_without_bags" else tmp_path / "missing"
    for command in (["bag", "recover", path, tmp_path / "out"], ["bag", "export", "--out", tmp_path / "npy", path],
                    ["train", "--bags", path, "--configs", "debug", "--out", tmp_path / "run"]):
        proc = subprocess.run([NODE_BIN, *command], capture_output=True, text=True, timeout=60)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 1 and len(lines) == 1 and str(path) in lines[0], (command, proc.stderr)
        assert "os error" not in lines[0], lines
