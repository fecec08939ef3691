"""The driving metrics of the bridge's episode records, through its real run loop and --summary file: a
free-running bridge on a private ROS domain with no node, so every tick applies the safe brake."""
import json
import signal

import numpy as np
import pytest
from sim_bridge.backends import EGO_MASS_KG, EgoState, make_backend
from sim_bridge.bridge import EpisodeRecord, run_bridge
from sim_bridge.config import BridgeConfig
from sim_bridge.launch import claim_domain, release_domain
from sim_bridge.rewards import CarlaReward
from sim_bridge.vehicle import VehicleLimits

LIMITS = VehicleLimits()


def state(progress=0.0, speed=0.0, reward=0.0, terminated=False, truncated=False, impulse=0.0):
    return EgoState(x=0.0, y=0.0, yaw=0.0, speed=speed, vx=speed, vy=0.0, yaw_rate=0.0, reward=reward,
                    terminated=terminated, truncated=truncated, collision_impulse=impulse, lane_offset=0.0,
                    heading_error=0.0, progress=progress, speed_limit=30.0)


class ScriptedBackend:
    """Plays fixed episodes: each a list of the states its steps lead to, the last one ending it."""
    name = "scripted"
    dt = 0.2
    limits = LIMITS

    def __init__(self, episodes):
        self.episodes, self.applied = episodes, []

    def reset(self, seed):
        self.steps = iter(self.episodes[seed])
        return state(speed=10.0)

    def step(self, accel, steer):
        self.applied.append((accel, steer))
        return next(self.steps)

    def camera(self):
        return np.full((64, 64, 3), 90, dtype=np.uint8)

    def close(self):
        pass


@pytest.fixture
def private_domain(monkeypatch):
    """A DDS domain of this test's own, claimed on the machine (another session's node on it would answer this
    bridge); the SIGINT and SIGTERM handlers the bridge installs are put back."""
    domain = claim_domain()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, handler in handlers.items():
        signal.signal(s, handler)
    release_domain(domain)


def free_running(tmp_path, **settings):
    return BridgeConfig(lockstep=False, wait_for_node_s=0.0, realtime_factor=50.0, command_timeout_s=0.01,
                        summary=str(tmp_path / "summary.json"), **settings).validate()


def test_episode_records_carry_distance_speed_ending_and_the_carla_return(private_domain, tmp_path):
    crash = [state(1.0, 8.0, 0.5), state(2.0, 6.0, 0.5), state(3.0, 4.0, 0.5, terminated=True, impulse=6000.0)]
    offroad = [state(4.0, 12.0, 0.25), state(5.0, 14.0, 0.25, terminated=True)]
    time_limit = [state(1.5, 7.0, 1.0), state(2.5, 9.0, 1.0, truncated=True)]
    backend = ScriptedBackend([crash, offroad, time_limit])
    run_bridge(free_running(tmp_path, reward="highway", max_episodes=3), backend)
    episodes = json.loads((tmp_path / "summary.json").read_text())["episodes"]
    assert backend.applied == [(-LIMITS.max_accel, 0.0)] * 7, "no node: every tick brakes with straight wheels"
    got = [(e["length"], e["distance_m"], e["mean_speed"], e["crashed"], e["offroad"], e["terminated"],
            e["truncated"]) for e in episodes]
    assert got == [(3, 6.0, 6.0, True, False, True, False), (2, 9.0, 13.0, False, True, True, False),
                   (2, 4.0, 8.0, False, False, False, True)]
    # The configured reward (here the backend's own) and the CARLA one side by side.
    assert [e["episode_return"] for e in episodes] == [1.5, 0.5, 2.0]
    assert [e["carla_return"] for e in episodes] == pytest.approx([6.0 - 0.6, 9.0, 4.0])


def test_the_carla_return_charges_the_applied_steering():
    record = EpisodeRecord(episode=0, seed=0)
    record.add_step(state(progress=5.0, speed=25.0), steer=-0.5)
    record.add_step(state(progress=4.0, speed=20.0, impulse=EGO_MASS_KG * 20.0, terminated=True), steer=0.25)
    record.end(state(terminated=True, impulse=EGO_MASS_KG * 20.0))
    carla = CarlaReward()
    assert record.carla_return == pytest.approx(carla(5.0, 0.0, -0.5) + carla(4.0, EGO_MASS_KG * 20.0, 0.25))
    assert record.carla_return == pytest.approx(9.0 - 0.75 - 3.0)
    assert (record.length, record.distance_m, record.mean_speed, record.crashed, record.offroad) == \
        (2, 9.0, 22.5, True, False)


def test_a_braking_ego_on_highway_env_is_measured_in_metres_and_m_per_s(private_domain, tmp_path):
    """Full braking from 25 m/s on an empty highway-fast road (one physics step of 0.2 s per tick): the speed
    after tick k is 25 - k m/s and the ego covers 0.2 (26 - k) m in it."""
    config = free_running(tmp_path, scenario="highway-fast-v0", vehicles=0, episode_steps=10, max_episodes=1)
    backend = make_backend(config)
    try:
        run_bridge(config, backend)
    finally:
        backend.close()
    (episode,) = json.loads((tmp_path / "summary.json").read_text())["episodes"]
    assert episode["length"] == 10 and episode["truncated"] and not (episode["crashed"] or episode["offroad"])
    assert episode["mean_speed"] == pytest.approx(19.5)
    assert episode["distance_m"] == pytest.approx(0.2 * sum(26 - k for k in range(1, 11)), rel=1e-6)
    assert episode["carla_return"] == pytest.approx(episode["distance_m"])
    assert episode["episode_return"] < 0.5 * episode["carla_return"], "highway-env's reward is at most 1 a tick"
