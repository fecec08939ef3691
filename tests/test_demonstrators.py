"""The drivers that bootstrap learning and the baselines it is measured against, end to end through the bridge:
the privileged expert drives, the zero action goes straight, and a noisy demonstrator records what it executed."""
import statistics

from conftest import next_domain_env
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from sim_bridge.launch import run_lockstep

HIGHWAY = ["--scenario", "highway-fast-v0", "--reward", "carla", "--episode-steps", "150"]


def test_the_expert_drives_where_the_zero_action_crashes(tmp_path):
    """Seeds 1000002-1000004 of highway-fast-v0: traffic ahead that only braking or a lane change avoids."""
    env = next_domain_env()
    runs = {policy: run_lockstep(env, tmp_path, policy, [*HIGHWAY, "--seed", "1000002", "--max-episodes", "3"],
                                 timeout=300).bridge["episodes"] for policy in ("expert", "zero")}
    expert, zero = runs["expert"], runs["zero"]
    assert all(e["truncated"] and not e["terminated"] for e in expert), expert
    assert all(e["distance_m"] > 500 for e in expert)
    assert sum(e["crashed"] for e in zero) >= 2, "keeping 25 m/s straight runs into the traffic"
    assert statistics.fmean(e["carla_return"] for e in expert) > statistics.fmean(e["carla_return"] for e in zero)


def test_a_noisy_demonstrator_records_the_actions_it_executed_and_its_settings(tmp_path):
    env = next_domain_env()
    bridge_args = [*HIGHWAY, "--episode-steps", "60", "--seed", "3", "--max-steps", "240"]
    run = run_lockstep(env, tmp_path, "scripted", bridge_args,
                       node_args=["--record", str(tmp_path / "bags"), "--action-noise", "0.4", "--max-steer", "0.1",
                                  "--seed", "3"], timeout=300)
    (bag,) = run.node["bags"]
    with open(bag, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}["sf_rssm"]
        actions = [msg.axes for _, _, _, msg in reader.iter_decoded_messages(topics=["/sf_rssm/action"])]
    assert (metadata["policy"], metadata["max_steer"], metadata["action_noise"]) == ("scripted", "0.1", "0.4")
    assert len(actions) == 240
    steer = [a[0] for a in actions]
    assert all(-1 <= s <= 1 for s in steer)
    # The clean lane keeper on a straight road steers by a few hundredths; the recorded steer carries the noise.
    assert statistics.pstdev(steer) > 0.05, statistics.pstdev(steer)
    episodes = run.bridge["episodes"]
    assert sum(e["truncated"] for e in episodes) >= 1, "noise at this level still leaves drivable episodes"
