"""bf16 products against fp32 in the training update (issue 31), written to BENCHMARKS.md (`precision`).

    .venv/bin/python benchmarks/precision.py [--rounds 3] [--updates 3]

The full SF-RSSM update at NM512's "small" sizes (benchmarks/update_speed.py), `cargo bench --bench update` with
`--precision=fp32` and `--precision=bf16` alternated `--rounds` times, each `--updates` updates after a warm-up in a
fresh process. The figure is the median over rounds of fp32's seconds per update over bf16's in the same round, on
this machine's CPU, whose bf16 units the section names: `--precision auto` picks bf16 only where AMX-BF16 or
AVX512-BF16 is there, and elsewhere bf16 is emulated, which this figure shows below 1.
"""
import argparse
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from report import write_section  # noqa: E402
from update_speed import build_env, ours  # noqa: E402


def bf16_units():
    """The CPU's native bf16 units from /proc/cpuinfo's flags: what `--precision auto` reads."""
    flags = next((line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags")), "")
    return [f for f in ("amx_bf16", "avx512_bf16") if f in flags.split()]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--updates", type=int, default=3)
    args = p.parse_args()
    subprocess.run(["cargo", "bench", "--no-run", "--quiet", "--bench", "update"], cwd=ROOT, check=True,
                   env=build_env())
    times = {"fp32": [], "bf16": []}
    for round_ in range(args.rounds):
        for precision in times:
            times[precision].append(ours("full", args.updates, precision=precision)[0])
        print(f"round {round_ + 1}: " + ", ".join(f"{k} {v[-1]:.2f} s" for k, v in times.items()), flush=True)
    ratios = [f / b for f, b in zip(times["fp32"], times["bf16"])]
    speedup = statistics.median(ratios)
    units = bf16_units()
    rows = [f"| {name} | {', '.join(f'{t:.2f}' for t in v)} | {statistics.median(v):.2f} |"
            for name, v in times.items()]
    body = "\n".join([
        f"The full update at NM512's small sizes (benchmarks/update_speed.py), {args.updates} updates after a warm-up "
        f"per process, fp32 and bf16 alternated {args.rounds} times. This CPU's native bf16 units: "
        f"{', '.join(units) if units else 'none (bf16 is emulated: `--precision auto` trains in fp32 here)'}.", "",
        "| products | s/update per round | median s/update |", "|---|---|---|", *rows, "",
        f"fp32 over bf16 per round: {', '.join(f'{r:.2f}' for r in ratios)}.",
    ])
    write_section("precision", f"python benchmarks/precision.py --rounds {args.rounds} --updates {args.updates}",
                  body, {"bf16_over_fp32_update_speedup": f"{speedup:.3f}"})


if __name__ == "__main__":
    main()
