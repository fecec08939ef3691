"""The learned driver end to end: a debug campaign on highway-env, curiosity on the wire, the model's
prediction, and hot reload of a newer checkpoint without a missed step."""
import json
import math
import subprocess

import pytest
from conftest import next_domain_env
from diagnostic_msgs.msg import DiagnosticArray
from rclpy_peer import RclpyPeer
from rosbags.rosbag2 import Reader
from sensor_msgs.msg import Image
from sim_bridge.launch import NODE_BIN, start_bridge, start_node
from std_msgs.msg import Float32


def values(array):
    return {kv.key: kv.value for kv in array.status[0].values}


def rounds_csv(out):
    lines = (out / "rounds.csv").read_text().splitlines()
    header = lines[0].split(",")
    return lines, [dict(zip(header, line.split(","))) for line in lines[1:]]


@pytest.fixture(scope="module")
def campaign_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign")
    env = next_domain_env()
    args = [NODE_BIN, "campaign", "--out", out, "--rounds", "2", "--collect-steps", "120", "--train-updates", "20",
            "--eval-episodes", "2", "--episode-steps", "60", "--configs", "debug", "--collect-condition", "randomized"]
    proc = subprocess.run([str(a) for a in args], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, args, env, proc


def test_a_debug_campaign_of_two_rounds_runs_through_collects_in_its_own_weather_and_resumes(campaign_dir):
    out, args, env, proc = campaign_dir
    rows, table = rounds_csv(out)
    assert len(table) == 2, rows
    assert [r["train_steps"] for r in table] == ["20", "40"], "updates accumulate over rounds"
    assert [r["env_steps"] for r in table] == ["120", "240"], "training sees every round's bags"
    assert [r["collector"] for r in table] == ["random", "learned"]
    assert float(table[1]["wall_s"]) > float(table[0]["wall_s"]) > 0
    assert (out / "rounds.png").read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in (out / "bags").iterdir()) == ["round_000", "round_001"]
    assert "| round | collector | env_steps |" in proc.stdout
    weather = {p.name: json.loads(p.read_text())["config"]["condition"] for p in (out / "logs").glob("*_bridge.json")}
    assert weather == {"round000_collect_bridge.json": "randomized", "round000_eval_bridge.json": "default",
                       "round001_collect_bridge.json": "randomized", "round001_eval_bridge.json": "default"}
    again = subprocess.run([str(a) for a in args], env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and again.stderr.count("already evaluated, skipping") == 2, again.stderr
    assert (out / "rounds.csv").read_text().splitlines() == rows


def test_the_learned_node_publishes_curiosity_and_its_prediction(campaign_dir, tmp_path):
    out, *_ = campaign_dir
    env = next_domain_env()
    peer = RclpyPeer(env["ROS_DOMAIN_ID"])
    curiosity = peer.subscribe(Float32, "/sf_rssm/curiosity")
    predictions = peer.subscribe(Image, "/sf_rssm/prediction")
    diagnostics = peer.subscribe(DiagnosticArray, "/sf_rssm/diagnostics")
    node = start_node(env, tmp_path, "--checkpoint", out / "run", "--greedy")
    echo = subprocess.Popen([str(NODE_BIN), "echo", "/sf_rssm/curiosity", "--count", "5", "--timeout", "120"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # Matched both ways before the first step: our side has, and the node's diagnostics reach us.
        assert peer.spin_until(lambda: peer.matched() and diagnostics, 60)
        # Driven until echo, which matches the node on its own time, has printed its five and the peer has 100.
        bridge = start_bridge(env, tmp_path, "--max-steps", "100000", "--episode-steps", "60")
        assert peer.spin_until(lambda: echo.poll() is not None and len(curiosity) >= 100, 300), bridge.output()
        assert bridge.stop() == 0, bridge.output()

        def steps():
            return int(values(diagnostics[-1])["steps"])

        # Every step's messages, the last ones still on their way, and a diagnostics message after the last step.
        peer.spin_until(lambda: len(curiosity) == len(predictions) == steps()
                        and "curiosity" in values(diagnostics[-1]), 60)
        echoed, _ = echo.communicate(timeout=60)
    finally:
        node.stop()
        peer.close()
    data = [m.data for m in curiosity]
    assert len(data) == steps() >= 100, "one curiosity value per step"
    assert all(math.isfinite(x) and x >= 0 for x in data)
    assert len(set(data)) > 10, "it changes from tick to tick (held between the slow branch's ticks)"
    assert echoed.count("data: ") == 5
    assert all(p.width == 64 and p.height == 64 and p.encoding == "rgb8" and len(p.data) == 64 * 64 * 3
               for p in predictions)
    assert len(predictions) == len(data)
    last = values(diagnostics[-1])
    assert last["checkpoint"] == "run@40" and last["policy"] == "sf_rssm"
    assert float(last["curiosity"]) >= 0 and float(last["branch_distance"]) > 0


def test_a_newer_checkpoint_is_picked_up_without_a_missed_step(campaign_dir, tmp_path):
    out, *_ = campaign_dir
    run = tmp_path / "run"
    subprocess.run(["cp", "-r", str(out / "run"), str(run)], check=True)
    env = next_domain_env()
    peer = RclpyPeer(env["ROS_DOMAIN_ID"])
    diagnostics = peer.subscribe(DiagnosticArray, "/sf_rssm/diagnostics")
    node = start_node(env, tmp_path, "--checkpoint", run)
    bridge = start_bridge(env, tmp_path, "--max-steps", "100000", "--episode-steps", "60")
    try:
        assert peer.spin_until(lambda: diagnostics and int(values(diagnostics[-1])["steps"]) > 50, 300)
        assert values(diagnostics[-1])["checkpoint"] == "run@40"
        # Train on: a newer checkpoint lands in the run while the node drives.
        proc = subprocess.run([str(NODE_BIN), "train", "--bags", str(out / "bags" / "round_000"), "--set",
                               "train.steps=45", "--resume", str(run)], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert peer.spin_until(lambda: values(diagnostics[-1])["checkpoint"] == "run@45", 120)
        steps_at_switch = int(values(diagnostics[-1])["steps"])
        assert peer.spin_until(lambda: int(values(diagnostics[-1])["steps"]) > steps_at_switch + 50, 300)
    finally:
        bridge.popen.send_signal(2)
        bridge.stop()
        node.stop()
        peer.close()
    summary = json.loads(bridge.summary_path.read_text())
    assert summary["timeouts"] == 0 and summary["commands_missing"] == 0, summary
    assert "switched to model run@45 (was run@40)" in node.output()


def test_a_campaign_prefilled_with_lane_keeper_bags_pretrains_then_learns_behaviour(fixture_run, tmp_path):
    """The design's "replay recorded bags to train": recorded lane-keeper bags make round 0, the world model
    pretrains on them before behaviour learning starts, and they stay in replay for the next round."""
    bags, _ = fixture_run
    out = tmp_path / "prefilled"
    args = [NODE_BIN, "campaign", "--out", out, "--rounds", "2", "--prefill", bags / "bags", "--pretrain-updates", "15",
            "--collect-steps", "100", "--train-updates", "10", "--eval-episodes", "2", "--episode-steps", "50",
            "--reward", "carla", "--configs", "debug"]
    proc = subprocess.run([str(a) for a in args], env=next_domain_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "round 0: prefill of 1 recorded bag files" in proc.stderr
    _, table = rounds_csv(out)
    assert [r["collector"] for r in table] == ["prefill-bags", "learned"]
    assert [r["train_steps"] for r in table] == ["25", "35"], "15 pretraining updates, then 10 a round"
    assert int(table[0]["env_steps"]) >= 190 and int(table[1]["env_steps"]) >= int(table[0]["env_steps"]) + 90
    assert all(float(r["distance_mean_m"]) > 0 and float(r["speed_mean"]) > 0 for r in table)
    assert sorted(p.name for p in (out / "bags" / "round_000").glob("*.mcap"))[0].startswith("prefill_0000_")
    with Reader(out / "bags" / "round_000") as prefill:  # the copied round is a rosbag2 bag folder too
        assert prefill.message_count > 0 and sum(1 for _ in prefill.messages()) == prefill.message_count
    rows = [json.loads(line) for line in (out / "run" / "metrics.jsonl").read_text().splitlines()]
    assert not any("actor_loss" in r for r in rows if r["step"] <= 15), "no behaviour learning while pretraining"
    assert all("actor_loss" in r for r in rows if r["step"] > 15)
    config = (out / "run" / "config.yaml").read_text()
    assert "start_after: 15" in config and "max_steer: 0.1" in config
