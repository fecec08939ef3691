"""Scenarios beyond the straight motorway, driven by the real node in lockstep: highway-env's roundabout, racetrack
and intersection (curved lanes, a junction, a goal), and SUMO networks generated here that the project does not ship
(a spider web with traffic lights and randomTrips traffic; a grid .sumocfg with its own routes), read back from the
node's own recording of /sim/status."""
import statistics
import subprocess
import sys

import pytest
from conftest import next_domain_env
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from sim_bridge.backends.sumo_networks import RANDOM_TRIPS, run_tool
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


def drive(tmp_path, scenario, seed, policy="scripted", node_args=(), road=None, episodes=1):
    """One run of `episodes` episodes on `scenario` (or on `road`, bridge flags naming a SUMO file): the bridge's
    episodes and the node's recorded status ticks."""
    env = next_domain_env()
    bridge_args = [*(road or ["--scenario", scenario]), "--seed", str(seed), "--episode-steps", str(STEPS),
                   "--max-episodes", str(episodes)]
    run = run_lockstep(env, tmp_path, policy, bridge_args,
                       node_args=["--record", str(tmp_path / "bags"), *node_args], timeout=300)
    (bag,) = run.node["bags"]
    return run.bridge["episodes"], recorded_status(bag)


# The roundabout's 20 m circle and the racetrack's arcs (15-30 m radius) need the wide steering range
# (configs/model/wide_steer.yaml's 0.6 rad) and a driver that anticipates curves: the lane keeper's proportional law
# leaves the road there (BENCHMARKS driving-racetrack), the expert does not.
@pytest.mark.parametrize("scenario, seed", [("roundabout-v0", 2), ("racetrack-v0", 3)])
def test_on_curved_lanes_the_lane_frame_follows_the_curve(tmp_path, scenario, seed):
    """The lane offset, heading error and progress the bridge reports are measured against the curved lane: a car
    centred on it reads about zero, and one driving along it makes progress every tick while it keeps the road."""
    (episode,), ticks = drive(tmp_path, scenario, seed, policy="expert", node_args=("--max-steer", "0.6"))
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
    (episode,), ticks = drive(tmp_path, "intersection-v0", seed=1)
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


@pytest.fixture(scope="module")
def sumo_roads(tmp_path_factory):
    """A 57-junction spider web with traffic lights (a .net.xml), and a grid with routes duarouter planned (a
    .sumocfg naming them)."""
    d = tmp_path_factory.mktemp("roads")
    run_tool("netgenerate", ["--spider", "--spider.arm-number", "7", "--spider.circle-number", "8",
                             "--spider.space-radius", "60", "--default.lanenumber", "2", "--default-junction-type",
                             "traffic_light", "--no-turnarounds", "-o", "spider.net.xml"], d)
    run_tool("netgenerate", ["--grid", "--grid.number", "3", "--grid.length", "150", "--no-turnarounds",
                             "-o", "grid.net.xml"], d)
    subprocess.run([sys.executable, str(RANDOM_TRIPS), "-n", "grid.net.xml", "-r", "grid.rou.xml", "-o",
                    "grid.trips.xml", "--seed", "4", "-e", "300", "--period", "2"], cwd=d, check=True,
                   capture_output=True)
    (d / "grid.sumocfg").write_text('<configuration><input><net-file value="grid.net.xml"/>'
                                    '<route-files value="grid.rou.xml"/></input></configuration>\n')
    return d


@pytest.mark.parametrize("road", [["--net", "spider.net.xml"], ["--sumocfg", "grid.sumocfg"]])
def test_a_users_sumo_network_drives_in_lockstep(tmp_path, sumo_roads, road):
    """The expert drives the route SUMO planned through junctions on the user's road: each episode starts centred
    on a lane, makes progress along the route and keeps to the road."""
    road = [road[0], str(sumo_roads / road[1])]
    # A junction's turn takes the car's whole steering range (pi/4), beyond the node's motorway default.
    episodes, ticks = drive(tmp_path, None, seed=1, policy="expert", road=["--backend", "sumo", *road], episodes=2,
                            node_args=("--max-steer", "0.785"))
    assert len(episodes) == 2 and not any(e["offroad"] for e in episodes), episodes
    starts = [t for t in ticks if t["step"] == 0]
    assert len(starts) == 2 and all(abs(t["lane_offset"]) < 0.05 for t in starts), starts
    assert statistics.fmean(t["progress"] for t in ticks) > 1.0, "about 13.9 m/s x 0.2 s along the route"
    assert statistics.fmean(abs(t["heading_error"]) for t in ticks) < 0.15
