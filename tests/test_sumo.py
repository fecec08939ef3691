"""End to end on SUMO: the real node drives the SUMO backend in lockstep across episodes, its bags carry the
backend and the condition, and a campaign runs against SUMO unchanged."""
import json
import math
import subprocess
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from sim_bridge.launch import NODE_BIN, run_lockstep

ROOT = Path(__file__).resolve().parents[1]
STEPS = 300


def status_values(bag_dir):
    """The key/values of every /sim/status message in the bags, in order."""
    values = []
    for path in sorted(bag_dir.glob("*.mcap")):
        with open(path, "rb") as f:
            for *_, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(["/sim/status"]):
                values.append({kv.key: kv.value for kv in msg.status[0].values})
    return values


def test_the_node_drives_sumo_for_300_lockstep_steps_across_two_episodes(domain_env, tmp_path):
    bags = tmp_path / "bags"
    bridge_args = ["--backend", "sumo", "--condition", "variable", "--seed", "0", "--episode-steps", "100",
                   "--max-steps", str(STEPS)]
    run = run_lockstep(domain_env, tmp_path, "scripted", bridge_args, node_args=["--record", str(bags)])
    bridge, node = run.bridge, run.node
    assert bridge["ticks"] == STEPS and bridge["timeouts"] == 0
    assert bridge["commands_missing"] == 0 and bridge["commands_duplicate"] == 0
    assert node["steps"] == STEPS and node["commands"] == STEPS
    ended = [e["episode"] for e in bridge["episodes"]]
    assert len(ended) >= 2 and ended == list(range(len(ended)))
    # The scripted lane keeper makes progress: the CARLA reward is mostly distance along the lane.
    assert all(e["episode_return"] > 10 * e["length"] * 0.2 for e in bridge["episodes"]), bridge["episodes"]
    status = status_values(bags)
    assert len(status) == STEPS
    assert {s["backend"] for s in status} == {"sumo"} and {s["condition"] for s in status} == {"variable"}
    assert all(math.isfinite(float(s["reward"])) for s in status)
    assert len({s["episode"] for s in status}) >= 3, "ended episodes and the one running at the end"


def test_a_campaign_runs_against_a_sumo_preset_and_a_condition(domain_env, tmp_path):
    out = tmp_path / "campaign"
    args = [NODE_BIN, "campaign", "--out", out, "--rounds", "1", "--collect-steps", "80", "--train-updates", "5",
            "--eval-episodes", "1", "--episode-steps", "40", "--configs", "debug,wide_steer",
            "--bridge-config", ROOT / "configs" / "bridge" / "sumo-grid.yaml", "--condition", "hard_rain_noon"]
    proc = subprocess.run([str(a) for a in args], env=domain_env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = (out / "rounds.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].split(",")[2:4] == ["80", "5"], rows
    assert "max_steer: 0.6" in (out / "run" / "config.yaml").read_text(), "the grid's corners take the wide range"
    for phase in ("round000_collect", "round000_eval"):
        config = json.loads((out / "logs" / f"{phase}_bridge.json").read_text())["config"]
        assert (config["backend"], config["scenario"], config["condition"]) == ("sumo", "urban-grid", "hard_rain_noon")
