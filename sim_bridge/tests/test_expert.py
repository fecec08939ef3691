"""The privileged IDM/MOBIL expert of the highway-env backend, on highway-fast-v0 and on the curved racetrack-v0:
it is a real driver when its own proposals are applied, its signs are REP-103's, and it reaches /sim/status."""
import math
from pathlib import Path

import numpy as np
import pytest
from highway_env.road.lane import CircularLane
from highway_env.vehicle.kinematics import Vehicle
from sim_bridge.backends import EgoState, idm, make_backend
from sim_bridge.config import BridgeConfig
from sim_bridge.vehicle import VehicleLimits

from sim_bridge import messages

SEEDS = range(5)
LIMITS = VehicleLimits()


def drive(backend, seed, policy):
    """One episode from `seed`; policy(state) -> (accel, steer). Returns the states after reset and each step, and
    the ego's lane index at each of them."""
    states, lanes = [backend.reset(seed)], [backend._vehicle.lane_index]
    while not (states[-1].terminated or states[-1].truncated):
        states.append(backend.step(*policy(states[-1])))
        lanes.append(backend._vehicle.lane_index)
    return states, lanes


def expert(state):
    return state.expert_accel, state.expert_steer


def lane_keeper(state):
    """The expert's acceleration, steering for the centre of the lane the car is in: a driver that never changes
    lane."""
    return state.expert_accel, idm.steering(state.lane_offset, state.heading_error, state.speed, LIMITS)


def ending(states):
    last = states[-1]
    return ("crash" if last.collision_impulse > 0 else "offroad") if last.terminated else "time limit"


def lane_changes(lanes):
    return sum(a[:2] == b[:2] and a[2] != b[2] for a, b in zip(lanes, lanes[1:]))


@pytest.fixture(scope="module")
def highway_runs():
    b = make_backend(BridgeConfig(scenario="highway-fast-v0", episode_steps=150).validate())
    runs = [drive(b, seed, expert) for seed in SEEDS]
    endings = [ending(states) for states, _ in runs]
    yield runs, endings
    b.close()


@pytest.fixture(scope="module")
def racetrack():
    b = make_backend(BridgeConfig(scenario="racetrack-v0", episode_steps=150).validate())
    yield b
    b.close()


def test_the_expert_drives_highway_fast_through_traffic(highway_runs):
    runs, endings = highway_runs
    assert endings.count("offroad") == 0 and endings.count("crash") <= 1, endings
    progress = np.mean([s.progress for states, _ in runs for s in states[1:]])
    # About 21 m/s through 20 cars: 4 m a tick (the lane's limit is 30 m/s; driving blind at 25 crashes every seed).
    assert progress > 3.5, progress
    for states, _ in runs:
        assert all(abs(s.expert_steer) <= LIMITS.max_steer and abs(s.expert_accel) <= LIMITS.max_accel
                   for s in states)


def test_the_expert_changes_lane_and_finishes_its_changes(highway_runs):
    """A lane change takes several ticks of steering toward the MOBIL target, so it completes only when the target
    and the decision timer live on between ticks."""
    runs, _ = highway_runs
    changes = sum(lane_changes(lanes) for _, lanes in runs)
    assert changes >= 2, changes
    assert max(abs(s.lane_offset) for states, _ in runs for s in states) < 2.6, "never beyond the lane's half width"


def test_a_driver_that_keeps_its_lane_gets_lane_keeping_labels():
    """DAgger labels the learned driver's states with this expert: a lane change the driver does not follow is
    dropped after a tick, not kept as full steering toward the other lane for the rest of the episode (MOBIL never
    reconsiders a planned change; before the fix, over half of these ticks were labelled with one)."""
    b = make_backend(BridgeConfig(scenario="highway-fast-v0", episode_steps=150).validate())
    try:
        runs = [drive(b, seed, lane_keeper) for seed in SEEDS]
    finally:
        b.close()
    labels = [abs(s.expert_steer) / LIMITS.max_steer for states, _ in runs for s in states]
    assert sum(lane_changes(lanes) for _, lanes in runs) == 0
    assert np.mean([label > 0.3 for label in labels]) < 0.1, np.percentile(labels, [50, 90])


@pytest.fixture
def empty_highway():
    b = make_backend(BridgeConfig(scenario="highway-fast-v0", vehicles=0, episode_steps=20).validate())
    yield b
    b.close()


def test_on_an_empty_road_the_expert_is_idm_toward_the_speed_limit(empty_highway):
    state = empty_highway.reset(0)
    # IDM's free-road term with highway-env's constants (comfort acceleration 3 m/s^2, exponent 4).
    assert state.expert_accel == pytest.approx(3.0 * (1 - (state.speed / state.speed_limit) ** 4))
    assert abs(state.expert_steer) < 1e-6


def park_ahead(backend, distance):
    ego = backend._vehicle
    longitudinal, _ = ego.lane.local_coordinates(ego.position)
    ego.road.vehicles.append(
        Vehicle(ego.road, ego.lane.position(longitudinal + distance, 0), ego.lane.heading_at(longitudinal), 0))
    return ego


def test_the_expert_brakes_for_a_stopped_car_ahead_but_never_into_reverse(empty_highway):
    empty_highway.reset(0)
    park_ahead(empty_highway, 30)
    assert empty_highway.step(0.0, 0.0).expert_accel == -LIMITS.max_accel
    empty_highway.reset(0)
    park_ahead(empty_highway, 6).speed = 0.5
    state = empty_highway.step(0.0, 0.0)
    # 1 m between the bumpers: IDM alone asks for about 7 m/s^2, more than the 2.5 that stop the car in the tick.
    assert state.speed == pytest.approx(0.5) and state.expert_accel == pytest.approx(-0.5 / empty_highway.dt)


def test_the_expert_steers_back_to_the_lane_centre_in_rep103(empty_highway):
    state = empty_highway.reset(1)
    for _ in range(3):
        state = empty_highway.step(0.0, 0.05)
    assert state.lane_offset > 0 and state.heading_error > 0
    assert state.expert_steer < 0, "left of the lane and heading left: the expert steers right (REP-103 -)"
    for _ in range(15):
        state = empty_highway.step(state.expert_accel, state.expert_steer)
    assert abs(state.lane_offset) < 0.1 and abs(state.heading_error) < 0.02


def test_status_carries_the_expert_after_the_required_keys(empty_highway):
    state = empty_highway.reset(0)
    msg = messages.status_msg(state, messages.stamp_of(0, 0.2), 0, 0, empty_highway.name, "default", 0.2)
    keys = [kv.key for kv in msg.status[0].values]
    assert keys == list(messages.STATUS_KEYS) + ["expert_accel", "expert_steer"]
    values = {kv.key: kv.value for kv in msg.status[0].values}
    assert float(values["expert_accel"]) == state.expert_accel and float(values["expert_steer"]) == state.expert_steer
    without = EgoState(**{**vars(state), "expert_accel": None, "expert_steer": None})
    msg = messages.status_msg(without, messages.stamp_of(0, 0.2), 0, 0, "sumo", "default", 0.2)
    assert [kv.key for kv in msg.status[0].values] == list(messages.STATUS_KEYS)


def test_racetrack_resets_steps_and_renders_the_configured_camera(racetrack):
    state = racetrack.reset(0)
    assert not state.terminated and state.speed_limit == 10.0 and abs(state.lane_offset) < 1e-9
    frame = racetrack.camera()
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8 and frame.mean() > 20
    state = racetrack.step(1.0, 0.0)
    assert state.progress > 1.5 and not state.terminated and state.expert_accel is not None


def test_racetrack_lanes_curve_and_their_geometry_is_rep103(racetrack):
    """Lane offset and heading error on the circular lanes agree with the lane's own centre line and tangent,
    rotated into REP-103 here independently of the backend."""
    state, headings, circular = racetrack.reset(2), [], 0
    while not (state.terminated or state.truncated):
        state = racetrack.step(*expert(state))
        v = racetrack._vehicle
        longitudinal, _ = v.lane.local_coordinates(v.position)
        h, centre = v.lane.heading_at(longitudinal), v.lane.position(longitudinal, 0)
        left = np.array([math.sin(h), math.cos(h)])  # highway-env's heading h is -h in REP-103; its y is -y
        offset = np.dot([v.position[0] - centre[0], centre[1] - v.position[1]], left)
        assert state.lane_offset == pytest.approx(offset, abs=1e-9)
        assert math.remainder(state.yaw - state.heading_error + h, 2 * math.pi) == pytest.approx(0, abs=1e-9)
        headings.append(state.yaw - state.heading_error)
        circular += isinstance(v.lane, CircularLane)
    assert circular > 50, "most of a lap is on the arcs"
    assert np.ptp(np.unwrap(headings)) > math.pi, "the lane turns by more than half a circle in an episode"


def test_on_the_racetrack_the_expert_keeps_the_road_and_straight_wheels_leave_it(racetrack):
    expert_endings, straight_endings, progress = [], [], []
    for seed in SEEDS:
        states, _ = drive(racetrack, seed, expert)
        expert_endings.append(ending(states))
        progress += [s.progress for s in states[1:]]
        states, _ = drive(racetrack, seed, lambda s: (0.0, 0.0))
        straight_endings.append((ending(states), len(states) - 1))
    assert expert_endings.count("offroad") == 0 and expert_endings.count("crash") <= 1, expert_endings
    assert np.mean(progress) > 1.5, "about 9 m/s on a 10 m/s track"
    assert all(end == "offroad" and steps < 60 for end, steps in straight_endings), straight_endings


def test_on_the_racetrack_the_expert_never_gives_way_to_the_other_lane(racetrack, monkeypatch):
    """All the racetrack's traffic goes its way: under a wobbly driver (the states DAgger labels), the cars in the
    other lane, predicted straight on out of a curve, made the expert stop for them in 36 of the 755 ticks this
    drive took."""
    yields = []
    must_yield = racetrack._must_yield
    monkeypatch.setattr(racetrack, "_must_yield", lambda: yields.append(must_yield()) or yields[-1])
    rng = np.random.default_rng(0)
    for seed in SEEDS:
        drive(racetrack, seed, lambda s: (s.expert_accel + rng.normal(0, 2.5), s.expert_steer + rng.normal(0, 0.3)))
    assert len(yields) > 300 and not any(yields), f"gave way in {sum(yields)} of {len(yields)} ticks"


def test_the_racetrack_preset_names_the_scenario():
    from sim_bridge.__main__ import config_from_args, parse_args
    root = Path(__file__).resolve().parents[2]
    cfg = config_from_args(parse_args(["--config", str(root / "configs/bridge/highway-racetrack.yaml")]))
    assert (cfg.backend, cfg.scenario, cfg.episode_steps, cfg.vehicles) == ("highway", "racetrack-v0", 150, 10)


@pytest.mark.parametrize("scenario, crashes", [("roundabout-v0", 0), ("intersection-v0", 1)])
def test_at_a_roundabout_and_an_intersection_the_expert_gives_way(scenario, crashes):
    """highway-env's IDM brakes only for a leader in its own lane: before the expert yielded, it cut into the
    roundabout's traffic in most episodes (crash-free 0.3 and 0.5 of 10 at the intersection)."""
    b = make_backend(BridgeConfig(scenario=scenario, episode_steps=100).validate())
    try:
        last = [drive(b, seed, expert)[0][-1] for seed in SEEDS]
    finally:
        b.close()
    endings = ["goal" if s.goal_reached else ending([s]) for s in last]
    assert endings.count("crash") <= crashes and "offroad" not in endings, endings
