"""SUMO backend throughput: lockstep steps per second with its camera against the highway-env backend, in one run,
and the time split of one SUMO step (simulation, rendering, ROS publishing).

    .venv/bin/python benchmarks/sumo_speed.py [--steps 1500] [--rounds 3]

Both backends run the real bridge and the real node (the expert, with the car's whole steering range so it turns at
junctions) in lockstep over DDS on loopback, with the 64x64 rgb8 camera, 150-tick episodes and the default
condition; rounds alternate between the setups so drift of this shared machine hits all alike, and the ratios use
the medians. The SUMO rows cover both built-in networks and a user's network generated here with netgenerate (a
57-junction spider web of 2-lane roads with traffic lights, `--net`, randomTrips traffic); the headline figures are
for highway-ramp, the counterpart of highway-fast-v0, and for the generated network. The split comes from the
bridge's own timers.
"""
import argparse
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from report import write_section  # noqa: E402
from sim_bridge.backends.sumo_networks import run_tool  # noqa: E402
from sim_bridge.launch import local_env, run_lockstep  # noqa: E402

CUSTOM = "sumo spider (57 junctions, --net)"
SETUPS = {
    "highway-env highway-fast-v0": ["--backend", "highway", "--scenario", "highway-fast-v0"],
    "sumo highway-ramp": ["--backend", "sumo", "--scenario", "highway-ramp"],
    "sumo urban-grid": ["--backend", "sumo", "--scenario", "urban-grid"],
    CUSTOM: ["--backend", "sumo", "--net"],  # + the generated file
}
SPIDER = ["--spider", "--spider.arm-number", "7", "--spider.circle-number", "8", "--spider.space-radius", "60",
          "--default.lanenumber", "2", "--default-junction-type", "traffic_light", "--no-turnarounds"]


def lockstep(args, steps, domain):
    with tempfile.TemporaryDirectory() as tmp:
        args = [*args, "--seed", "0", "--episode-steps", "150", "--max-steps", str(steps)]
        bridge = run_lockstep(local_env(domain), tmp, "expert", args, node_args=["--max-steer", "0.785"],
                              name="bench").bridge
    assert bridge["commands_missing"] == 0 and bridge["timeouts"] == 0, bridge
    return bridge


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    rates = {name: [] for name in SETUPS}
    splits = {name: [] for name in SETUPS}
    nets = Path(tempfile.mkdtemp(prefix="bench_sumo_"))
    run_tool("netgenerate", [*SPIDER, "-o", "spider.net.xml"], nets)
    setups = dict(SETUPS, **{CUSTOM: [*SETUPS[CUSTOM], str(nets / "spider.net.xml")]})
    for r in range(args.rounds):
        for i, name in enumerate(SETUPS):
            bridge = lockstep(setups[name], args.steps, 170 + 4 * r + i)
            rates[name].append(bridge["steps_per_s"])
            splits[name].append({k: 1e3 * v / bridge["ticks"] for k, v in bridge["time_split_s"].items()})
            print(name, f"{bridge['steps_per_s']:.1f} steps/s", flush=True)
    median = {name: statistics.median(v) for name, v in rates.items()}
    rows = []
    for name in SETUPS:
        split = {k: statistics.median(s[k] for s in splits[name]) for k in splits[name][0]}
        rows.append(f"| {name} | {median[name]:.1f} | {', '.join(f'{x:.0f}' for x in rates[name])} | "
                    f"{split['sim']:.2f} | {split['reset']:.2f} | {split['render']:.2f} | {split['publish']:.2f} | "
                    f"{split['wait_command']:.2f} | {split['wall']:.2f} |")
    shutil.rmtree(nets, ignore_errors=True)
    sumo, highway, custom = median["sumo highway-ramp"], median["highway-env highway-fast-v0"], median[CUSTOM]
    body = "\n".join([
        f"{args.steps} lockstep steps per measurement, {args.rounds} rounds alternating the setups; the expert "
        "(--max-steer 0.785), 64x64 rgb8 camera, default condition. Time split per step in ms (medians over rounds): "
        "sim = the backend's step (SUMO: the ego's bicycle, moveToXY and the SUMO steps of one 0.2 s tick, collision "
        "and lane checks; every backend computes its expert's action each tick); reset = episode resets spread over "
        "the steps (SUMO warms up its traffic in each: 45 s of motorway, 90 s of grid, 60 s of a user's network); "
        "render = the camera and the condition; publish = /clock, status, odometry and camera through rclpy; wait = "
        "until the node's command arrived.",
        "",
        "| backend | steps/s (median) | per round | sim ms | reset ms | render ms | publish ms | wait ms | wall ms |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"SUMO highway-ramp runs {sumo / highway:.2f}x the lockstep steps per second of highway-env; the generated "
        f"57-junction network {custom / sumo:.2f}x highway-ramp's (issue 13's goal: at least 150 steps/s).",
    ])
    write_section("sumo", "python benchmarks/sumo_speed.py " + " ".join(sys.argv[1:]), body, {
        "sumo_steps_per_s": f"{sumo:.1f}",
        "sumo_vs_highway_steps_ratio": f"{sumo / highway:.3f}",
        "sumo_custom_net_steps_per_s": f"{custom:.1f}",
    })


if __name__ == "__main__":
    main()
