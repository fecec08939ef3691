"""Generates tiny fixture bags from the real bridge and node, for tests and for trying the bag tools.

    .venv/bin/python scripts/make_fixture_bags.py OUT_DIR [--steps 200] [--episode-steps 80] [--seed 0]

OUT_DIR/bags/ gets the node's MCAP recording of a seeded highway-fast-v0 lockstep run with the scripted policy;
OUT_DIR/bridge_steps.npz holds what the bridge published at each tick (images, rewards, flags) and the controls it
applied, the ground truth the dataset round trip is checked against; OUT_DIR/*.json are the run summaries.
"""
import argparse
import json
import os
import sys
from pathlib import Path

from sim_bridge.launch import local_env, run_lockstep


def make(out_dir, steps=200, episode_steps=80, seed=0, domain=None, policy="scripted"):
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    domain = domain if domain is not None else 150 + os.getpid() % 80
    bridge_args = ["--scenario", "highway-fast-v0", "--seed", str(seed), "--episode-steps", str(episode_steps),
                   "--max-steps", str(steps), "--dump-steps", str(out_dir / "bridge_steps.npz")]
    return run_lockstep(local_env(domain), out_dir, policy, bridge_args,
                        node_args=["--record", str(out_dir / "bags"), "--seed", str(seed)], name="fixture")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out_dir")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--episode-steps", type=int, default=80)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--policy", default="scripted", choices=["scripted", "random"])
    args = p.parse_args()
    run = make(args.out_dir, args.steps, args.episode_steps, args.seed, policy=args.policy)
    print(json.dumps({"ticks": run.bridge["ticks"], "bags": run.node["bags"],
                      "recorded_messages": run.node["recorded_messages"]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
