"""A long run of the CDR mutation fuzzer (msgs/tests/fuzz.rs): every contract type's decoder, fed mutated rclpy
payloads, written to BENCHMARKS.md (`fuzz`).

    .venv/bin/python benchmarks/fuzz.py [--execs 1000000] [--seed 7]

Runs `cargo test --release -p msgs --test fuzz` with SF_RSSM_FUZZ_EXECS mutations per type and reads each type's
`fuzz TYPE: N execs, D decoded, 0 crashes` line; a crash fails the test with its seed and input, and this script
with it. The test command runs the same fuzzer with 20,000 mutations per type.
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

LINE = re.compile(r"fuzz (\S+): (\d+) execs, (\d+) decoded, 0 crashes")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--execs", type=int, default=1_000_000)
    p.add_argument("--seed", type=int, default=7)
    args = p.parse_args()
    env = dict(os.environ, SF_RSSM_FUZZ_EXECS=str(args.execs), SF_RSSM_FUZZ_SEED=str(args.seed),
               PATH=f"{ROOT / '.venv' / 'bin'}:{os.environ['PATH']}", LIBTORCH_USE_PYTORCH="1")
    started = time.monotonic()
    proc = subprocess.run(["cargo", "test", "--release", "-p", "msgs", "--test", "fuzz", "--", "--nocapture",
                           "--test-threads", "1"], cwd=ROOT, env=env, capture_output=True, text=True)
    seconds = time.monotonic() - started
    if proc.returncode != 0:
        sys.exit(f"the fuzzer found a crash or failed to run:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    found = LINE.findall(proc.stdout)
    rows = [f"| {name} | {int(execs):,} | {int(decoded):,} | 0 |" for name, execs, decoded in found]
    total = sum(int(execs) for _, execs, _ in found)
    body = "\n".join([
        f"{args.execs:,} mutations per contract type of its rclpy fixture (seed {args.seed}): bit flips, random bytes, "
        "cuts, insertions, repeated slices and 4-byte fields set to lengths up to u32::MAX; each must decode (and "
        f"encode again) or fail with an error. {seconds:.0f} s including the build.",
        "",
        "| type | execs | decoded | crashes |",
        "|---|---|---|---|",
        *rows,
        "",
        f"**{total:,}** executions without a crash (goal at least 1,000,000, 0 crashes open).",
    ])
    write_section("fuzz", "python benchmarks/fuzz.py " + " ".join(sys.argv[1:]), body,
                  {"fuzz_execs_without_crash": str(total)})


if __name__ == "__main__":
    main()
