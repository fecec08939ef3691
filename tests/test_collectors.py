"""Collectors that scale out over ROS 2: K bridge + node pairs under their own namespaces feeding a learner that trains
meanwhile (DreamerV3's overlapped loop), a node that switches to each model the learner saves from the data it
records, and a collector on "another machine" whose data reaches the learner over DDS alone, recorded by
`sf-rssm record` and picked up by `sf-rssm train --follow`."""
import json
import math
import subprocess
import time

from conftest import next_domain_env
from mcap.reader import make_reader
from sim_bridge.launch import BRIDGE_BIN, NODE_BIN, Proc, start_bridge, start_node

# Generous for a loaded machine half as fast as this one: every wait below ends on its event long before.
EVENT_DEADLINE_S = 300

DEBUG_REPLAYED_PER_UPDATE = 4 * 16  # configs/model/debug.yaml: batch x length


def rounds_csv(out):
    lines = (out / "rounds.csv").read_text().splitlines()
    header = lines[0].split(",")
    return [dict(zip(header, line.split(","))) for line in lines[1:]]


def topics_and_namespace(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        namespace = next(m.metadata["namespace"] for m in reader.iter_metadata() if m.name == "sf_rssm")
    return topics, namespace


def test_two_collectors_under_their_own_namespaces_feed_a_learner_that_trains_meanwhile(tmp_path):
    out = tmp_path / "campaign"
    ratio = 16
    args = [NODE_BIN, "campaign", "--out", out, "--rounds", "2", "--collect-steps", "600", "--collectors", "2",
            "--collector-file-s", "3", "--train-ratio", ratio, "--eval-episodes", "1", "--episode-steps", "60",
            "--configs", "debug"]
    proc = subprocess.run([str(a) for a in args], env=next_domain_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = rounds_csv(out)
    assert [r["collector"] for r in table] == ["random", "learned x2"]
    round1 = out / "bags" / "round_001"
    for i in (0, 1):
        files = sorted((round1 / f"c{i}").glob("*.mcap"))
        assert len(files) >= 2, f"collector c{i} closed a file every 3 s: {files}"
        topics, namespace = topics_and_namespace(files[0])
        assert namespace == f"/c{i}", namespace
        assert {f"/c{i}/ego/camera/image_raw", f"/c{i}/sim/status", f"/c{i}/sf_rssm/action"} <= topics, topics
        assert not any(t.startswith(f"/c{1 - i}/") or t.startswith("/sim/") for t in topics), topics
        # Each collector drives the run's latest model; whether a save of this round reaches it before its 300
        # steps are done depends on the machine's speed (the reload itself: the test after this one).
        log = (out / "logs" / f"round001_collect_c{i}_node.log").read_text()
        assert "driving with policy sf_rssm" in log, f"c{i} did not drive the learned model:\n{log[-2000:]}"
    # Each collector's bridge played its 300 steps; training saw both collectors' bags and round 0's.
    env_steps = [int(r["env_steps"]) for r in table]
    assert env_steps[1] >= env_steps[0] + 2 * 290, env_steps
    assert int(table[1]["train_steps"]) == math.ceil(ratio * env_steps[1] / DEBUG_REPLAYED_PER_UPDATE)
    picked_up = [line for line in proc.stderr.splitlines() if "new bag files" in line]
    assert len(picked_up) >= 2, "the learner took files in while the collectors drove:\n" + proc.stderr[-3000:]


def wait_for(predicate, what, logs):
    deadline = time.monotonic() + EVENT_DEADLINE_S
    while not predicate():
        assert time.monotonic() < deadline, f"no {what} within {EVENT_DEADLINE_S} s:\n" + "\n".join(
            log()[-2000:] for log in logs)
        time.sleep(0.5)


def test_a_node_driving_a_followed_run_switches_to_the_model_trained_on_what_it_recorded(fixture_run, tmp_path):
    """Drives until the reload is seen: the learner trains on each file the node closes and saves once caught up
    with it, so a node that keeps driving must switch to a newer model."""
    fixture, _ = fixture_run
    env = next_domain_env()
    run, bags = tmp_path / "run", tmp_path / "bags"
    subprocess.run([str(NODE_BIN), "train", "--bags", str(fixture / "bags"), "--out", str(run), "--configs", "debug",
                    "--set", "train.steps=2"], check=True, capture_output=True, timeout=EVENT_DEADLINE_S)
    learner = Proc([NODE_BIN, "train", "--follow", "--resume", run, "--bags", bags, "--train-ratio", "16"],
                   env, tmp_path / "train.log")
    node = start_node(env, tmp_path, "--checkpoint", run, "--record", bags, "--split-minutes", "0.05")
    bridge = start_bridge(env, tmp_path, "--max-steps", "1000000", "--episode-steps", "100")
    try:
        wait_for(lambda: "switched to model" in node.output(), "hot reload", [node.output, learner.output])
    finally:
        bridge.stop()
        node.stop()
    assert learner.stop(timeout=60) == 0, learner.output()[-3000:]
    took_in = learner.output().count("new bag files")
    assert took_in >= 1, learner.output()[-3000:]
    progress = json.loads((run / "progress.json").read_text())
    assert progress["step"] > 2 and progress["env_steps"] > 0, progress


def test_a_collector_elsewhere_reaches_the_learner_over_dds_alone(tmp_path):
    """The collector's side writes nothing the learner reads: its topics cross DDS to `sf-rssm record`."""
    env = next_domain_env()
    recorded, run = tmp_path / "recorded", tmp_path / "run"
    learner = Proc([NODE_BIN, "train", "--follow", "--bags", recorded, "--out", run, "--configs", "debug",
                    "--train-ratio", "16"], env, tmp_path / "train.log")
    recorder = Proc([NODE_BIN, "record", "--namespace", "/far", "--out", recorded, "--split-minutes", "0.05"], env,
                    tmp_path / "record.log")
    node = start_node(env, tmp_path, "--policy", "scripted", "--namespace", "/far")
    bridge = start_bridge(env, tmp_path, "--namespace", "/far", "--max-steps", "300", "--episode-steps", "100")
    try:
        assert bridge.wait(240) == 0, bridge.output()[-2000:]
    finally:
        bridge.stop()
        node.stop()
    assert recorder.stop() == 0, recorder.output()[-2000:]
    # Caught up with all the data, a following learner saves and waits for more. The recording's files are one
    # stream: a step whose parts straddle a split is whole, so every step the bridge played is there. The last file
    # closed at the recorder's clean stop and says it is the recording's last, so the learner settles its open steps.
    def progress():
        try:
            return json.loads((run / "progress.json").read_text())
        except (OSError, ValueError):
            return {}

    def caught_up(steps):
        p = progress()
        return p.get("env_steps") == steps and p.get("step") == math.ceil(16 * steps / DEBUG_REPLAYED_PER_UPDATE)

    wait_for(lambda: caught_up(300), "learner catching up with all 300 steps", [learner.output])
    learner_rc = learner.stop(timeout=60)
    log = learner.output()
    assert learner_rc == 0, log[-3000:]
    assert caught_up(300), (progress(), log[-3000:])
    assert log.count("new bag files") >= 2, "files were taken in as they closed, not only at the end:\n" + log
    topics, namespace = topics_and_namespace(sorted(recorded.glob("*.mcap"))[0])
    assert namespace == "/far" and {"/far/ego/camera/image_raw", "/far/sim/status", "/far/sf_rssm/action"} <= topics


def test_bad_namespaces_and_collector_counts_are_refused_with_one_line(tmp_path):
    bridge = subprocess.run([str(BRIDGE_BIN), "--namespace", "c0"], capture_output=True, text=True, timeout=60)
    assert bridge.returncode == 2 and "namespace 'c0' must be empty or like /c0" in bridge.stderr, bridge.stderr
    for command in (["drive", "--namespace", "/c0/"], ["record", "--out", tmp_path, "--namespace", "/0c"],
                    ["echo", "/clock", "--namespace", "/a b"]):
        proc = subprocess.run([str(NODE_BIN), *map(str, command)], capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2 and "must be empty or like /c0" in proc.stderr, proc.stderr
    for count in ("0", "11"):
        proc = subprocess.run([str(NODE_BIN), "campaign", "--out", str(tmp_path / "c"), "--collectors", count],
                              capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2 and "--collectors" in proc.stderr, proc.stderr
    assert not (tmp_path / "c").exists()
