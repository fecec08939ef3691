"""Campaign throughput: learner updates per hour of wall-clock in a campaign round that collects, then trains, then
evaluates (the default) against one whose collection overlaps its training (`--collectors 1`: the learner trains
while the node drives, and the node hot-reloads each save), measured side by side in one run. Written to
BENCHMARKS.md.

    .venv/bin/python benchmarks/campaign_overlap.py [--steps 1500] [--updates 300] [--eval-episodes 10] [--repeats 2]

One base campaign makes round 0 (`--steps` random-action steps, `--updates` updates) with the `cpu` preset. Each
measurement copies it and runs round 1: `--steps` steps collected by the learned actor, `--updates` more updates,
`--eval-episodes` greedy episodes. The two ways alternate, so drift of a shared machine hits both alike. Both train
with the thread count the trainer chooses (one per core the other processes leave idle). A round's rate is its
updates over its wall-clock from rounds.csv, collection, training and evaluation included: what a campaign's user
waits for.
"""
import argparse
import json
import os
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

WAYS = {"collect, then train": [], "overlapped (--collectors 1)": ["--collectors", "1", "--collector-file-s", "5"]}


def campaign(out, a, rounds, extra=(), domain=0):
    args = [NODE_BIN, "campaign", "--out", out, "--rounds", rounds, "--collect-steps", a.steps,
            "--pretrain-updates", 0, "--train-updates", a.updates, "--eval-episodes", a.eval_episodes,
            "--configs", "cpu", "--reward", "carla", "--episode-steps", 150, *extra]
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.run([str(x) for x in args], capture_output=True, text=True, env=env, timeout=7200)
    if proc.returncode != 0:
        raise RuntimeError(f"{args} exited {proc.returncode}:\n{proc.stderr[-3000:]}")


def round_one(out):
    """(updates, wall-clock seconds, collection seconds, evaluation seconds) of round 1."""
    lines = (out / "rounds.csv").read_text().splitlines()
    rows = [dict(zip(lines[0].split(","), line.split(","))) for line in lines[1:]]
    updates = int(rows[1]["train_steps"]) - int(rows[0]["train_steps"])
    wall = float(rows[1]["wall_s"]) - float(rows[0]["wall_s"])

    def bridge_seconds(pattern):
        return max(s["ticks"] / s["steps_per_s"]
                   for s in (json.loads(p.read_text()) for p in (out / "logs").glob(pattern)))
    return updates, wall, bridge_seconds("round001_collect*_bridge.json"), bridge_seconds("round001_eval_bridge.json")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--updates", type=int, default=300)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args()
    measured = {way: [] for way in WAYS}
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        print(f"base campaign: round 0 of {args.steps} random steps and {args.updates} updates", flush=True)
        campaign(base, args, 1, domain=71)
        for repeat in range(args.repeats):
            for i, (way, flags) in enumerate(WAYS.items()):
                out = Path(tmp) / f"way{i}_{repeat}"
                shutil.copytree(base, out)
                campaign(out, args, 2, flags, domain=72 + i)
                updates, wall, collect, evaluate = round_one(out)
                measured[way].append((updates, wall, collect, evaluate))
                print(f"repeat {repeat}, {way}: {updates} updates in {wall:.0f} s (collection {collect:.0f} s, "
                      f"evaluation {evaluate:.0f} s)", flush=True)
                shutil.rmtree(out)
    per_hour = {way: [3600 * u / w for u, w, _, _ in rows] for way, rows in measured.items()}
    (default, default_rates), (overlap, overlap_rates) = per_hour.items()
    ratios = [b / a for a, b in zip(default_rates, overlap_rates, strict=True)]
    rows = "".join(
        f"| {way} | {statistics.mean(r):.0f} [{min(r):.0f}, {max(r):.0f}] | "
        f"{statistics.mean(w for _, w, _, _ in measured[way]):.0f} | "
        f"{statistics.mean(c for _, _, c, _ in measured[way]):.0f} | "
        f"{statistics.mean(e for _, _, _, e in measured[way]):.0f} |\n" for way, r in per_hour.items())
    body = (
        f"Round 1 of a `cpu`-preset campaign on highway-fast-v0 (CARLA reward): {args.steps} env steps collected by "
        f"the learned actor, {args.updates} updates, {args.eval_episodes} evaluation episodes; {args.repeats} repeats "
        f"alternated, {os.cpu_count()} cores shared by every process.\n\n"
        "| round | updates per hour, mean [min, max] | round wall-clock [s] | collection [s] | evaluation [s] |\n"
        "|---|---|---|---|---|\n" + rows + "\n"
        f"Overlapped over collect-then-train, per repeat: {', '.join(f'{r:.2f}' for r in ratios)}."
    )
    command = "python benchmarks/campaign_overlap.py" + "".join(
        f" --{k.replace('_', '-')} {v}" for k, v in vars(args).items() if v != p.get_default(k))
    write_section("campaign-overlap", command, body, {
        "campaign_updates_per_hour": f"{statistics.mean(default_rates):.0f}",
        "campaign_updates_per_hour_overlapped": f"{statistics.mean(overlap_rates):.0f}",
        "campaign_updates_per_hour_ratio": f"{statistics.mean(ratios):.3f}"})


if __name__ == "__main__":
    main()
