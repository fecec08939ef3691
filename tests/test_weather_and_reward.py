"""The six conditions and the CARLA-style reward through the real bridge and node, on highway-env (the SUMO
backend has its own end-to-end test). The scripted driver steers from /sim/status, not from the camera, so runs
that differ only in the condition drive the same trajectory and differ only in their pixels."""
import numpy as np
from sim_bridge.launch import run_lockstep

STEPS = 30


def dumped_run(env, tmp_path, name, *bridge_args):
    dump = tmp_path / f"{name}.npz"
    run_lockstep(env, tmp_path, "scripted", ["--seed", "4", "--episode-steps", "100", "--max-steps", str(STEPS),
                                             "--dump-steps", str(dump), *bridge_args], name=name)
    return np.load(dump)


def test_conditions_change_every_frame_of_highway_env_and_nothing_else(domain_env, tmp_path):
    plain = dumped_run(domain_env, tmp_path, "default")
    for condition in ("hard_rain_noon", "wet_cloudy_sunset", "variable"):
        weather = dumped_run(domain_env, tmp_path, condition, "--condition", condition)
        assert np.array_equal(plain["reward"], weather["reward"]), condition
        assert np.array_equal(plain["steer"], weather["steer"]), condition
        changed = np.abs(plain["image"].astype(int) - weather["image"].astype(int)).mean(axis=(1, 2, 3))
        assert changed.min() > 2, (condition, changed)
    again = dumped_run(domain_env, tmp_path, "variable_again", "--condition", "variable")
    assert np.array_equal(weather["image"], again["image"]), "a condition is seeded: the same run twice is the same"


def test_highway_env_can_use_the_carla_reward(domain_env, tmp_path):
    native = dumped_run(domain_env, tmp_path, "native")
    carla = dumped_run(domain_env, tmp_path, "carla", "--reward", "carla")
    assert native["reward"][1:].max() <= 1.0, "highway-env's own reward is normalised to [0, 1]"
    # About 25 m/s for 0.2 s per tick, less the steering term: several metres a tick.
    assert carla["reward"][1:].mean() > 3.0 and not np.allclose(native["reward"], carla["reward"])
