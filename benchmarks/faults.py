"""Faults, measured: the node's control latency under a message flood against the same run without one, and how
soon after the simulator dies it commands a stop, in one run.

    .venv/bin/python benchmarks/faults.py [--steps 800] [--rounds 3] [--kills 5]

Flood: the lane keeper in lockstep with highway-fast-v0 for `--steps` ticks, quiet and beside the flooder of
tests/test_faults.py (camera and odometry from a plain rclpy publisher, stamped behind, between and ahead of the
ticks) at the issue's rate, 20 of each per tick in a burst as the tick's /clock arrives, and as fast as it can,
each with the node's threads ordinary and with `--realtime-priority 10` (SCHED_FIFO: needs root), alternated
`--rounds` times; the figure is the median p99 at 20x the tick rate over the median quiet p99, both under
SCHED_FIFO (the node's own latency, from a step's last part to its command). The flooder shares this machine's
cores with the bridge and the node. Restart: the bridge SIGKILLed 20 ticks in, `--kills` times; the figure is the
median time from the last tick to the stop command, with the watchdog at 0.5 s.
"""
import argparse
import statistics
import sys
import tempfile
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))
from report import write_section  # noqa: E402
from sim_bridge.launch import local_env, run_lockstep  # noqa: E402
from test_faults import BRIDGE_ARGS, flood, kill_the_bridge  # noqa: E402

STALE_AFTER_S = 0.5


FLOODS = {"quiet": None, "20x the tick rate": 20, "as fast as it can": 0}
SETTINGS = {"ordinary": [], "SCHED_FIFO 10": ["--realtime-priority", "10"]}


def lockstep_p99(steps, domain, per_tick, node_args):
    """One run's p99, flood messages per tick and steps/s; `per_tick` None is quiet, 0 as fast as the flooder can."""
    flooded = per_tick is not None
    stop, sent = threading.Event(), [0]
    flooder = threading.Thread(target=flood, args=(domain, stop, sent, per_tick or None))
    if flooded:
        flooder.start()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            run = run_lockstep(local_env(domain), tmp, "scripted", [*BRIDGE_ARGS, "--max-steps", str(steps)],
                               node_args=node_args)
    finally:
        stop.set()
        if flooded:
            flooder.join()
    assert run.bridge["commands_missing"] == 0 and run.bridge["timeouts"] == 0, run.bridge
    assert run.node["realtime_priority"] == (10 if node_args else None), "SCHED_FIFO refused: run as root"
    return run.node["latency"]["p99_ms"], sent[0] / run.bridge["ticks"], run.bridge["steps_per_s"]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=800)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--kills", type=int, default=5)
    args = p.parse_args()
    cases = [(setting, flood_name) for setting in SETTINGS for flood_name in FLOODS]
    runs = {case: [] for case in cases}
    for r in range(args.rounds):
        for i, (setting, flood_name) in enumerate(cases):
            domain = 150 + len(cases) * r + i
            runs[setting, flood_name].append(lockstep_p99(args.steps, domain, FLOODS[flood_name], SETTINGS[setting]))
            print(setting, flood_name, runs[setting, flood_name][-1], flush=True)
    stops = []
    for k in range(args.kills):
        with tempfile.TemporaryDirectory() as tmp:
            node, latency = kill_the_bridge(local_env(180 + k), tmp, 20, STALE_AFTER_S)
            node.stop()
        assert latency is not None, "no stop command after the bridge died"
        stops.append(latency)
        print("stop after", latency, flush=True)
    p99 = {case: statistics.median(r[0] for r in rs) for case, rs in runs.items()}
    rows = [f"| {setting} | {flood_name} | {', '.join(f'{r[0]:.2f}' for r in rs)} | {p99[setting, flood_name]:.2f} | "
            f"{statistics.median(r[1] for r in rs):.0f} | {statistics.median(r[2] for r in rs):.1f} |"
            for (setting, flood_name), rs in runs.items()]
    ratio = {setting: {f: p99[setting, f] / p99[setting, "quiet"] for f in FLOODS} for setting in SETTINGS}
    paced, unpaced = ratio["SCHED_FIFO 10"]["20x the tick rate"], ratio["SCHED_FIFO 10"]["as fast as it can"]
    ordinary = ratio["ordinary"]["20x the tick rate"]
    stop = statistics.median(stops)
    body = "\n".join([
        f"{args.steps} lockstep ticks of the lane keeper on highway-fast-v0 per run, {args.rounds} rounds alternating "
        "a quiet run, a flood of 20 camera and 20 odometry messages per tick (a burst as each tick's /clock "
        "arrives) and one as fast as the flooder can, each with the node's threads ordinary and with "
        "`--realtime-priority 10` (the control loop and DDS under SCHED_FIFO); latency from a step's last part to "
        "its command (the node's summary).",
        "",
        "| node | flood | p99 ms per round | median p99 ms | flood messages per tick | steps/s |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
        f"Flooded at 20x the tick rate over quiet p99, under SCHED_FIFO: **{paced:.2f}** (goal at most 2); as fast "
        f"as the flooder can: {unpaced:.2f}; with ordinary threads at 20x: {ordinary:.2f}. After a SIGKILL of the "
        f"bridge 20 ticks in ({args.kills} times, watchdog {STALE_AFTER_S} s) the stop came "
        f"{', '.join(f'{s:.3f}' for s in stops)} s after the last tick: median **{stop:.3f} s** (goal at most the "
        "watchdog plus 0.1 s).",
    ])
    write_section("faults", "python benchmarks/faults.py " + " ".join(sys.argv[1:]), body, {
        "flood_latency_p99_ratio": f"{paced:.3f}",
        "flood_latency_p99_ratio_unpaced": f"{unpaced:.3f}",
        "flood_latency_p99_ratio_ordinary": f"{ordinary:.3f}",
        "restart_stop_latency_s": f"{stop:.3f}",
    })


if __name__ == "__main__":
    main()
