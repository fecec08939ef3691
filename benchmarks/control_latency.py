"""Control latency of the learned node: full SF-RSSM (fast branch only on the control path) against the
single-scale model of the same size, in one run. Written to BENCHMARKS.md.

    .venv/bin/python benchmarks/control_latency.py [--steps 1000] [--rounds 2] [--baseline-node OLD/sf-rssm]

Both models are `cpu`-preset runs trained briefly on the same recorded bags (latency does not depend on how well
they drive). Each round drives `--steps` lockstep steps with each model in turn, then the full model again beside a
process spinning on a core (contention.py's hog: what a laptop's browser does), and beside it once more with
`--realtime-priority 10` where this process may grant SCHED_FIFO (root); the node measures from the DDS receive time
of a step's last message to the publication of its command. With `--baseline-node`, each round also drives the full
model with that build of sf-rssm (e.g. the commit before a change), side by side.
"""
import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from contention import hog  # noqa: E402
from fixture_models import briefly_trained  # noqa: E402
from report import write_section  # noqa: E402
from sim_bridge.launch import NODE_BIN, local_env, run_lockstep  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--baseline-node", type=Path, help="another sf-rssm build to drive the full model with")
    args = p.parse_args()
    # (model, beside the hog, the node's build, under SCHED_FIFO)
    runs = [("full", False, NODE_BIN, False), ("single_scale", False, NODE_BIN, False), ("full", True, NODE_BIN, False)]
    if os.geteuid() == 0:
        runs.append(("full", True, NODE_BIN, True))
    if args.baseline_node:
        runs.append(("full", False, args.baseline_node, False))
    p50, p99 = {run: [] for run in runs}, {run: [] for run in runs}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        models = briefly_trained(tmp, {preset: f"cpu,{preset}" for preset in ("full", "single_scale")})
        for r in range(args.rounds):
            for i, (preset, busy, node_bin, realtime) in enumerate(runs):
                bridge_args = ["--max-steps", str(args.steps), "--episode-steps", "150", "--seed", str(r)]
                hogging = hog() if busy else None
                try:
                    run = run_lockstep(local_env(170 + len(runs) * r + i), tmp, "scripted", bridge_args,
                                       node_args=["--checkpoint", str(models[preset]), "--greedy",
                                                  *(["--realtime-priority", "10"] if realtime else [])],
                                       name=f"{preset}{r}{'busy' if busy else ''}{i}", node_bin=node_bin)
                finally:
                    if hogging:
                        hogging.kill()
                        hogging.wait()
                lat = run.node["latency"]
                p50[preset, busy, node_bin, realtime].append(lat["p50_ms"])
                p99[preset, busy, node_bin, realtime].append(lat["p99_ms"])
                build = ("this" if node_bin == NODE_BIN else "baseline") + (", SCHED_FIFO 10" if realtime else "")
                beside = "a spinning process" if busy else "-"
                rows.append(f"| {r + 1} | {preset} | {build} | {beside} | {lat['samples']} | "
                            f"{lat['p50_ms']:.3f} | {lat['p99_ms']:.3f} | {run.bridge['steps_per_s']:.1f} |")
                print(rows[-1], flush=True)
    median50 = {run: statistics.median(v) for run, v in p50.items()}
    median99 = {run: statistics.median(v) for run, v in p99.items()}
    ours = {(preset, busy): median for (preset, busy, node_bin, realtime), median in median99.items()
            if node_bin == NODE_BIN and not realtime}
    ours50 = {(preset, busy): median for (preset, busy, node_bin, realtime), median in median50.items()
              if node_bin == NODE_BIN and not realtime}
    fifo = median99.get(("full", True, NODE_BIN, True))
    ratio = ours50["full", False] / ours50["single_scale", False]
    body = "\n".join([
        f"Both `cpu`-preset models (128 deter, 16x16 latents, depth 8), {args.steps} lockstep steps each per round on "
        "highway-fast-v0, alternated; one intra-op thread in the node. Latency: DDS receive of the step's last "
        "message to the command's publication (encoder, fast posterior step, actor).",
        "",
        "| round | model | build | beside | steps | p50 ms | p99 ms | lockstep steps/s |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"Median p50 ratio full / single-scale **{ratio:.3f}** (goal at most 1.05); full model p99 "
        f"**{ours['full', False]:.3f} ms** (goal at most 3), beside the spinning process "
        f"{ours['full', True]:.3f} ms (p50 {ours50['full', True]:.3f} ms against {ours50['full', False]:.3f})"
        + (f", and {fifo:.3f} ms with `--realtime-priority 10`." if fifo is not None else "."),
        *([f"The baseline build ({args.baseline_node}): full model p50 "
           f"{median50['full', False, args.baseline_node, False]:.3f} ms, "
           f"p99 {median99['full', False, args.baseline_node, False]:.3f} ms."] if args.baseline_node else []),
    ])
    write_section("control_latency", "python benchmarks/control_latency.py " + " ".join(sys.argv[1:]), body, {
        "latency_ratio_sf_vs_single": f"{ratio:.3f}",
        "control_latency_p99_ms_sf": f"{ours['full', False]:.3f}",
        "control_latency_p99_ms_learned": f"{ours['full', False]:.3f}",
        "control_latency_p99_ms_beside_hog": f"{ours['full', True]:.3f}",
        **({"control_latency_p99_ms_beside_hog_realtime": f"{fifo:.3f}"} if fifo is not None else {}),
    })


if __name__ == "__main__":
    main()
