"""Training-update speed against NM512/dreamerv3-torch, written to BENCHMARKS.md (`update_speed`).

    .venv/bin/python benchmarks/update_speed.py --nm512 DIR [--rounds 3] [--updates 3]

DIR is a checkout of https://github.com/NM512/dreamerv3-torch at commit 6ef8646 (`git clone` it, then
`git -C DIR checkout 6ef8646`). At its "small" sizes as the issue measures them (deter and hidden 256, 32x16
latents, CNN depth 16, 2-layer heads, batch 16 x 64, imagination horizon 15, REINFORCE actor gradient in both), one
full update (world model, then actor and critic in imagination) of NM512's `WorldModel._train` +
`ImagBehavior._train` and of `sf-rssm`'s `Learner::update` (`cargo bench --bench update`), single-scale and full
SF-RSSM, each `--updates` updates after a warm-up in a fresh process, alternated `--rounds` times. Figures: NM512
seconds per update over ours (single-scale), full over single-scale, and the update's arithmetic (benchmarks/flops.py)
per second over a 2048 sgemm's measured in the same run.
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


def ours(variant, updates):
    s = SIZES
    overrides = [f"model.{k}={s[k]}" for k in ("deter", "hidden", "stoch", "classes", "depth", "head_layers")]
    overrides += [f"train.batch={s['batch']}", f"train.length={s['length']}", f"behavior.horizon={s['horizon']}",
                  "behavior.actor_grad=reinforce"]
    out = subprocess.run(["cargo", "bench", "--quiet", "--bench", "update", "--", variant, str(updates), *overrides],
                         cwd=ROOT, capture_output=True, text=True, check=True, env=build_env())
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
    times = {"NM512": [], "single_scale": [], "full": []}
    parameters = {"NM512": counted["parameters"]}
    for round_ in range(args.rounds):
        times["NM512"].append(nm512(args.nm512, args.updates)["seconds_per_update"])
        for variant in ("single_scale", "full"):
            seconds, parameters[variant] = ours(variant, args.updates)
            times[variant].append(seconds)
        print(f"round {round_ + 1}: " + ", ".join(f"{k} {v[-1]:.2f} s" for k, v in times.items()), flush=True)
    median = {k: statistics.median(v) for k, v in times.items()}
    peak = sgemm_peak()
    flops = world_model_flops(SIZES) + behavior_flops(SIZES)
    speedup = median["NM512"] / median["single_scale"]
    full_over_single = median["full"] / median["single_scale"]
    fraction = flops / median["single_scale"] / peak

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
        f"NM512 over ours (single-scale, the same model: the parameter counts match): **{speedup:.2f}x** (goal 2.0). "
        f"Full SF-RSSM over single-scale: **{full_over_single:.2f}** (goal at most 1.3). The single-scale update's "
        f"arithmetic (benchmarks/flops.py) is {flops / 1e9:.0f} GFLOP; torch's FlopCounterMode counts "
        f"{counted['flops'] / 1e9:.0f} GFLOP in NM512's update, which runs the critic and the actor over the "
        f"imagined states more often. At the single-scale median that is {flops / median['single_scale'] / 1e9:.0f} "
        f"GFLOP/s against a 2048 sgemm's {peak / 1e9:.0f} GFLOP/s measured in the same run: **{fraction:.2f}** of "
        f"peak (goal 0.6).",
    ])
    write_section("update_speed", f"python benchmarks/update_speed.py --nm512 DIR --rounds {args.rounds} "
                  f"--updates {args.updates}", body, {
                      "update_speedup_vs_nm512": f"{speedup:.3f}",
                      "full_over_single_update_time": f"{full_over_single:.3f}",
                      "update_peak_fraction": f"{fraction:.3f}",
                  })


if __name__ == "__main__":
    main()
