"""Training speed on a busy machine: `sf-rssm train` updates per second with and without a CPU hog beside it, for
each thread setting, measured side by side in one run. Written to BENCHMARKS.md.

    .venv/bin/python benchmarks/contention.py [--seconds 40] [--rounds 2]

The hog is one Python process spinning on a core: what a laptop's browser or a second trainer does. Each setting
runs `sf-rssm train` (`cpu` preset, behaviour learning on) on the same fixture bags for `--seconds` of wall-clock,
then a Ctrl-C ends it and its own summary gives the updates per second. Settings:

* `2 threads`: `--threads 2` with libgomp's default wait (a thread spins about 3 ms at a barrier before it sleeps);
* `2 threads, passive`: the same, but threads sleep at once (`OMP_WAIT_POLICY=PASSIVE`);
* `1 thread`: `--threads 1`;
* `sf-rssm default`: no flag: the trainer chooses the count before each update from the load of the other
  processes (README "Threads").
"""
import argparse
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "scripts"))
import make_fixture_bags  # noqa: E402
from report import write_section  # noqa: E402
from sim_bridge.launch import NODE_BIN  # noqa: E402

SETTINGS = {
    "2 threads": (["--threads", "2"], {}),
    "2 threads, passive": (["--threads", "2"], {"OMP_WAIT_POLICY": "PASSIVE"}),
    "1 thread": (["--threads", "1"], {}),
    "sf-rssm default": ([], {}),
}


def clean_env(extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMP_", "GOMP_"))}
    return dict(env, **extra)


def updates_per_s(bags, out, args, env, seconds):
    """Trains for `seconds`, then interrupts; the summary line carries the rate."""
    cmd = [NODE_BIN, "train", "--bags", bags, "--configs", "cpu", "--set", "train.steps=100000", "--set",
           "train.checkpoint_every=100000", "--out", out, *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    time.sleep(seconds)
    proc.send_signal(signal.SIGINT)
    stdout, _ = proc.communicate(timeout=600)
    found = re.search(r"step (\d+) .* ([0-9.]+) updates/s", stdout)
    if proc.returncode != 0 or not found:
        raise RuntimeError(f"{cmd} exited {proc.returncode}: {stdout}")
    return int(found.group(1)), float(found.group(2))


def hog():
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=40.0)
    p.add_argument("--rounds", type=int, default=2)
    a = p.parse_args()
    rates = {(name, busy): [] for name in SETTINGS for busy in (False, True)}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        make_fixture_bags.make(tmp / "data", steps=300, episode_steps=150, seed=0)
        bags = tmp / "data" / "bags"
        for r in range(a.rounds):
            for busy in (False, True):
                hogging = hog() if busy else None
                try:
                    for i, (name, (args, env)) in enumerate(SETTINGS.items()):
                        out = tmp / f"run{r}_{int(busy)}_{i}"
                        steps, rate = updates_per_s(bags, out, args, clean_env(env), a.seconds)
                        rates[(name, busy)].append(rate)
                        print(f"round {r + 1} {'busy' if busy else 'idle'} {name}: {steps} updates, {rate:.3f}/s",
                              flush=True)
                finally:
                    if hogging:
                        hogging.kill()
                        hogging.wait()
    median = {key: statistics.median(values) for key, values in rates.items()}
    rows = [f"| {name} | {median[(name, False)]:.3f} | {median[(name, True)]:.3f} | "
            f"{median[(name, False)] / median[(name, True)]:.3f} |" for name in SETTINGS]
    figures = {f"contention_slowdown{suffix}": round(median[(name, False)] / median[(name, True)], 3)
               for suffix, name in (("", "sf-rssm default"), ("_2_threads", "2 threads"))}
    body = "\n".join([
        f"`sf-rssm train` (`cpu` preset, behaviour learning on) on 300 recorded steps, {a.seconds:.0f} s of training "
        f"per setting, idle and beside one spinning process, {a.rounds} rounds alternated; medians of the updates "
        "per second each run's summary reports. On two cores a hog holding one leaves about half the machine: a "
        "setting that copes takes at most about twice its idle time per update (issue 12's goal: at most 2.5).",
        "",
        "| setting | idle updates/s | busy updates/s | update time busy / idle |",
        "|---|---|---|---|",
        *rows,
    ])
    command = "python benchmarks/contention.py " + " ".join(sys.argv[1:])
    write_section("contention", command.strip(), body, figures)


if __name__ == "__main__":
    main()
