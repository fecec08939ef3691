"""A long run of every fuzz target, written to BENCHMARKS.md (`fuzz`).

    .venv/bin/python benchmarks/fuzz.py [--scale 50] [--seed 7]

The targets are the test command's, with `--scale` times their mutations (SF_RSSM_FUZZ_SCALE): the CDR decoder of
each contract type (msgs/tests/fuzz.rs, 20,000 mutations each at scale 1); a bag recorded by the node, as written
and uncompressed, through `bag info`, `check`, `recover` and `Dataset::load`, the model configs, and each file of a
checkpoint through `load_run` (sf_rssm_node/tests/fuzz.rs, in release); the bridge's YAML configs through its
config loader (tests/test_config_fuzz.py). Each target prints `fuzz NAME: N execs, A accepted, 0 crashes`; a crash
fails its test with the seed and the input, and this script with it.
"""
import argparse
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from report import write_section  # noqa: E402

LINE = re.compile(r"fuzz (\S+): (\d+) execs, (\d+) accepted, 0 crashes")
SUITES = {
    "CDR decoders (msgs/tests/fuzz.rs)": ["cargo", "test", "--release", "-p", "msgs", "--test", "fuzz", "--",
                                          "--nocapture", "--test-threads", "1"],
    "bags, model configs, checkpoints (sf_rssm_node/tests/fuzz.rs)": [
        "cargo", "test", "--release", "-p", "sf_rssm_node", "--test", "fuzz", "--", "--nocapture",
        "--test-threads", "1"],
    "bridge configs (tests/test_config_fuzz.py)": [str(ROOT / ".venv" / "bin" / "python"), "-m", "pytest", "-q",
                                                   "-s", "tests/test_config_fuzz.py"],
}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scale", type=int, default=50)
    p.add_argument("--seed", type=int, default=7)
    args = p.parse_args()
    env = dict(os.environ, SF_RSSM_FUZZ_SCALE=str(args.scale), SF_RSSM_FUZZ_SEED=str(args.seed),
               PATH=f"{ROOT / '.venv' / 'bin'}:{os.environ['PATH']}", LIBTORCH_USE_PYTORCH="1",
               HOME=os.environ.get("HOME", "/root"))
    rows, total = [], 0
    for suite, command in SUITES.items():
        started = time.monotonic()
        proc = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True)
        seconds = time.monotonic() - started
        if proc.returncode != 0:
            sys.exit(f"{suite}: the fuzzer found a crash or failed to run:\n{proc.stdout[-4000:]}\n"
                     f"{proc.stderr[-4000:]}")
        found = LINE.findall(proc.stdout)
        if not found:
            sys.exit(f"{suite}: no fuzz lines in its output:\n{proc.stdout[-4000:]}")
        print(f"{suite}: {len(found)} targets, {seconds:.0f} s", flush=True)
        for name, execs, accepted in found:
            rows.append(f"| {suite} | {name} | {int(execs):,} | {int(accepted):,} | 0 |")
            total += int(execs)
    body = "\n".join([
        f"Every fuzz target at {args.scale} times the test command's mutations (seed {args.seed}): real inputs (rclpy "
        "CDR payloads, a bag the node recorded from the bridge, the shipped configs, a checkpoint the trainer saved) "
        "mutated by bit flips, random bytes, cuts, insertions, repeated slices, 4- and 8-byte length fields and "
        "changed digits; each must be read or rejected with an error. Accepted: read without error.",
        "",
        "| suite | target | execs | accepted | crashes |",
        "|---|---|---|---|---|",
        *rows,
        "",
        f"**{total:,}** executions without a crash (goal at least 1,000,000, 0 crashes open). Crashes found while "
        "writing these targets, now fixed and kept as regression tests: mcap 0.26's streaming reader panicked or "
        "aborted on corrupt chunks (bags are now read chunk by chunk, data/bag.rs); a corrupt statistics record made "
        "Dataset::load reserve 1e17 bytes for frames and abort (the reservation is now bounded and fallible, "
        "data/dataset.rs); a checkpoint config with a huge size made the loader allocate until the OOM killer came "
        "(sizes are now bounded, config.rs and run.rs); a bridge config that is not UTF-8, or with a key that is not a "
        "name, raised UnicodeDecodeError or TypeError.",
    ])
    write_section("fuzz", "python benchmarks/fuzz.py " + " ".join(sys.argv[1:]), body,
                  {"fuzz_execs_without_crash": str(total)})


if __name__ == "__main__":
    main()
