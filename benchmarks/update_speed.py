"""Training-update speed against NM512/dreamerv3-torch, written to BENCHMARKS.md (`update_speed`).

    .venv/bin/python benchmarks/update_speed.py --nm512 DIR [--rounds 3] [--updates 3]

DIR is a checkout of https://github.com/NM512/dreamerv3-torch at commit 6ef8646 (`git clone` it, then
`git -C DIR checkout 6ef8646`). At its "small" sizes as the issue measures them (deter and hidden 256, 32x16
latents, CNN depth 16, 2-layer heads, batch 16 x 64, imagination horizon 15, REINFORCE actor gradient in both), one
full update (world model, then actor and critic in imagination) of NM512's `WorldModel._train` +
`ImagBehavior._train` and of `sf-rssm`'s `Learner::update` (`cargo bench --bench update`), single-scale and full
SF-RSSM, and single-scale with libtorch's own LayerNorm and SiLU (`SF_RSSM_FUSED=0`), each `--updates` updates after
a warm-up in a fresh process, alternated `--rounds` times. Figures, each the median over rounds of the ratio within
a round: NM512 seconds per update over ours (single-scale), full over single-scale, the update's arithmetic
(benchmarks/flops.py) per second over a 2048 sgemm's measured after the round, and the unfused over the fused time.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from flops import behavior_flops, sgemm_peak, world_model_flops  # noqa: E402
from nm512_update import SIZES  # noqa: E402
from report import write_section  # noqa: E402

NM512_COMMIT = "6ef8646"


def build_env():
    return dict(os.environ, PATH=f"{ROOT / '.venv' / 'bin'}:{os.environ['PATH']}", LIBTORCH_USE_PYTORCH="1")


def ours(variant, updates, fused=True, precision="fp32"):
    """Seconds per update and parameters of our update at NM512's sizes (`cargo bench --bench update`)."""
    s = SIZES
    overrides = [f"model.{k}={s[k]}" for k in ("deter", "hidden", "stoch", "classes", "depth", "head_layers")]
    overrides += [f"train.batch={s['batch']}", f"train.length={s['length']}", f"behavior.horizon={s['horizon']}",
                  "behavior.actor_grad=reinforce"]
    args = [variant, str(updates), *overrides, f"--precision={precision}"]
    out = subprocess.run(["cargo", "bench", "--quiet", "--bench", "update", "--", *args],
                         cwd=ROOT, capture_output=True, text=True, check=True,
                         env=dict(build_env(), SF_RSSM_FUSED="1" if fused else "0"))
    result = json.loads(out.stdout.strip().splitlines()[-1])
    return result["seconds"] / result["updates"], result["parameters"]


def nm512(repo, updates, flops=False):
    args = [sys.executable, str(ROOT / "benchmarks" / "nm512_update.py"), "--repo", str(repo),
            "--updates", str(updates)] + (["--flops"] if flops else [])
    out = subprocess.run(args, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--nm512", type=Path, required=True, help=f"a checkout of NM512/dreamerv3-torch at {NM512_COMMIT}")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--updates", type=int, default=3)
    args = p.parse_args()
    if not (args.nm512 / "models.py").is_file():
        sys.exit(f"{args.nm512} holds no models.py: clone https://github.com/NM512/dreamerv3-torch and check out "
                 f"{NM512_COMMIT}")
    torch.set_num_threads(os.cpu_count() or 2)
    subprocess.run(["cargo", "bench", "--no-run", "--quiet", "--bench", "update"], cwd=ROOT, check=True,
                   env=build_env())

    counted = nm512(args.nm512, 1, flops=True)
    times = {"NM512": [], "single_scale": [], "full": [], "single_scale, libtorch norms": []}
    parameters = {"NM512": counted["parameters"]}
    peaks = []
    for round_ in range(args.rounds):
        times["NM512"].append(nm512(args.nm512, args.updates)["seconds_per_update"])
        for name, variant, fused in (("single_scale", "single_scale", True), ("full", "full", True),
                                     ("single_scale, libtorch norms", "single_scale", False)):
            seconds, parameters[name] = ours(variant, args.updates, fused)
            times[name].append(seconds)
        peaks.append(sgemm_peak())
        print(f"round {round_ + 1}: " + ", ".join(f"{k} {v[-1]:.2f} s" for k, v in times.items()), flush=True)
    median = {k: statistics.median(v) for k, v in times.items()}
    flops = world_model_flops(SIZES) + behavior_flops(SIZES)

    def per_round(f):
        """f of each round and their median: a ratio of runs a minute apart, so that the shared machine's slow
        drifts cancel."""
        values = [f(i) for i in range(args.rounds)]
        return values, statistics.median(values)

    speedups, speedup = per_round(lambda i: times["NM512"][i] / times["single_scale"][i])
    ratios, full_over_single = per_round(lambda i: times["full"][i] / times["single_scale"][i])
    fractions, fraction = per_round(lambda i: flops / times["single_scale"][i] / peaks[i])
    fused_gains, fused_gain = per_round(lambda i: times["single_scale, libtorch norms"][i] / times["single_scale"][i])
    spread = lambda v: f"[{min(v):.2f}, {max(v):.2f}]"  # noqa: E731

    rows = [f"| {name} | {parameters[name]:,} | {', '.join(f'{t:.2f}' for t in times[name])} | {median[name]:.2f} |"
            for name in times]
    s = SIZES
    body = "\n".join([
        f"One full training update (world model, then actor and critic in imagination from every posterior state) at "
        f"deter and hidden {s['deter']}, {s['stoch']}x{s['classes']} latents, CNN depth {s['depth']}, "
        f"{s['head_layers']}-layer heads, batch {s['batch']} x {s['length']}, horizon {s['horizon']}, REINFORCE "
        f"actor gradient; random data; {torch.get_num_threads()} threads. NM512/dreamerv3-torch at {NM512_COMMIT} "
        f"(`WorldModel._train` + `ImagBehavior._train`, benchmarks/nm512_update.py) against `sf-rssm`'s update "
        f"(`cargo bench --bench update`, the `Learner::update` that `sf-rssm train` runs), {args.updates} updates "
        f"after a warm-up per fresh process, alternated {args.rounds} times.",
        "",
        "| implementation | parameters | s/update per round | median s/update |",
        "|---|---|---|---|",
        *rows,
        "",
        "Ratios are taken within each round and their median reported, with the range over rounds.",
        "",
        f"NM512 over ours (single-scale, the same model: the parameter counts match): **{speedup:.2f}x** "
        f"{spread(speedups)} (goal 2.0). Full SF-RSSM over single-scale: **{full_over_single:.2f}** "
        f"{spread(ratios)} (goal at most 1.3). The fused LayerNorm + SiLU kernel (`SF_RSSM_FUSED=0` runs libtorch's "
        f"layer_norm and silu instead): the same update takes {fused_gain:.2f}x {spread(fused_gains)} as long "
        f"without it. The single-scale update's "
        f"arithmetic (benchmarks/flops.py) is {flops / 1e9:.0f} GFLOP; torch's FlopCounterMode counts "
        f"{counted['flops'] / 1e9:.0f} GFLOP in NM512's update, which runs the critic and the actor over the "
        f"imagined states more often. At the single-scale median that is {flops / median['single_scale'] / 1e9:.0f} "
        f"GFLOP/s; a 2048 sgemm, measured after each round, reached {statistics.median(peaks) / 1e9:.0f} GFLOP/s "
        f"(median): **{fraction:.2f}** {spread(fractions)} of peak (goal 0.6).",
    ])
    write_section("update_speed", f"python benchmarks/update_speed.py --nm512 DIR --rounds {args.rounds} "
                  f"--updates {args.updates}", body, {
                      "update_speedup_vs_nm512": f"{speedup:.3f}",
                      "full_over_single_update_time": f"{full_over_single:.3f}",
                      "update_peak_fraction": f"{fraction:.3f}",
                      "fused_norm_silu_speedup": f"{fused_gain:.3f}",
                  })


if __name__ == "__main__":
    main()
