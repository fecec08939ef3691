"""Faults, measured: the node's control latency under a message flood against the same run without one, and how
soon after the simulator dies it commands a stop, in one run.

    .venv/bin/python benchmarks/faults.py [--steps 800] [--rounds 3] [--kills 5]

Flood: the lane keeper in lockstep with highway-fast-v0 for `--steps` ticks, with and without the flooder of
tests/test_faults.py beside it (camera and odometry from a plain rclpy publisher as fast as it can, stamped behind,
between and ahead of the ticks), alternated `--rounds` times; the figure is the median flooded p99 over the median
unflooded p99 (the node's own latency, from a step's last part to its command). The flooder shares this machine's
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


def lockstep_p99(steps, domain, flooded):
    stop, sent = threading.Event(), [0]
    flooder = threading.Thread(target=flood, args=(domain, stop, sent))
    if flooded:
        flooder.start()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            run = run_lockstep(local_env(domain), tmp, "scripted", [*BRIDGE_ARGS, "--max-steps", str(steps)])
    finally:
        stop.set()
        if flooded:
            flooder.join()
    assert run.bridge["commands_missing"] == 0 and run.bridge["timeouts"] == 0, run.bridge
    return run.node["latency"]["p99_ms"], sent[0] / run.bridge["ticks"], run.bridge["steps_per_s"]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=800)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--kills", type=int, default=5)
    args = p.parse_args()
    runs = {False: [], True: []}
    for r in range(args.rounds):
        for flooded in (False, True):
            runs[flooded].append(lockstep_p99(args.steps, 150 + 2 * r + flooded, flooded))
            print("flooded" if flooded else "quiet", runs[flooded][-1], flush=True)
    stops = []
    for k in range(args.kills):
        with tempfile.TemporaryDirectory() as tmp:
            node, latency = kill_the_bridge(local_env(160 + k), tmp, 20, STALE_AFTER_S)
            node.stop()
        assert latency is not None, "no stop command after the bridge died"
        stops.append(latency)
        print("stop after", latency, flush=True)
    p99 = {flooded: statistics.median(r[0] for r in rs) for flooded, rs in runs.items()}
    rows = [f"| {'flooded' if flooded else 'quiet'} | {', '.join(f'{r[0]:.2f}' for r in rs)} | {p99[flooded]:.2f} | "
            f"{statistics.median(r[1] for r in rs):.0f} | {statistics.median(r[2] for r in rs):.1f} |"
            for flooded, rs in runs.items()]
    ratio, stop = p99[True] / p99[False], statistics.median(stops)
    body = "\n".join([
        f"{args.steps} lockstep ticks of the lane keeper on highway-fast-v0 per run, {args.rounds} rounds alternating "
        "quiet and flooded runs; latency from a step's last part to its command (the node's summary).",
        "",
        "| run | p99 ms per round | median p99 ms | flood messages per tick | steps/s |",
        "|---|---|---|---|---|",
        *rows,
        "",
        f"Flooded over quiet p99: **{ratio:.2f}** (goal at most 2). After a SIGKILL of the bridge 20 ticks in "
        f"({args.kills} times, watchdog {STALE_AFTER_S} s) the stop came {', '.join(f'{s:.3f}' for s in stops)} s "
        f"after the last tick: median **{stop:.3f} s** (goal at most the watchdog plus 0.1 s).",
    ])
    write_section("faults", "python benchmarks/faults.py " + " ".join(sys.argv[1:]), body, {
        "flood_latency_p99_ratio": f"{ratio:.3f}",
        "restart_stop_latency_s": f"{stop:.3f}",
    })


if __name__ == "__main__":
    main()
