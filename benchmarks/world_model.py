"""World-model benchmarks, written to BENCHMARKS.md.

    .venv/bin/python benchmarks/world_model.py [--rounds 3] [--quality-updates 400]

1. Updates per second of each preset (`cargo bench --bench update`, random data, no bag reading).
2. tch against plain PyTorch (benchmarks/torch_world_model.py) on the same update: the single-scale variant at the
   `cpu` preset's sizes and batch, alternated `--rounds` times; ratio of the medians. Estimated FLOPs per update
   (matmuls and convolutions, backward counted as twice the forward) against this CPU's measured sgemm peak.
3. Figure 3 analogue: full SF-RSSM and single-scale trained on the same bags for the same number of updates
   (`cpu` preset), then `sf-rssm eval-wm` on held-out bags of other seeds: prior-posterior KL and open-loop image
   error at horizons 15 and 50.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "scripts"))
import make_fixture_bags  # noqa: E402
from flops import sgemm_peak, world_model_flops  # noqa: E402
from report import write_section  # noqa: E402

NODE = ROOT / "target" / "release" / "sf-rssm"
PRESETS = ["debug", "cpu", "small", "cpu,full", "cpu,no_slow", "cpu,no_residual", "cpu,no_cross", "cpu,single_scale",
           "cpu,fast_fast"]
CPU = dict(deter=128, hidden=128, stoch=16, classes=16, depth=8, head_layers=1, bins=255, batch=8, length=32, image=64)


def build_env():
    return dict(os.environ, PATH=f"{ROOT / '.venv' / 'bin'}:{os.environ['PATH']}", LIBTORCH_USE_PYTORCH="1")


def tch_update(presets, updates):
    out = subprocess.run(["cargo", "bench", "--quiet", "--bench", "update", "--", presets, str(updates),
                          "behavior.enabled=false"], cwd=ROOT,
                         capture_output=True, text=True, check=True, env=build_env())
    return json.loads(out.stdout.strip().splitlines()[-1])


def torch_update(updates):
    args = [sys.executable, str(ROOT / "benchmarks" / "torch_world_model.py"), "--updates", str(updates)]
    for k, v in CPU.items():
        args += [f"--{k.replace('_', '-')}", str(v)]
    return json.loads(subprocess.run(args, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1])


def train_and_eval(tmp, name, presets, updates, train_bags, eval_bags):
    run = tmp / name
    subprocess.run([NODE, "train", "--bags", train_bags, "--configs", presets, "--set", f"train.steps={updates}",
                    "--set", f"train.checkpoint_every={updates}", "--out", run], check=True, capture_output=True)
    subprocess.run([NODE, "eval-wm", "--checkpoint", run, "--bags", eval_bags, "--context", "5", "--horizon", "50",
                    "--windows", "32", "--out", run / "eval"], check=True, capture_output=True)
    return json.loads((run / "eval" / "eval.json").read_text())


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--quality-updates", type=int, default=400)
    args = p.parse_args()
    torch.set_num_threads(os.cpu_count() or 2)

    preset_rows = []
    for preset in PRESETS:
        r = tch_update(preset, 2 if preset == "small" else 5)
        preset_rows.append(
            f"| {preset} | {r['parameters']:,} | {r['updates_per_s']:.3f} | {1 / r['updates_per_s']:.3f} |")
        print(preset_rows[-1], flush=True)

    tch_rates, torch_rates = [], []
    for _ in range(args.rounds):
        tch_rates.append(tch_update("cpu,single_scale", 8)["updates_per_s"])
        torch_rates.append(torch_update(8)["updates_per_s"])
        print("tch", tch_rates[-1], "pytorch", torch_rates[-1], flush=True)
    speedup = statistics.median(tch_rates) / statistics.median(torch_rates)
    flops = world_model_flops(CPU)
    peak = sgemm_peak()
    fraction = flops * statistics.median(tch_rates) / peak

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        make_fixture_bags.make(tmp / "train", steps=3000, episode_steps=150, seed=0)
        make_fixture_bags.make(tmp / "heldout", steps=900, episode_steps=150, seed=1000)
        bags, heldout = tmp / "train" / "bags", tmp / "heldout" / "bags"
        sf = train_and_eval(tmp, "sf", "cpu,full", args.quality_updates, bags, heldout)
        single = train_and_eval(tmp, "single", "cpu,single_scale", args.quality_updates, bags, heldout)

    def mse(r, horizon):
        return dict(map(tuple, r["image_mse"]))[horizon]

    kl_ratio = sf["kl_prior_posterior"] / single["kl_prior_posterior"]
    ol50_ratio = mse(sf, 50) / mse(single, 50)
    quality_rows = [f"| {name} | {r['kl_prior_posterior']:.3f} | {mse(r, 1):.5f} | {mse(r, 15):.5f} | "
                    f"{mse(r, 50):.5f} | {r['reward_abs_error']:.4f} |"
                    for name, r in (("SF-RSSM (full)", sf), ("single-scale", single))]
    body = "\n".join([
        "**Updates per second** of each preset (one update: world-model loss over the batch, backward, Adam), "
        "random data, 2 threads.",
        "",
        "| preset | parameters | updates/s | s/update |",
        "|---|---|---|---|",
        *preset_rows,
        "",
        f"**tch against plain PyTorch**, the same single-scale update (cpu preset sizes, batch 8 x 32, "
        f"{CPU['deter']} deter, 16x16 latents, depth 8; the parameter counts match exactly), alternated "
        f"{args.rounds} times: tch {', '.join(f'{r:.2f}' for r in tch_rates)} updates/s, PyTorch "
        f"{', '.join(f'{r:.2f}' for r in torch_rates)} updates/s. Median ratio **{speedup:.2f}x** (goal 1.2x). "
        f"Estimated {flops / 1e9:.1f} GFLOP per update; at the tch median rate that is "
        f"{flops * statistics.median(tch_rates) / 1e9:.1f} GFLOP/s against a measured sgemm peak of {peak / 1e9:.0f} "
        f"GFLOP/s on this CPU: {100 * fraction:.1f}% of peak (at these sizes the update is bound by per-op overhead "
        "and memory traffic, not by arithmetic).",
        "",
        f"**Figure 3 analogue**: both trained {args.quality_updates} updates (cpu preset) on 3000 steps recorded from "
        "the bridge and the scripted node (seed 0), evaluated on 900 held-out steps (seed 1000): 32 windows, 5 context "
        "steps, 50 imagined steps with the recorded actions; KL is the fast branch's prior-posterior KL over the "
        "windows, image errors are per pixel in [0, 1] units.",
        "",
        "| model | KL prior-posterior | image MSE h=1 | h=15 | h=50 | reward abs error |",
        "|---|---|---|---|---|---|",
        *quality_rows,
        "",
        f"Ratios SF-RSSM / single-scale: KL {kl_ratio:.3f}, open-loop image error at 50 steps {ol50_ratio:.3f}, "
        f"at 15 steps {mse(sf, 15) / mse(single, 15):.3f}. A short CPU run; the paper's claims are about long GPU "
        "runs. "
        "The full model's shared decoder also learns from the slow branch's reconstructions at ticks, so part of the "
        "gap may be that extra signal rather than the second time scale.",
    ])
    write_section("world_model", "python benchmarks/world_model.py " + " ".join(sys.argv[1:]), body, {
        "train_speedup_vs_pytorch": f"{speedup:.2f}",
        "cpu_peak_fraction": f"{fraction:.4f}",
        "wm_kl_ratio_sf_vs_single": f"{kl_ratio:.3f}",
        "openloop50_ratio_sf_vs_single": f"{ol50_ratio:.3f}",
    })


if __name__ == "__main__":
    main()
