"""Does the curiosity notice novelty? Trains the quickstart model on highway-fast-v0 (scripts/run.sh's campaign:
the noisy expert's 1500 steps, 300 world-model updates, 3 rounds of 300 with behaviour learning, `cpu` preset),
then drives it greedily for --steps lockstep ticks per held-out seed on its own scenario and on scenarios it never
saw, reading every /sf_rssm/curiosity message. Each drive is one sample (its mean curiosity); the figure is the
mean over the novel scenario's drives over the mean over the familiar ones, with a bootstrap interval over drives.

The seeds (3,000,000 up) are below no campaign's (< 2,000,000) and apart from `sf-rssm evaluate`'s (2,000,000):
the normaliser comes from the training batches, nothing here is tuned on them.

    .venv/bin/python benchmarks/curiosity.py                      # train, then drive; about 20 minutes on 2 cores
    .venv/bin/python benchmarks/curiosity.py --campaign DIR       # drive a campaign already trained
    .venv/bin/python benchmarks/curiosity.py --set curiosity.form=deter_l2   # the Eq. 15 ablation
"""
import argparse
import json
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NODE = ROOT / "target" / "release" / "sf-rssm"
BRIDGE = ROOT / ".venv" / "bin" / "sim-bridge"
FAMILIAR = "highway-fast-v0"
SEED_BASE = 3_000_000


def campaign(out, overrides):
    command = [str(NODE), "campaign", "--bridge", str(BRIDGE), "--out", str(out), "--rounds", "3",
               "--collect-steps", "1500", "--train-updates", "300", "--prefill-policy", "expert",
               "--prefill-noise", "0.2", "--pretrain-updates", "300",
               "--bridge-config", str(ROOT / "configs/bridge/highway-fast.yaml"), "--reward", "carla",
               "--eval-episodes", "2", "--configs", "cpu"]
    for item in overrides:
        command += ["--set", item]
    print("[curiosity] " + " ".join(command), flush=True)
    subprocess.run(command, check=True)


def drive(run, scenario, seed, steps, logs):
    """One greedy drive of `steps` lockstep ticks from `seed`; returns every curiosity value published."""
    tag = f"{scenario}-{seed}"
    echo = subprocess.Popen([str(NODE), "echo", "/sf_rssm/curiosity", "--count", str(steps), "--timeout", "240"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    node_log = open(logs / f"node-{tag}.log", "w")
    node = subprocess.Popen([str(NODE), "drive", "--checkpoint", str(run), "--greedy", "--progress-every", "60"],
                            stdout=node_log, stderr=subprocess.STDOUT)
    try:
        subprocess.run([str(BRIDGE), "--config", str(ROOT / "configs/bridge/highway-fast.yaml"), "--scenario",
                        scenario, "--seed", str(seed), "--episode-steps", str(steps), "--max-steps", str(steps),
                        "--summary", str(logs / f"bridge-{tag}.json")],
                       check=True, stdout=subprocess.DEVNULL, stderr=open(logs / f"bridge-{tag}.log", "w"))
        out, _ = echo.communicate(timeout=120)
    finally:
        node.send_signal(signal.SIGINT)
        node.wait(timeout=60)
        if echo.poll() is None:
            echo.kill()
            echo.wait()
    values = [float(m.group(1)) for m in re.finditer(r"^data:\s*(\S+)", out, re.M)]
    if len(values) < steps * 0.9:
        raise RuntimeError(f"{tag}: heard {len(values)} of {steps} curiosity messages (logs in {logs})")
    return values


def mean(xs):
    return sum(xs) / len(xs)


def ratio_interval(novel, familiar, draws=10_000, seed=0):
    """The 5th and 95th percentiles of mean(novel) / mean(familiar) over drives resampled with replacement."""
    rng = random.Random(seed)
    ratios = sorted(mean(rng.choices(novel, k=len(novel))) / mean(rng.choices(familiar, k=len(familiar)))
                    for _ in range(draws))
    return ratios[int(0.05 * draws)], ratios[int(0.95 * draws)]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--campaign", type=Path, help="a trained campaign folder (skips training)")
    parser.add_argument("--out", type=Path, help="where the campaign is trained (default: a temp folder)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], help="config override for training")
    parser.add_argument("--novel", nargs="+", default=["roundabout-v0", "racetrack-v0"],
                        help="unseen scenarios; the figure is the first's")
    parser.add_argument("--episodes", type=int, default=5, help="held-out drives per scenario")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--seed-base", type=int, default=SEED_BASE, help="development looks elsewhere")
    parser.add_argument("--no-write", action="store_true", help="print, leave BENCHMARKS.md alone")
    args = parser.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    started = time.time()
    folder = args.campaign
    if folder is None:
        folder = args.out or Path(tempfile.mkdtemp(prefix="curiosity-")) / "campaign"
        campaign(folder, args.overrides)
    trained_min = (time.time() - started) / 60
    run = folder / "run"
    config = (run / "config.yaml").read_text()
    form = re.search(r"^\s+form:\s*(\S+)", config, re.M)
    form = form.group(1) if form else "deter_l2 (saved before curiosity.form)"
    progress = json.loads((run / "progress.json").read_text())
    logs = Path(tempfile.mkdtemp(prefix="curiosity-logs-"))
    per_scenario = {}
    for scenario in [FAMILIAR] + args.novel:
        per_scenario[scenario] = []
        for i in range(args.episodes):
            seed = args.seed_base + 1000 * i
            values = drive(run, scenario, seed, args.steps, logs)
            per_scenario[scenario].append(mean(values))
            print(f"[curiosity] {scenario} seed {seed}: mean {mean(values):.4f} over {len(values)} steps "
                  f"(min {min(values):.3f}, max {max(values):.3f})", flush=True)
    familiar = per_scenario[FAMILIAR]
    rows = ["| scenario | drives | mean curiosity | sd over drives | over familiar (90% bootstrap) |",
            "|---|---|---|---|---|"]
    figures = {}
    for scenario, xs in per_scenario.items():
        sd = (sum((x - mean(xs)) ** 2 for x in xs) / max(1, len(xs) - 1)) ** 0.5
        ratio = mean(xs) / mean(familiar)
        lo, hi = ratio_interval(xs, familiar)
        rows.append(f"| {scenario}{' (trained on)' if scenario == FAMILIAR else ''} | {len(xs)} | {mean(xs):.4f} "
                    f"| {sd:.4f} | {ratio:.2f} [{lo:.2f}, {hi:.2f}] |")
        if scenario == args.novel[0]:
            figures["curiosity_novel_over_familiar"] = f"{ratio:.2f}"
    novelty = (progress.get("behavior") or {}).get("novelty")
    body = "\n".join([
        f"The quickstart model (highway-fast-v0, `cpu` preset, 3 rounds x 300 updates after 300 of pretraining, "
        f"{progress['env_steps']} env steps, update {progress['step']}; curiosity.form {form}; "
        f"overrides {args.overrides or 'none'}), driven greedily for {args.steps} lockstep ticks from each held-out "
        f"seed {args.seed_base} + 1000 i, i < {args.episodes}, per scenario; a drive's sample is the mean of its "
        f"/sf_rssm/curiosity messages. Training took {trained_min:.1f} min; all {(time.time() - started) / 60:.1f} "
        f"min. The training mean the node divides by: {novelty}.",
        "", *rows, "",
        "Per drive: " + "; ".join(f"{s}: " + ", ".join(f"{x:.3f}" for x in xs) for s, xs in per_scenario.items()),
        "", "Goal: curiosity_novel_over_familiar (the first unseen scenario's mean over the familiar one's) at "
        "least 1.5; Eq. 15's distance gave 0.98-1.03 (issue 32)."])
    command = "benchmarks/curiosity.py " + " ".join(sys.argv[1:])
    if args.no_write:
        print(body)
        print(figures)
    else:
        write_section("curiosity_novelty", command.strip(), body, figures)


if __name__ == "__main__":
    main()
