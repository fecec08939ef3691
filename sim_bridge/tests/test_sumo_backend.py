"""The SUMO backend on its real networks: lane geometry, the CARLA-style reward, the camera, bad configuration."""
import math
import subprocess
import sys
from pathlib import Path

import libsumo
import numpy as np
import pytest
from sim_bridge.backends import RADAR_RANGE_M, SpawnError, make_backend
from sim_bridge.backends.sumo import sumo_angle
from sim_bridge.backends.sumo_networks import NETWORKS, network_file
from sim_bridge.config import BridgeConfig, ConfigError
from sim_bridge.rewards import CarlaReward, rewarder
from sim_bridge.vehicle import VehicleLimits

from sim_bridge import birdseye

BRIDGE_BIN = Path(sys.executable).parent / "sim-bridge"


def sumo(**settings):
    return make_backend(BridgeConfig(backend="sumo", **settings).validate())


@pytest.fixture
def empty_highway():
    """The motorway without traffic: only what a test places on it."""
    b = sumo(scenario="highway-ramp", density=0.0, episode_steps=20)
    yield b
    b.close()


def carla_reward_of(backend, accel, steer):
    state = backend.step(accel, steer)
    return rewarder(backend.config, VehicleLimits())(state, steer)


def park_vehicle_ahead(backend, distance, lateral=0.0, vid="parked"):
    """A stopped car `distance` metres ahead of the ego's centre (centre to centre), `lateral` to its left."""
    c, s = math.cos(backend.yaw), math.sin(backend.yaw)
    cx, cy = backend.x + distance * c - lateral * s, backend.y + distance * s + lateral * c
    libsumo.vehicle.add(vid, libsumo.vehicle.getRouteID("ego"), typeID="car", departSpeed="0")
    libsumo.vehicle.moveToXY(vid, "", -1, cx + 2.5 * c, cy + 2.5 * s, sumo_angle(backend.yaw), 2)
    libsumo.vehicle.setSpeedMode(vid, 0)
    libsumo.vehicle.setSpeed(vid, 0.0)
    libsumo.simulationStep()
    return cx, cy


@pytest.mark.parametrize("name", list(NETWORKS))
def test_networks_build_from_sumo_tools_and_the_ego_starts_on_a_lane(name):
    assert network_file(name).stat().st_size > 1000
    b = sumo(scenario=name, episode_steps=5)
    try:
        state = b.reset(0)
        assert abs(state.lane_offset) < 0.01 and abs(state.heading_error) < 1e-6
        assert len(libsumo.vehicle.getIDList()) > 10, "the warm-up fills the road with traffic"
        assert not state.terminated and state.speed > 0
        frame = b.camera()
        assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
        colours = {tuple(c) for c in frame.reshape(-1, 3)}
        assert {birdseye.ROAD, birdseye.MARKING, birdseye.EGO} <= colours
    finally:
        b.close()


def test_time_limit_truncates_at_exactly_episode_steps(empty_highway):
    empty_highway.reset(2)
    flags = [empty_highway.step(0.0, 0.0) for _ in range(20)]
    assert not any(s.truncated or s.terminated for s in flags[:-1])
    assert flags[-1].truncated and not flags[-1].terminated


def test_steering_left_moves_left_of_the_lane_in_rep103(empty_highway):
    start = empty_highway.reset(1)
    state = start
    for _ in range(3):
        state = empty_highway.step(0.0, 0.05)
    assert state.lane_offset > 0.1 and state.heading_error > 0 and state.yaw_rate > 0 and state.vy > 0
    assert state.progress > 0


def test_driving_forward_along_the_lane_earns_more_than_standing_still(empty_highway):
    empty_highway.reset(3)
    forward = carla_reward_of(empty_highway, 0.0, 0.0)
    assert forward.reward == pytest.approx(forward.progress) and forward.progress > 3.0  # about 27 m/s for 0.2 s
    assert forward.speed_limit == pytest.approx(33.33) or forward.speed_limit == pytest.approx(22.22), "motorway, ramp"
    for _ in range(30):  # brake to a stop
        still = carla_reward_of(empty_highway, -5.0, 0.0)
    assert still.speed == 0.0 and not still.terminated
    assert abs(still.reward) < 1e-9 and forward.reward > 3.0


def test_a_collision_costs_and_ends_the_episode(empty_highway):
    empty_highway.reset(4)
    free = [carla_reward_of(empty_highway, 0.0, 0.0) for _ in range(4)]
    empty_highway.reset(4)
    park_vehicle_ahead(empty_highway, 12.0)
    crashed = [carla_reward_of(empty_highway, 0.0, 0.0) for _ in range(4)]
    hit = next((i for i, s in enumerate(crashed) if s.terminated), None)
    assert hit is not None, crashed
    assert crashed[hit].collision_impulse > 1000 and free[hit].collision_impulse == 0
    assert crashed[hit].reward < free[hit].reward - 0.1, (crashed[hit], free[hit])
    assert not any(s.terminated for s in free)


def test_steering_costs(empty_highway):
    empty_highway.reset(5)
    straight = carla_reward_of(empty_highway, 0.0, 0.0)
    empty_highway.reset(5)
    steered = carla_reward_of(empty_highway, 0.0, 0.2)
    assert steered.reward == pytest.approx(steered.progress - 0.2 / VehicleLimits().max_steer)
    assert straight.reward == pytest.approx(straight.progress)
    assert steered.reward < straight.reward - 0.2


def test_carla_reward_weights_come_from_the_config():
    reward = CarlaReward.from_config(BridgeConfig(reward_progress_weight=2.0, reward_impulse_weight=1e-3,
                                                  reward_steer_weight=0.5))
    assert reward(3.0, 1000.0, -0.4) == pytest.approx(6.0 - 1.0 - 0.2)


def test_driving_off_the_road_terminates(empty_highway):
    empty_highway.reset(6)
    state = empty_highway.step(0.0, 0.0)
    for _ in range(30):
        state = empty_highway.step(0.0, 0.3)
        if state.terminated:
            break
    assert state.terminated and state.collision_impulse == 0 and abs(state.lane_offset) > 2.0


def test_a_vehicle_near_the_ego_shows_where_it_stands(empty_highway):
    empty_highway.reset(7)
    before = empty_highway.camera()
    # In the ego's lane (a car off every lane is outside what SUMO's context subscription sees: only the tests put
    # one there).
    cx, cy = park_vehicle_ahead(empty_highway, 8.0)
    after = empty_highway.camera()
    # 8 m ahead, at 2 px/m, heading up, the ego at row 0.65 * 64.
    row, col = int(0.65 * 64 - 8 * 2), 32
    assert tuple(after[row, col]) == birdseye.OTHER and tuple(before[row, col]) != birdseye.OTHER
    changed = np.any(before != after, axis=2)
    rows, cols = np.nonzero(changed)
    assert changed.sum() == pytest.approx(5 * 2 * 1.8 * 2, rel=0.5), "about one car's footprint of pixels"
    assert abs(rows.mean() - row) < 2 and abs(cols.mean() - col) < 2


def test_same_seed_same_traffic_and_frames():
    b = sumo(scenario="highway-ramp", episode_steps=50)
    try:
        runs = []
        for _ in range(2):
            b.reset(8)
            runs.append([b.camera()] + [(b.step(1.0, 0.01), b.camera())[1] for _ in range(5)])
        assert all(np.array_equal(x, y) for x, y in zip(*runs))
        assert any(tuple(birdseye.OTHER) in {tuple(c) for c in f.reshape(-1, 3)} for f in runs[0]), \
            "seed 8 should show traffic; pick a seed that does"
    finally:
        b.close()


@pytest.mark.parametrize("settings,message", [
    (dict(backend="sumo", scenario="monaco"), "unknown scenario 'monaco' for the sumo backend; available: "
                                              "highway-ramp, urban-grid"),
    (dict(backend="sumo", condition="fog"), "unknown condition 'fog'; available: default, hard_rain_noon"),
    (dict(backend="sumo", reward="highway"), "reward 'highway' is not available on the sumo backend"),
    (dict(backend="sumo", seed=-1), "seed -1 is out of range"),
    (dict(backend="sumo", spawn_clearance_m=0.0), "spawn_clearance_m must be positive"),
])
def test_bad_sumo_configuration_is_a_clear_error(settings, message):
    with pytest.raises(ConfigError, match=message):
        BridgeConfig(**settings).validate()


def test_a_seed_that_cannot_spawn_the_ego_is_a_clear_error(tmp_path):
    with pytest.raises(SpawnError, match="seed 3: no free place for the ego on urban-grid after 40 tries"):
        b = sumo(scenario="urban-grid", spawn_clearance_m=2000.0)
        try:
            b.reset(3)
        finally:
            b.close()
    config = tmp_path / "crowded.yaml"
    config.write_text("backend: sumo\nscenario: highway-ramp\nspawn_clearance_m: 5000\n")
    proc = subprocess.run([str(BRIDGE_BIN), "--config", str(config), "--seed", "8"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 3
    assert proc.stderr.strip().startswith("sim-bridge: error: seed 8: no free place for the ego on highway-ramp")


def test_networks_command_builds_every_network(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "sim_bridge.backends.sumo_networks", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    for name in NETWORKS:
        assert (tmp_path / name / "net.xml").stat().st_size > 1000 and name in proc.stdout


def test_the_configs_sumo_scenarios_are_the_built_networks():
    from sim_bridge.config import SUMO_SCENARIOS
    assert SUMO_SCENARIOS == tuple(NETWORKS)


def test_a_tiny_density_is_a_sparse_road_not_a_crash():
    b = sumo(scenario="urban-grid", density=0.0005)
    try:
        assert not b.reset(0).terminated
    finally:
        b.close()


def test_the_middle_of_a_junction_is_on_the_road():
    b = sumo(scenario="urban-grid", density=0.0)
    try:
        b.reset(0)
        junction = max(b.junctions, key=lambda j: np.ptp(j[:, 0]) * np.ptp(j[:, 1]))
        b.x, b.y = junction.mean(axis=0)
        b.speed = 0.0
        assert not b.step(0.0, 0.0).terminated
        b.x, b.y = junction.mean(axis=0) + 40.0  # inside a block, between the streets
        assert b.step(0.0, 0.0).terminated
    finally:
        b.close()


FRAMES_DIGEST = """
import hashlib, sys
from sim_bridge.backends import make_backend
from sim_bridge.config import BridgeConfig
b = make_backend(BridgeConfig(backend="sumo", scenario="highway-ramp").validate())
b.reset(8)
digest = hashlib.sha256(b.camera().tobytes())
for _ in range(5):
    b.step(1.0, 0.01)
    digest.update(b.camera().tobytes())
print(digest.hexdigest())
"""


def test_same_seed_same_frames_in_another_process():
    runs = [subprocess.run([sys.executable, "-c", FRAMES_DIGEST], capture_output=True, text=True, timeout=120)
            for _ in range(2)]
    assert all(r.returncode == 0 for r in runs), runs[0].stderr
    assert runs[0].stdout == runs[1].stdout and len(runs[0].stdout.strip()) == 64


def test_the_radar_sees_a_car_ahead_in_the_lane_not_one_beside_it(empty_highway):
    empty_highway.reset(8)
    clear = empty_highway.step(0.0, 0.0)
    assert (clear.lead_gap, clear.lead_closing) == (RADAR_RANGE_M, 0.0), "an empty motorway"
    empty_highway.reset(8)
    park_vehicle_ahead(empty_highway, 40.0, lateral=-3.2, vid="beside")
    park_vehicle_ahead(empty_highway, 30.0)
    state = empty_highway.step(0.0, 0.0)
    # 30 m centre to centre less two half lengths (5 m cars), less the tick's own travel at the ego's speed.
    assert state.lead_gap == pytest.approx(30.0 - 5.0 - state.speed * 0.2, abs=1.0)
    assert state.lead_closing == pytest.approx(state.speed, abs=0.1), "the parked car stands still"


def drive_expert(backend, seed, before=lambda b: None):
    """One episode of the bridge's own expert from `seed`; `before` edits the scene after the reset. Returns the
    states and the edges the ego was on."""
    states = [backend.reset(seed)]
    before(backend)
    edges = set()
    while not (states[-1].terminated or states[-1].truncated):
        states.append(backend.step(states[-1].expert_accel, states[-1].expert_steer))
        edges.add(libsumo.vehicle.getRoadID("ego"))
    return states, edges


def test_the_expert_merges_from_the_on_ramp_into_traffic_without_a_crash():
    b = sumo(scenario="highway-ramp", episode_steps=150)
    b.spawn_lanes = [("ramp_0", (30.0, 250.0))]
    try:
        runs = [drive_expert(b, seed) for seed in range(100, 105)]
    finally:
        b.close()
    assert not any(states[-1].terminated for states, _ in runs), "a crash or off the road"
    # The acceleration lane ends 250 m after the merge: the ego is on main_out only if it moved over in time.
    merged = sum("main_out" in edges for _, edges in runs)
    assert merged >= 3, [sorted(edges) for _, edges in runs]
    assert all(abs(s.expert_steer) <= VehicleLimits().max_steer for states, _ in runs for s in states)


def test_the_expert_stops_behind_a_stopped_car():
    b = sumo(scenario="highway-ramp", density=0.0, episode_steps=80)
    try:
        states, _ = drive_expert(b, 8, lambda b: park_vehicle_ahead(b, 70.0))
    finally:
        b.close()
    assert states[-1].truncated and max(s.collision_impulse for s in states) == 0.0
    assert states[-1].speed < 0.5 and 1.0 < states[-1].lead_gap < 10.0, (states[-1].speed, states[-1].lead_gap)


def test_the_expert_steers_back_onto_the_lane_centre(empty_highway):
    def shift_left(b):
        b.y += 1.2 * math.cos(b.yaw)
        b.x -= 1.2 * math.sin(b.yaw)
        b._place_ego()

    states, _ = drive_expert(empty_highway, 8, shift_left)
    assert states[1].lane_offset > 0.8, "the shift put it left of the centre"
    assert abs(states[-1].lane_offset) < 0.1 and abs(states[-1].heading_error) < 0.02
    assert min(s.lane_offset for s in states) > -0.3, "it overshoots onto the other side"


def test_the_expert_survives_an_ego_that_left_every_lane(empty_highway):
    """Whoever drives, the bridge computes the expert each tick: an ego off the road mid lane change (SUMO puts
    it on no lane) must get an answer, not stop the bridge."""
    empty_highway.reset(8)
    empty_highway._expert_target = "accel_1"
    empty_highway.y -= 40.0
    empty_highway._place_ego()
    libsumo.simulationStep()
    assert libsumo.vehicle.getLaneID("ego") == "", "the ego is on no lane"
    state = empty_highway.step(0.0, 0.0)
    assert state.terminated and math.isfinite(state.expert_accel) and math.isfinite(state.expert_steer)
