"""Scenarios beyond the straight motorway, driven by the real node in lockstep: highway-env's roundabout, racetrack
and intersection (curved lanes, a junction, a goal), read back from the node's own recording of /sim/status."""
import statistics
import subprocess

import pytest
from conftest import next_domain_env
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from sim_bridge.launch import BRIDGE_BIN, run_lockstep

STEPS = 60


def recorded_status(bag):
    """Every tick's /sim/status values from a node's bag, as dicts of floats."""
    with open(bag, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        ticks = []
        for _, _, _, msg in reader.iter_decoded_messages(topics=["/sim/status"]):
            values = {kv.key: kv.value for kv in msg.status[0].values}
            ticks.append({k: float(values[k]) for k in ("step", "lane_offset", "heading_error", "progress")})
    return ticks


def drive(tmp_path, scenario, seed, policy="scripted", node_args=()):
    env = next_domain_env()
    bridge_args = ["--scenario", scenario, "--seed", str(seed), "--episode-steps", str(STEPS), "--max-episodes", "1"]
    run = run_lockstep(env, tmp_path, policy, bridge_args,
                       node_args=["--record", str(tmp_path / "bags"), *node_args], timeout=240)
    (bag,) = run.node["bags"]
    (episode,) = run.bridge["episodes"]
    return episode, recorded_status(bag)


# The roundabout's 20 m circle and the racetrack's arcs (15-30 m radius) need the wide steering range
# (configs/model/wide_steer.yaml's 0.6 rad) and a driver that anticipates curves: the lane keeper's proportional law
# leaves the road there (BENCHMARKS driving-racetrack), the expert does not.
@pytest.mark.parametrize("scenario, seed", [("roundabout-v0", 2), ("racetrack-v0", 3)])
def test_on_curved_lanes_the_lane_frame_follows_the_curve(tmp_path, scenario, seed):
    """The lane offset, heading error and progress the bridge reports are measured against the curved lane: a car
    centred on it reads about zero, and one driving along it makes progress every tick while it keeps the road."""
    episode, ticks = drive(tmp_path, scenario, seed, policy="expert", node_args=("--max-steer", "0.6"))
    assert not episode["offroad"], episode
    assert abs(ticks[0]["lane_offset"]) < 0.3 and abs(ticks[0]["heading_error"]) < 0.1, ticks[0]
    driving = ticks[1:]
    assert episode["truncated"], f"{scenario}: the episode ended after {len(driving)} ticks: {episode}"
    assert all(t["progress"] > 0 for t in driving), [t["progress"] for t in driving]
    assert statistics.fmean(abs(t["lane_offset"]) for t in driving) < 0.6
    assert episode["distance_m"] > 0.5 * len(driving)


def test_at_the_intersection_the_episode_ends_at_its_goal(tmp_path):
    """intersection-v0 ends when the ego has crossed into an exit road (its own rule): a goal reached, neither a
    crash nor off the road, before the time limit. The lane keeper goes straight across."""
    episode, ticks = drive(tmp_path, "intersection-v0", seed=1)
    assert episode["goal_reached"] and episode["terminated"] and not (episode["crashed"] or episode["offroad"])
    assert len(ticks) < STEPS and sum(t["progress"] for t in ticks) > 30


@pytest.mark.parametrize("scenario, message", [
    ("no-such-env-v0", "unknown highway-env environment 'no-such-env-v0'; drivable: exit-v0"),
    ("parking-v0", "parking-v0 cannot be driven through the contract: its observation is goal-conditioned"),
    ("intersection-multi-agent-v0", "cannot be driven through the contract: it drives several cars at once"),
])
def test_an_environment_the_contract_cannot_drive_is_one_line_and_exit_2(scenario, message):
    proc = subprocess.run([str(BRIDGE_BIN), "--scenario", scenario], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith("sim-bridge: error: ") and message in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
