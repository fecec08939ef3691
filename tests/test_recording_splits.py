"""A recording split into many files reads back as one stream: the same steps and the same episodes as the same
drive unsplit, none lost where a step's parts straddle a split (rosbag2 reads a split bag's files as one)."""
import subprocess

import numpy as np
from conftest import next_domain_env
from mcap.reader import make_reader
from mcap.writer import Writer
from sim_bridge.launch import NODE_BIN, run_lockstep

STEPS, EPISODE_STEPS = 240, 60
ARRAYS = ("images", "actions", "rewards", "is_first", "is_last", "is_terminal", "stamps", "episodes", "steps")


def merge_into_one_file(files, path):
    """The same messages in the same order, in one MCAP file written by the mcap library (not the node)."""
    with open(path, "wb") as out:
        writer = Writer(out)
        writer.start(profile="ros2", library="test: merged")
        schemas, channels, metadata = {}, {}, None
        for file in files:
            with open(file, "rb") as f:
                reader = make_reader(f)
                for record in reader.iter_metadata():
                    if record.name == "sf_rssm" and metadata is None:
                        metadata = dict(record.metadata)
                for schema, channel, message in reader.iter_messages(log_time_order=False):
                    if schema.name not in schemas:
                        schemas[schema.name] = writer.register_schema(schema.name, schema.encoding, schema.data)
                    if channel.topic not in channels:
                        channels[channel.topic] = writer.register_channel(
                            channel.topic, channel.message_encoding, schemas[schema.name], dict(channel.metadata))
                    writer.add_message(channels[channel.topic], message.log_time, message.data,
                                       message.publish_time, message.sequence)
        writer.add_metadata("sf_rssm", metadata)
        writer.finish()


def export(bags, out):
    proc = subprocess.run([NODE_BIN, "bag", "export", "--out", out, *bags], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    return {name: np.load(out / f"{name}.npy") for name in ARRAYS}, proc.stdout


def test_a_recording_split_every_half_second_reads_as_the_same_drive_unsplit(tmp_path):
    bags = tmp_path / "bags"
    bridge_args = ["--seed", "11", "--episode-steps", str(EPISODE_STEPS), "--max-steps", str(STEPS),
                   "--dump-steps", str(tmp_path / "published.npz")]
    run_lockstep(next_domain_env(), tmp_path, "scripted", bridge_args,
                 node_args=["--record", str(bags), "--split-minutes", str(0.5 / 60)])
    files = sorted(bags.glob("*.mcap"))
    # However fast the machine, 240 lockstep steps take longer than a few half-seconds.
    assert len(files) >= 3, f"the recorder split every 0.5 s: {files}"
    merged = tmp_path / "merged.mcap"
    merge_into_one_file(files, merged)

    split, split_line = export([bags], tmp_path / "split")
    whole, whole_line = export([merged], tmp_path / "whole")
    assert split_line == whole_line.replace(str(tmp_path / "whole"), str(tmp_path / "split")), (split_line, whole_line)
    for name in ARRAYS:
        np.testing.assert_array_equal(split[name], whole[name], err_msg=name)
    # And both are what the bridge published: every step, episodes starting at the bridge's step 0 only.
    published = np.load(tmp_path / "published.npz")
    lost = len(published["stamp"]) - len(split["stamps"])
    print(f"figure split_steps_lost = {lost} ({len(files)} files)")
    assert lost == 0 and len(published["stamp"]) == STEPS
    np.testing.assert_array_equal(split["stamps"], published["stamp"])
    np.testing.assert_array_equal(split["is_first"], published["step"] == 0)
    assert split["is_first"].sum() == STEPS // EPISODE_STEPS
    assert f"exported {STEPS} steps in {STEPS // EPISODE_STEPS} episodes (0 dropped" in split_line, split_line
