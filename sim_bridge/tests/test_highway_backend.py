import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from sim_bridge.backends import RADAR_RANGE_M, make_backend
from sim_bridge.config import HIGHWAY_SCENARIOS, BridgeConfig, ConfigError
from sim_bridge.launch import claim_domain, local_env, release_domain

from sim_bridge import messages

BRIDGE_BIN = Path(sys.executable).parent / "sim-bridge"


@pytest.fixture(scope="module")
def backend():
    b = make_backend(BridgeConfig(episode_steps=12).validate())
    yield b
    b.close()


def test_camera_is_rgb8_of_the_configured_size_and_not_black(backend):
    backend.reset(0)
    frame = backend.camera()
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
    assert frame.mean() > 20, "highway-env renders black frames when drawing is disabled"
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 3, "road, markings and cars give several colours"


def road_columns(row):
    """The columns of a frame row that show road or marking (not grass)."""
    return np.flatnonzero(np.abs(row.astype(int) - (70, 96, 62)).sum(axis=1) > 30)


def test_the_birdseye_camera_turns_with_the_ego_so_a_heading_error_tilts_the_lanes():
    b = make_backend(BridgeConfig(birdseye=True).validate())
    try:
        b.reset(0)
        b.env.vehicle.heading = 0.0  # along the road
        straight = b.camera()
        # Heading up: the road's edges run straight up the frame.
        top, bottom = road_columns(straight[0]), road_columns(straight[-1])
        assert abs(top.min() - bottom.min()) <= 1 and abs(top.max() - bottom.max()) <= 1
        assert 20 <= len(top) <= 40, "a 3-lane road (12 m) at 2 px/m, plus its markings"
        b.env.vehicle.heading = -0.1  # 0.1 rad to the left of the road (highway-env's angles grow clockwise)
        tilted = b.camera()
        # The road now runs off to the right ahead: about 0.1 rad x 32 m = 6 px from the top row to the bottom.
        shift = road_columns(tilted[0]).min() - road_columns(tilted[-1]).min()
        assert shift >= 4, f"the lanes tilted by {shift} px"
    finally:
        b.close()


def test_the_birdseye_camera_can_look_far_ahead_at_the_lateral_resolution():
    """A leader 40 m ahead, where a car at 25 m/s keeps its 1.5 s gap, is out of the square 2 px/m view (20 m
    ahead) and in one of 1 px/m along the heading with the ego low in the frame; the lanes stay as wide."""
    leader_rows, bottoms = [], []
    for framing in ({}, {"birdseye_forward_ppm": 1.0, "birdseye_ego_row": 0.85}):
        b = make_backend(BridgeConfig(birdseye=True, **framing).validate())
        try:
            b.reset(0)
            ego = b.env.vehicle
            ego.heading = 0.0
            leader = next(v for v in b.env.road.vehicles if v is not ego)
            leader.position, leader.heading = ego.position + np.array([-1000.0, 0.0]), 0.0
            without = b.camera()
            leader.position = ego.position + np.array([40.0, 0.0])
            with_leader = b.camera()
        finally:
            b.close()
        leader_rows.append(np.flatnonzero((with_leader != without).any(axis=(1, 2))))
        bottoms.append(with_leader[-1])
    assert len(leader_rows[0]) == 0, f"the square view shows the leader at rows {leader_rows[0]}"
    # The ego is 0.85 x 64 = 54 rows down; 40 m ahead at 1 px/m is 40 rows above it, the car 5 rows long.
    assert leader_rows[1].min() >= 54 - 40 - 4 and leader_rows[1].max() <= 54 - 40 + 4, leader_rows[1]
    assert len(road_columns(bottoms[0])) == len(road_columns(bottoms[1])), "the same lateral scale"


def test_same_seed_same_frames(backend):
    backend.reset(5)
    first = [backend.camera()] + [(backend.step(0.0, 0.0), backend.camera())[1] for _ in range(3)]
    backend.reset(5)
    second = [backend.camera()] + [(backend.step(0.0, 0.0), backend.camera())[1] for _ in range(3)]
    assert all(np.array_equal(a, b) for a, b in zip(first, second))


def test_steering_left_moves_left_in_rep103(backend):
    start = backend.reset(1)
    state = start
    for _ in range(3):
        state = backend.step(0.0, 0.05)
    assert state.y > start.y and state.yaw > 0 and state.yaw_rate > 0
    assert state.progress > 0 and state.lane_offset != 0


def test_time_limit_truncates_at_exactly_episode_steps(backend):
    backend.reset(2)
    flags = [backend.step(0.0, 0.0) for _ in range(12)]
    assert not any(s.truncated or s.terminated for s in flags[:-1])
    assert flags[-1].truncated and not flags[-1].terminated


def test_status_message_carries_every_contract_key(backend):
    state = backend.reset(0)
    msg = messages.status_msg(state, messages.stamp_of(3, 0.2), 4, 3, backend.name, "default", 0.2)
    values = {kv.key: kv.value for kv in msg.status[0].values}
    for key in ("episode", "step", "reward", "terminated", "truncated", "collision_impulse", "lane_offset",
                "heading_error", "progress", "speed_limit", "lead_gap", "lead_closing", "backend", "condition"):
        assert key in values
    assert values["episode"] == "4" and values["terminated"] == "false"
    assert msg.header.stamp.sec == 0 and msg.header.stamp.nanosec == 600_000_000


def test_the_radar_reports_the_nearest_car_ahead_in_the_ego_lane(backend):
    state = backend.reset(5)
    ego = backend.env.unwrapped.vehicle
    ahead = [v for v in ego.road.vehicles if v is not ego and v.lane_index == ego.lane_index
             and ego.lane_distance_to(v) > 0]
    assert ahead, "highway-fast-v0 starts with traffic ahead in every lane"
    leader = min(ahead, key=ego.lane_distance_to)
    gap = ego.lane_distance_to(leader) - ego.LENGTH
    assert gap < RADAR_RANGE_M, "seed 5 starts with a leader in range"
    assert state.lead_gap == pytest.approx(gap, abs=0.05)
    assert state.lead_closing == pytest.approx(ego.speed - leader.speed)


@pytest.mark.parametrize("field,value,message", [
    ("scenario", "monaco-v0", "unknown highway-env environment 'monaco-v0'"),
    ("image_width", 4, "image width 4 is impossible"),
    ("image_height", 100000, "image height 100000 is impossible"),
    ("policy_hz", 0.0, "policy_hz must be positive"),
    ("backend", "carla", "unknown backend 'carla'"),
])
def test_bad_configuration_is_a_clear_error(field, value, message):
    with pytest.raises(ConfigError, match=message):
        BridgeConfig(**{field: value}).validate()


def test_cli_reports_bad_configuration_in_one_line_and_exit_2():
    proc = subprocess.run([str(BRIDGE_BIN), "--image-size", "64by64"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "sim-bridge: error: --image-size '64by64' must look like 64x64"
    proc = subprocess.run([str(BRIDGE_BIN), "--scenario", "nope"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "unknown highway-env environment 'nope'; drivable: exit-v0" in proc.stderr


def test_lockstep_without_a_node_fails_clearly(tmp_path):
    domain = claim_domain()  # a domain no node of another test on this machine is on
    try:
        proc = subprocess.run([str(BRIDGE_BIN), "--wait-for-node", "1"], capture_output=True, text=True, timeout=60,
                              env=local_env(domain))
    finally:
        release_domain(domain)
    assert proc.returncode == 3
    assert "is `sf-rssm drive` running with the same ROS_DOMAIN_ID?" in proc.stderr


def test_highway_v0_runs_too():
    b = make_backend(BridgeConfig(scenario="highway-v0", image_width=96, image_height=48).validate())
    try:
        b.reset(0)
        assert b.env.config["simulation_frequency"] == 15, "highway-v0 simulates 3 steps a tick at 5 Hz"
        assert b.camera().shape == (48, 96, 3)
        assert b.step(1.0, 0.0).speed > 0
    finally:
        b.close()


def test_yaml_config_is_layered_under_the_flags(tmp_path):
    from sim_bridge.__main__ import config_from_args, parse_args
    root = Path(__file__).resolve().parents[2]
    cfg = config_from_args(parse_args(["--config", str(root / "configs/bridge/highway.yaml"), "--seed", "9"]))
    assert (cfg.scenario, cfg.vehicles, cfg.seed) == ("highway-v0", 50, 9)
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenario: highway-v0\nlanes: 7\n")
    with pytest.raises(ConfigError, match="unknown settings lanes"):
        config_from_args(parse_args(["--config", str(bad)]))


@pytest.mark.parametrize("scenario", HIGHWAY_SCENARIOS)
def test_every_listed_environment_is_driven_through_the_contract(scenario):
    """Continuous control, the configured camera, finite rewards, and the time limit at exactly episode_steps ticks
    (counted by the backend: two-way, merge and lane keeping have none of their own)."""
    b = make_backend(BridgeConfig(scenario=scenario, episode_steps=6, image_width=48, image_height=32).validate())
    try:
        state = b.reset(0)
        assert b.camera().shape == (32, 48, 3)
        states = []
        while not (state.terminated or state.truncated):
            state = b.step(state.expert_accel, state.expert_steer)
            states.append(state)
        assert states[0].progress > 0 and all(np.isfinite(s.reward) for s in states)
        assert (len(states) == 6 and states[-1].truncated) or states[-1].terminated, states[-1]
    finally:
        b.close()


def test_leaving_the_road_ends_an_episode_where_the_environment_itself_drives_on():
    """roundabout-v0 never ends off the road by its own rules; the backend does, and does not call it a goal."""
    b = make_backend(BridgeConfig(scenario="roundabout-v0", episode_steps=40).validate())
    try:
        state, ticks = b.reset(2), 0
        while not (state.terminated or state.truncated):
            state, ticks = b.step(0.0, 0.0), ticks + 1
        assert state.terminated and not b._vehicle.on_road and not state.goal_reached
        assert state.collision_impulse == 0 and ticks < 40
    finally:
        b.close()
