"""End to end: the real bridge (highway-env) and the real node, separate processes, real DDS, in lockstep."""
from statistics import mean

from sim_bridge.launch import run_lockstep

STEPS = 300
BRIDGE_ARGS = ["--scenario", "highway-fast-v0", "--seed", "0", "--episode-steps", "100", "--max-steps", str(STEPS)]


def test_every_tick_gets_exactly_one_command_with_its_stamp_across_episodes(domain_env, tmp_path):
    run = run_lockstep(domain_env, tmp_path, "scripted", BRIDGE_ARGS)
    bridge, node = run.bridge, run.node
    assert bridge["ticks"] == STEPS
    assert bridge["timeouts"] == 0
    assert bridge["commands_missing"] == 0, "a tick went unanswered"
    assert bridge["commands_duplicate"] == 0, "a tick was answered twice"
    assert bridge["commands_unknown_stamp"] == 0, "a command carried a stamp the bridge never published"
    assert node["steps"] == STEPS and node["commands"] == STEPS
    # Episodes advance: the bridge ended at least two, numbered 0, 1, ... and the node saw the same numbers.
    ended = [e["episode"] for e in bridge["episodes"]]
    assert len(ended) >= 2 and ended == list(range(len(ended)))
    seen = [e["episode"] for e in node["episodes"]]
    assert seen == list(range(len(seen))) and len(seen) >= len(ended)
    assert all(e["length"] == 100 for e in bridge["episodes"] if e["truncated"]), bridge["episodes"]


def test_scripted_lane_keeping_outlives_random_on_the_same_seeds(domain_env, tmp_path):
    scripted = run_lockstep(domain_env, tmp_path, "scripted", BRIDGE_ARGS).bridge
    random = run_lockstep(domain_env, tmp_path, "random", BRIDGE_ARGS, node_args=["--seed", "3"]).bridge
    lengths = {name: {e["seed"]: e["length"] for e in run["episodes"]} for name, run in
               (("scripted", scripted), ("random", random))}
    shared = sorted(set(lengths["scripted"]) & set(lengths["random"]))
    assert len(shared) >= 2, lengths
    scripted_mean = mean(lengths["scripted"][s] for s in shared)
    random_mean = mean(lengths["random"][s] for s in shared)
    assert scripted_mean > random_mean, (lengths, shared)
    # Random driving leaves the road or crashes: its episodes end by termination, well before the time limit.
    assert all(e["terminated"] for e in random["episodes"]), random["episodes"]
