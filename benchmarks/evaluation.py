"""The Table 1 analogue with `sf-rssm evaluate`, written to BENCHMARKS.md (`evaluation`): policies scored on
scenarios x conditions with the CARLA-style return and the driving metrics, on held-out seeds.

    .venv/bin/python benchmarks/evaluation.py [--policies scripted,random] [--checkpoint RUN]
        [--scenarios highway-fast-v0,roundabout-v0,sumo:highway-ramp] [--conditions default,hard_rain_noon]
        [--episodes 10]
"""
import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from report import write_section  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policies", default="scripted,random")
    p.add_argument("--checkpoint", help="a training run to score as `learned` beside the baselines")
    p.add_argument("--scenarios", default="highway-fast-v0,roundabout-v0,sumo:highway-ramp")
    p.add_argument("--conditions", default="default,hard_rain_noon")
    p.add_argument("--episodes", type=int, default=10)
    args = p.parse_args()
    out = Path(tempfile.mkdtemp(prefix="bench_evaluation_"))
    command = [str(ROOT / "target" / "release" / "sf-rssm"), "evaluate", "--out", str(out), "--policies",
               args.policies, "--scenarios", args.scenarios, "--conditions", args.conditions,
               "--episodes", str(args.episodes)] + (["--checkpoint", args.checkpoint] if args.checkpoint else [])
    subprocess.run(command, check=True)
    scores = json.loads((out / "evaluation.json").read_text())
    png = ROOT / "benchmarks" / "results" / "evaluation.png"
    png.write_bytes((out / "evaluation.png").read_bytes())
    body = "\n".join([
        f"`sf-rssm evaluate`: {args.episodes} episodes of 150 ticks per policy and cell on the bridge seeds from "
        "2,000,000 (held out: campaigns collect below them), every policy on the same seeds; the baselines with the "
        "node's default steering range (0.1 rad). CARLA return: progress along the lane minus impulse and steering "
        "costs, with a normal 95% interval of the mean. Bars: `benchmarks/results/evaluation.png`.",
        "",
        (out / "evaluation.md").read_text().rstrip(),
    ])
    write_section("evaluation", "python benchmarks/evaluation.py " + " ".join(sys.argv[1:]), body, {
        "evaluation_scores": str(len(scores)),
    })


if __name__ == "__main__":
    main()
