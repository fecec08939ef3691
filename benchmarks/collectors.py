"""Collectors that scale out: environment steps per second of one campaign round collected by K = 1 and K = 2
bridge + node pairs (`sf-rssm campaign --collectors K`) while the learner trains beside them, measured side by side
in one run. Written to BENCHMARKS.md.

    .venv/bin/python benchmarks/collectors.py [--steps 1200] [--repeats 3] [--train-ratio 32] [--file-s 3]

One base campaign makes round 0 (a random collection of `--steps`, then training to the train ratio) with the `cpu`
preset. Each measurement copies it and runs round 1 with `--collectors K`: the pairs drive the learned actor,
recording, while the learner trains on each file they close (every `--file-s` seconds; its update count is set by
the train ratio, so both K do the same learning work per step collected). The learner's progress during the
collection is read from the nodes' logs: the last model each node switched to before its bridge ended. The rate
of a round is all its steps over the longest pair's collection time (from the bridges' own summaries: the pairs
run at once). K = 1 and K = 2 alternate, so drift of
a shared machine hits both alike. Every process of a round shares the machine's cores: the ratio says what a
second collector buys on this machine, not on a bigger one.
"""
import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from report import write_section  # noqa: E402
from sim_bridge.launch import NODE_BIN  # noqa: E402


def campaign(out, steps, ratio, collectors=None, file_s=None, domain=0):
    args = [NODE_BIN, "campaign", "--out", out, "--rounds", "2" if collectors else "1", "--collect-steps", steps,
            "--train-ratio", ratio, "--eval-episodes", "1", "--configs", "cpu"]
    if collectors:
        args += ["--collectors", collectors, "--collector-file-s", file_s]
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.run([str(a) for a in args], capture_output=True, text=True, env=env, timeout=3600)
    if proc.returncode != 0:
        raise RuntimeError(f"{args} exited {proc.returncode}:\n{proc.stderr[-3000:]}")


def round_rate(out, collectors):
    """(env steps per second, steps, learner updates in the round, learner updates during the collection) of
    round 1's collection."""
    summaries = [json.loads((out / "logs" / f"round001_collect_c{i}_bridge.json").read_text())
                 for i in range(collectors)]
    steps = sum(s["ticks"] for s in summaries)
    seconds = max(s["ticks"] / s["steps_per_s"] for s in summaries)
    lines = (out / "rounds.csv").read_text().splitlines()
    header = lines[0].split(",")
    rows = [dict(zip(header, line.split(","))) for line in lines[1:]]
    start = int(rows[0]["train_steps"])
    reached = [int(m) for i in range(collectors)
               for m in re.findall(r"switched to model run@(\d+)",
                                   (out / "logs" / f"round001_collect_c{i}_node.log").read_text())]
    return steps / seconds, steps, int(rows[1]["train_steps"]) - start, max(reached, default=start) - start


def interval(values):
    return f"{statistics.mean(values):.2f} [{min(values):.2f}, {max(values):.2f}]"


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=1200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--train-ratio", type=float, default=32)
    p.add_argument("--file-s", type=float, default=3)
    args = p.parse_args()
    rates = {1: [], 2: []}
    updates = {1: [], 2: []}
    during = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        print(f"base campaign: round 0 of {args.steps} random steps, training to a ratio of {args.train_ratio}",
              flush=True)
        campaign(base, args.steps, args.train_ratio, domain=61)
        for repeat in range(args.repeats):
            for k in (1, 2):
                out = Path(tmp) / f"k{k}_{repeat}"
                shutil.copytree(base, out)
                campaign(out, args.steps, args.train_ratio, collectors=k, file_s=args.file_s, domain=62 + k)
                rate, steps, learned, while_collecting = round_rate(out, k)
                rates[k].append(rate)
                updates[k].append(learned)
                during[k].append(while_collecting)
                print(f"repeat {repeat}: {k} collector(s): {steps} steps at {rate:.1f} steps/s, "
                      f"{learned} learner updates, {while_collecting} of them during the collection", flush=True)
                shutil.rmtree(out)
    ratios = [b / a for a, b in zip(rates[1], rates[2], strict=True)]
    cores = os.cpu_count()
    body = (
        f"Round 1 of a `cpu`-preset campaign on highway-fast-v0, {args.steps} env steps collected by the learned "
        f"actor with the learner running (train ratio {args.train_ratio}), {args.repeats} repeats alternated, "
        f"{cores} cores shared by every process.\n\n"
        "| collectors | env steps/s, mean [min, max] | learner updates in the round | of them while collecting |\n"
        "|---|---|---|---|\n"
        + "".join(f"| {k} | {interval(rates[k])} | {statistics.mean(updates[k]):.0f} | "
                  f"{statistics.mean(during[k]):.0f} |\n" for k in (1, 2)) + "\n"
        f"2 over 1, per repeat: {', '.join(f'{r:.2f}' for r in ratios)}. Updates while collecting are a lower bound "
        "(the last save a node loaded before its bridge ended; a following learner saves every 10 s); the rest come "
        "after the collectors stop, when the learner catches up with the train ratio."
    )
    command = "python benchmarks/collectors.py" + "".join(
        f" --{k.replace('_', '-')} {v}" for k, v in vars(args).items() if v != p.get_default(k))
    write_section("collectors", command, body,
                  {"collectors_2_over_1_env_steps": f"{statistics.mean(ratios):.3f}", "collectors_cores": cores})


if __name__ == "__main__":
    main()
