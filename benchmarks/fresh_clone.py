"""Fresh-clone CI runs in a row: each clones this checkout's HEAD into an empty folder and runs `bash .ci/run` there
(setup from nothing, then every test), one of them beside a CPU hog spinning for the whole run; then the split test's
steps lost, read from its own output in the last clone.

    .venv/bin/python benchmarks/fresh_clone.py [--runs 3] [--hog-run 2] [--keep]

Stops at the first failing run: the figure is the number of consecutive passes. Nothing else may run meanwhile.
"""
import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from report import write_section  # noqa: E402

LOGS = Path(tempfile.gettempdir()) / "sf_rssm_fresh_clone"


def clone():
    folder = Path(tempfile.mkdtemp(prefix="sf_rssm_clone_"))
    subprocess.run(["git", "clone", "--quiet", str(ROOT), str(folder)], check=True)
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=folder, capture_output=True, text=True,
                          check=True).stdout.strip()
    return folder, head


def ci_run(folder, log_path, hog):
    """Runs .ci/run as CI does (CI=true, no standard input); returns (exit code, seconds, pytest's last line)."""
    spinner = subprocess.Popen(["sh", "-c", "while :; do :; done"]) if hog else None
    started = time.monotonic()
    try:
        with open(log_path, "w") as log:
            rc = subprocess.run(["bash", ".ci/run"], cwd=folder, stdin=subprocess.DEVNULL, stdout=log,
                                stderr=subprocess.STDOUT, env=dict(os.environ, CI="true")).returncode
    finally:
        if spinner:
            spinner.kill()
            spinner.wait()
    seconds = time.monotonic() - started
    tail = [line for line in log_path.read_text().splitlines() if re.search(r"\d+ (passed|failed)", line)]
    return rc, seconds, tail[-1].strip() if tail else "(no test summary)"


def split_steps_lost(folder):
    proc = subprocess.run([".venv/bin/python", "-m", "pytest", "-q", "-s", "tests/test_recording_splits.py"],
                          cwd=folder, capture_output=True, text=True)
    found = re.search(r"figure split_steps_lost = (\d+) \((\d+) files\)", proc.stdout)
    if proc.returncode != 0 or not found:
        raise RuntimeError(f"the split test failed:\n{proc.stdout[-3000:]}{proc.stderr[-2000:]}")
    return int(found.group(1)), int(found.group(2))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--hog-run", type=int, default=2, help="which run (1-based) has the CPU hog; 0: none")
    p.add_argument("--keep", action="store_true", help="keep the clones (they hold a venv and a build each)")
    args = p.parse_args()
    LOGS.mkdir(exist_ok=True)
    rows, passes, last = [], 0, None
    for run in range(1, args.runs + 1):
        folder, head = clone()
        log = LOGS / f"run{run}.log"
        hog = run == args.hog_run
        rc, seconds, summary = ci_run(folder, log, hog)
        rows.append(f"| {run} | {head} | {'yes' if hog else 'no'} | {rc} | {seconds / 60:.1f} | {summary} |")
        print(rows[-1], flush=True)
        if last and not args.keep:
            shutil.rmtree(last, ignore_errors=True)
        last = folder
        if rc != 0:
            print(f"run {run} failed; its log: {log}", file=sys.stderr)
            break
        passes += 1
    lost, files = split_steps_lost(last) if passes == args.runs else (None, None)
    if not args.keep:
        shutil.rmtree(last, ignore_errors=True)
    body = "\n".join([
        f"`bash .ci/run` in a fresh `git clone` of HEAD, {args.runs} times in a row (each sets up the venv and the "
        "release build from nothing, then runs every test); the hog run has `sh -c 'while :; do :; done'` spinning "
        "for its whole length. Then `tests/test_recording_splits.py` in the last clone: a drive recorded with a file "
        "split every 0.5 s, the steps the bridge published that the dataset does not read back.",
        "",
        "| run | commit | CPU hog | exit | minutes | tests |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
        f"Split recording: {lost} steps lost over {files} files." if lost is not None else "Split test not run.",
    ])
    figures = {"fresh_clone_runs_green": passes}
    if lost is not None:
        figures["split_steps_lost"] = lost
    write_section("fresh-clone", "python benchmarks/fresh_clone.py " + " ".join(sys.argv[1:]), body, figures)
    return 0 if passes == args.runs else 1


if __name__ == "__main__":
    sys.exit(main())
