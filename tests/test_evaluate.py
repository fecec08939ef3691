"""`sf-rssm evaluate`: the lane keeper and random scored on 3 scenarios x 2 conditions through the real bridge and
node, written as a Markdown table, JSON and a PNG; bad requests refused before anything drives."""
import json
import subprocess

import pytest
from conftest import next_domain_env
from sim_bridge.launch import NODE_BIN

SCENARIOS = ["highway-fast-v0", "roundabout-v0", "sumo:highway-ramp"]
CONDITIONS = ["default", "hard_rain_noon"]


def evaluate(out, *args, env=None):
    return subprocess.run([str(NODE_BIN), "evaluate", "--out", str(out), *args], capture_output=True, text=True,
                          timeout=900, env=env)


def test_the_lane_keeper_and_random_are_scored_on_every_scenario_and_condition(tmp_path):
    proc = evaluate(tmp_path, "--policies", "scripted,random", "--scenarios", ",".join(SCENARIOS),
                    "--conditions", ",".join(CONDITIONS), "--episodes", "2", "--episode-steps", "30",
                    env=next_domain_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    scores = json.loads((tmp_path / "evaluation.json").read_text())
    cells = {(s["scenario"], s["condition"], s["policy"]) for s in scores}
    assert cells == {(s, c, p) for s in SCENARIOS for c in CONDITIONS for p in ("scripted", "random")}
    assert all(s["episodes"] == 2 and len(s["carla_returns"]) == 2 for s in scores)
    # Each score names its cell's bridge summary, which holds that cell's episodes and condition.
    for s in scores:
        summary = json.loads((tmp_path / s["summary"]).read_text())
        assert [e["carla_return"] for e in summary["episodes"]] == pytest.approx(s["carla_returns"])
        assert summary["config"]["condition"] == s["condition"]
    by = {(s["scenario"], s["condition"], s["policy"]): s for s in scores}
    for condition in CONDITIONS:
        # On the motorway the lane keeper drives on where uniform random steering leaves the road.
        keeper, random = by["highway-fast-v0", condition, "scripted"], by["highway-fast-v0", condition, "random"]
        assert keeper["distance_m"] > random["distance_m"] and keeper["offroad"] < random["offroad"] + 1
        assert keeper["carla_return_mean"] > random["carla_return_mean"]
    table = (tmp_path / "evaluation.md").read_text().splitlines()
    assert len(table) == 2 + len(scores) and table[0].startswith("| scenario | condition | policy |")
    assert any("| sumo:highway-ramp | hard_rain_noon | scripted | 2 |" in row for row in table)
    png = (tmp_path / "evaluation.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 2000
    assert "wrote" in proc.stdout and "| roundabout-v0 | default | random |" in proc.stdout
    # Run again: every cell is in evaluation.json already, so nothing drives and the scores stay.
    again = evaluate(tmp_path, "--policies", "scripted,random", "--scenarios", ",".join(SCENARIOS),
                     "--conditions", ",".join(CONDITIONS), "--episodes", "2", "--episode-steps", "30",
                     env=next_domain_env())
    assert again.returncode == 0 and again.stderr.count("scored before") == len(scores), again.stderr[-2000:]
    assert json.loads((tmp_path / "evaluation.json").read_text()) == scores


@pytest.mark.parametrize("args, message", [
    (["--scenarios", "highway-fast-v0"], "nothing to score: give --checkpoint RUN, --policies, or both"),
    (["--policies", "scripted", "--scenarios", "sumo:"], "names no SUMO network"),
    (["--policies", "scripted", "--scenarios", "highway-fast-v0", "--checkpoint", "/nope"], "not a training run"),
    (["--policies", "scripted", "--scenarios", "highway-fast-v0", "--episodes", "0"], "--episodes must be at least 1"),
    (["--policies", "scripted", "--scenarios", "highway-fast-v0", "--bridge-config", "/nope.yaml"],
     "--bridge-config /nope.yaml: no such file"),
])
def test_a_request_that_cannot_be_scored_fails_in_one_line_before_driving(tmp_path, args, message):
    proc = evaluate(tmp_path / "out", *args)
    assert proc.returncode == 1 and message in proc.stderr, proc.stderr
    assert not (tmp_path / "out").exists(), "nothing is written for a request that cannot run"


def test_baselines_steer_with_the_range_a_curved_scenario_needs(tmp_path):
    """Without --max-steer the expert on the racetrack gets the wide range (0.6 rad), not the highway's 0.1 rad,
    at which it cannot follow the track's curves and leaves it in every episode."""
    proc = evaluate(tmp_path, "--policies", "expert", "--scenarios", "racetrack-v0", "--episodes", "2",
                    "--episode-steps", "60", env=next_domain_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "steering within 0.6 rad" in proc.stderr, proc.stderr[-2000:]
    [score] = json.loads((tmp_path / "evaluation.json").read_text())
    assert score["max_steer"] == 0.6 and score["offroad"] == 0 and score["crash_free"] == 1.0, score


def test_every_cell_drives_with_the_bridge_config_given_and_a_cell_of_another_config_is_driven_again(tmp_path):
    """A camera student is scored through the camera it was trained with (configs/bridge/*.yaml); a score made
    through another camera is not taken for it."""
    camera = tmp_path / "far.yaml"
    camera.write_text("birdseye: true\nbirdseye_forward_ppm: 1.0\nbirdseye_ego_row: 0.7\n")
    args = ["--policies", "cruise", "--scenarios", "highway-fast-v0", "--episodes", "1", "--episode-steps", "10"]
    proc = evaluate(tmp_path / "out", *args, "--bridge-config", str(camera), env=next_domain_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    config = json.loads((tmp_path / "out/logs/highway-fast-v0_default_cruise_bridge.json").read_text())["config"]
    assert (config["birdseye"], config["birdseye_ego_row"], config["seed"]) == (True, 0.7, 2_000_000), config
    [score] = json.loads((tmp_path / "out/evaluation.json").read_text())
    assert score["bridge_config"] == str(camera)
    again = evaluate(tmp_path / "out", *args, env=next_domain_env())
    assert again.returncode == 0 and "scored before" not in again.stderr, again.stderr[-2000:]
    config = json.loads((tmp_path / "out/logs/highway-fast-v0_default_cruise_bridge.json").read_text())["config"]
    assert config["birdseye_ego_row"] != 0.7
