"""A user's own SUMO network: a .net.xml with randomTrips traffic, or a .sumocfg with its own routes. The networks are
generated here with SUMO's netgenerate and netconvert, of kinds the project does not ship (a spider web with traffic
lights, grids with left-hand traffic or without car lanes, a roundabout)."""
import math
import subprocess
import sys
import xml.etree.ElementTree as ET

import libsumo
import numpy as np
import pytest
from sim_bridge.backends import ScenarioError, make_backend
from sim_bridge.backends.sumo import EGO
from sim_bridge.backends.sumo_networks import RANDOM_TRIPS, run_tool
from sim_bridge.config import BridgeConfig, ConfigError

BRIDGE = [sys.executable, "-m", "sim_bridge"]


def netgenerate(out, *args):
    run_tool("netgenerate", [*args, "--no-turnarounds", "-o", str(out)], out.parent)
    return out


def roundabout(folder, radius=25.0, arm=150.0, corners=8):
    """A one-lane roundabout (a ring of `corners` nodes, counter-clockwise, which netconvert recognises as one)
    with four two-way roads to it, from plain node and edge files."""
    at = [(radius * math.cos(2 * math.pi * i / corners), radius * math.sin(2 * math.pi * i / corners))
          for i in range(corners)]
    nodes = [f'<node id="r{i}" x="{x:.2f}" y="{y:.2f}" type="priority"/>' for i, (x, y) in enumerate(at)]
    edges = [f'<edge id="ring{i}" from="r{i}" to="r{(i + 1) % corners}" numLanes="1" speed="8.33"/>'
             for i in range(corners)]
    for i in range(0, corners, corners // 4):
        x, y = (arm / radius * c for c in at[i])
        nodes.append(f'<node id="o{i}" x="{x:.2f}" y="{y:.2f}"/>')
        edges += [f'<edge id="in{i}" from="o{i}" to="r{i}" numLanes="1" speed="13.89"/>',
                  f'<edge id="out{i}" from="r{i}" to="o{i}" numLanes="1" speed="13.89"/>']
    (folder / "roundabout.nod.xml").write_text("<nodes>\n" + "\n".join(nodes) + "\n</nodes>\n")
    (folder / "roundabout.edg.xml").write_text("<edges>\n" + "\n".join(edges) + "\n</edges>\n")
    run_tool("netconvert", ["--node-files", "roundabout.nod.xml", "--edge-files", "roundabout.edg.xml",
                            "--no-turnarounds", "-o", "roundabout.net.xml"], folder)
    return folder / "roundabout.net.xml"


@pytest.fixture(scope="module")
def nets(tmp_path_factory):
    d = tmp_path_factory.mktemp("nets")
    spider = netgenerate(d / "spider.net.xml", "--spider", "--spider.arm-number", "7", "--spider.circle-number", "8",
                         "--spider.space-radius", "60", "--default.lanenumber", "2", "--default-junction-type",
                         "traffic_light")
    grid = netgenerate(d / "grid.net.xml", "--grid", "--grid.number", "3", "--grid.length", "150")
    left_hand = netgenerate(d / "left_hand.net.xml", "--grid", "--grid.number", "3", "--grid.length", "150",
                            "--default.lanenumber", "2", "--lefthand")
    no_cars = netgenerate(d / "no_cars.net.xml", "--grid", "--grid.number", "3", "--grid.length", "100",
                          "--default.disallow", "passenger")
    # A SUMO config whose routes duarouter planned (randomTrips -r), vehicles named route_N.
    subprocess.run([sys.executable, str(RANDOM_TRIPS), "-n", str(grid), "-r", str(d / "grid.rou.xml"), "-o",
                    str(d / "grid.trips.xml"), "--seed", "4", "-e", "300", "--period", "2", "--prefix", "route_",
                    "--vehicle-class", "passenger"], check=True, capture_output=True)
    (d / "grid.sumocfg").write_text('<configuration><input><net-file value="grid.net.xml"/>'
                                    '<route-files value="grid.rou.xml"/></input></configuration>\n')
    # One-lane roads at 70 km/h: netgenerate guesses lights at the four-way junctions only.
    lights = netgenerate(d / "lights.net.xml", "--grid", "--grid.number", "4", "--grid.length", "120",
                         "--default.lanenumber", "1", "--default.speed", "19.44", "--tls.guess")
    corrupt = d / "corrupt.net.xml"
    corrupt.write_bytes(spider.read_bytes()[:5000])
    return dict(spider=spider, lights=lights, left_hand=left_hand, roundabout=roundabout(d), sumocfg=d / "grid.sumocfg",
                routes=d / "grid.rou.xml", no_cars=no_cars, corrupt=corrupt)


@pytest.fixture(scope="module")
def spider(nets):
    b = make_backend(BridgeConfig(backend="sumo", net=str(nets["spider"]), episode_steps=40).validate())
    yield b
    b.close()


def test_the_scenario_is_named_after_the_file_and_the_ego_starts_centred_on_a_planned_route(spider):
    assert spider.config.scenario == "spider"
    state = spider.reset(1)
    assert abs(state.lane_offset) < 0.05 and abs(state.heading_error) < 0.05
    assert len(spider.route) >= 2, "a route SUMO planned across junctions"
    assert libsumo.vehicle.getRoute(EGO) == tuple(spider.route)
    frame = spider.camera()
    assert frame.shape == (64, 64, 3) and len(np.unique(frame.reshape(-1, 3), axis=0)) > 3


def test_random_trips_bring_traffic_drawn_from_the_episode_seed(spider):
    def traffic(seed):
        spider.reset(seed)
        return sorted(libsumo.vehicle.getIDList())

    first = traffic(2)
    assert len(first) > 10, "randomTrips' traffic is on the road when the ego starts"
    assert traffic(2) == first
    assert traffic(3) != first


def test_the_same_seed_drives_the_same_traffic_after_other_episodes(spider):
    """Each episode quick-loads its seed's warmed-up traffic: what ran before leaves nothing behind, down to the
    last bit of every car's position and speed and of the camera."""
    def drive(seed):
        state = spider.reset(seed)
        for _ in range(10):
            state = spider.step(state.expert_accel, state.expert_steer)
        cars = sorted((v, libsumo.vehicle.getPosition(v), libsumo.vehicle.getSpeed(v))
                      for v in libsumo.vehicle.getIDList())
        return cars, spider.camera()

    cars, frame = drive(4)
    drive(5)
    cars_again, frame_again = drive(4)
    assert len(cars) > 10 and cars_again == cars and np.array_equal(frame_again, frame)


def test_the_lane_frame_follows_the_route_through_junctions(nets):
    """The expert drives the planned route: it changes to a lane that turns the route's way, the route moves on at
    each junction it crosses (never planned again: the ego never left it), and the lane offset stays within the lane
    while the heading error stays small."""
    b = make_backend(BridgeConfig(backend="sumo", net=str(nets["spider"]), episode_steps=80).validate())
    try:
        state = b.reset(5)
        planned = list(b.route)
        offsets, headings = [], []
        while not (state.terminated or state.truncated):
            state = b.step(state.expert_accel, state.expert_steer)
            offsets.append(abs(state.lane_offset))
            headings.append(abs(state.heading_error))
        assert state.truncated or state.goal_reached, state
        assert b.route == planned and b.route_index >= 1, (planned, b.route, b.route_index)
        assert np.mean(offsets) < 0.6 and np.median(headings) < 0.1
    finally:
        b.close()


def test_the_expert_keeps_right_of_way_lights_and_turns_on_a_generated_network(nets):
    """Ten episodes on a grid of traffic lights and priority junctions in dense randomTrips traffic, steering within
    the wide range `sf-rssm evaluate` gives a user's network: the expert drives its routes through the junctions'
    turns without a crash or leaving the road, and stands at some point (a red light, a foe given way to). Before
    it kept neither, 6 of 10 such episodes ended off the road in a turn."""
    text = nets["lights"].read_text()
    assert 'type="traffic_light"' in text and 'type="priority"' in text
    b = make_backend(BridgeConfig(backend="sumo", net=str(nets["lights"]), density=2.0).validate())
    endings, stood, turns = [], 0, 0
    try:
        for seed in range(10):
            state = b.reset(seed)
            while not (state.terminated or state.truncated):
                state = b.step(state.expert_accel, max(-0.6, min(0.6, state.expert_steer)))
                stood += state.speed < 0.1
            endings.append("crash" if state.collision_impulse else "offroad" if state.terminated and
                           not state.goal_reached else "ok")
            turns += b.route_index
    finally:
        b.close()
    assert endings == ["ok"] * 10 and turns >= 10 and stood > 0, (endings, turns, stood)


def test_the_expert_stops_at_a_red_light_and_goes_on_green(nets):
    b = make_backend(BridgeConfig(backend="sumo", net=str(nets["lights"]), density=0.0,
                                  episode_steps=400).validate())
    try:
        # A start with a light far enough ahead to stop for it comfortably.
        seed = next(seed for seed in range(40) if b.reset(seed) and any(
            dist > 50 for _, _, dist, _ in libsumo.vehicle.getNextTLS(EGO)[:1]))
        state = b.reset(seed)
        light, _, _, _ = libsumo.vehicle.getNextTLS(EGO)[0]
        links = len(libsumo.trafficlight.getRedYellowGreenState(light))
        libsumo.trafficlight.setRedYellowGreenState(light, "r" * links)
        for _ in range(150):
            state = b.step(state.expert_accel, state.expert_steer)
        ahead = libsumo.vehicle.getNextTLS(EGO)
        assert state.speed < 0.1 and ahead and ahead[0][0] == light and 0 <= ahead[0][2] < 3.0, (state, ahead)
        libsumo.trafficlight.setRedYellowGreenState(light, "G" * links)
        for _ in range(40):
            state = b.step(state.expert_accel, state.expert_steer)
        assert not state.terminated and state.speed > 3.0
        assert not libsumo.vehicle.getNextTLS(EGO) or libsumo.vehicle.getNextTLS(EGO)[0][0] != light
    finally:
        b.close()


def test_left_hand_traffic_is_driven_on_its_own_side(nets):
    """A left-hand network: the route's lanes are the left-hand ones, and the expert keeps to them through the
    junctions as on a right-hand network."""
    b = make_backend(BridgeConfig(backend="sumo", net=str(nets["left_hand"]), episode_steps=60).validate())
    try:
        for seed in (1, 2):
            state = b.reset(seed)
            assert abs(state.lane_offset) < 0.05
            offsets = []
            while not (state.terminated or state.truncated):
                state = b.step(state.expert_accel, state.expert_steer)
                offsets.append(abs(state.lane_offset))
            assert (state.truncated or state.goal_reached) and np.mean(offsets) < 0.6, (seed, state)
    finally:
        b.close()


def test_a_roundabout_is_driven_round_on_its_ring(nets):
    """Seed 0's route enters the roundabout and leaves it where it came in, after the whole ring: the lane frame
    follows the ring's edges and its curved junction lanes, and the expert stays on them."""
    assert "<roundabout " in nets["roundabout"].read_text(), "netconvert made the ring a roundabout"
    b = make_backend(BridgeConfig(backend="sumo", net=str(nets["roundabout"]), episode_steps=150).validate())
    try:
        state = b.reset(0)
        ring = [edge for edge in b.route if edge.startswith("ring")]
        assert len(ring) >= 4, b.route
        offsets, edges = [], set()
        while not (state.terminated or state.truncated):
            state = b.step(state.expert_accel, state.expert_steer)
            offsets.append(abs(state.lane_offset))
            edges.add(b.route[b.route_index])
        assert state.truncated or state.goal_reached, state
        assert len(edges & set(ring)) >= 4 and np.mean(offsets) < 0.3, (edges, np.mean(offsets))
    finally:
        b.close()


def test_reaching_the_end_of_the_route_is_a_goal(spider):
    state = spider.reset(6)
    spider.route, spider._route_lanes = spider.route[:1], {}  # the route ends with the ego's first edge
    for _ in range(300):  # past the fixture's time limit: a ring edge is up to 400 m long
        state = spider.step(state.expert_accel, state.expert_steer)
        if state.terminated:
            break
    assert state.terminated and state.goal_reached and state.collision_impulse == 0


def test_a_sumocfg_drives_its_own_routes(nets):
    b = make_backend(BridgeConfig(backend="sumo", sumocfg=str(nets["sumocfg"]), episode_steps=20).validate())
    try:
        state = b.reset(0)
        routed = {v.get("id") for v in ET.parse(nets["routes"]).getroot().iter("vehicle")}
        others = set(libsumo.vehicle.getIDList()) - {EGO}
        assert others and others <= routed, "the traffic is the config's own vehicles"
        for _ in range(10):
            state = b.step(state.expert_accel, state.expert_steer)
        assert state.progress > 0
    finally:
        b.close()


@pytest.mark.parametrize("settings, message", [
    (dict(net="missing.net.xml"), "network file missing.net.xml does not exist"),
    (dict(net="grid.rou.xml"), "must end with .net.xml"),
    (dict(sumocfg="nope.sumocfg"), "SUMO config file nope.sumocfg does not exist"),
])
def test_a_missing_or_misnamed_file_is_a_config_error(settings, message):
    with pytest.raises(ConfigError, match=message):
        BridgeConfig(backend="sumo", **settings).validate()


def test_a_network_sumo_cannot_load_or_drive_on_is_a_scenario_error(nets):
    with pytest.raises(ScenarioError, match="SUMO cannot load .*corrupt.net.xml: "):
        make_backend(BridgeConfig(backend="sumo", net=str(nets["corrupt"])).validate())
    with pytest.raises(ScenarioError, match="no_cars has no lane where the ego can start"):
        make_backend(BridgeConfig(backend="sumo", net=str(nets["no_cars"])).validate())


@pytest.mark.parametrize("name, message", [
    ("corrupt", "SUMO cannot load"), ("no_cars", "no lane where the ego can start")])
def test_the_cli_reports_a_bad_network_in_one_line_and_exit_2(nets, tmp_path, name, message):
    summary = tmp_path / "summary.json"
    proc = subprocess.run([*BRIDGE, "--net", str(nets[name]), "--summary", str(summary)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sim-bridge: error: ") and message in lines[0], lines
    assert not summary.exists(), "nothing is written for a network that cannot run"
