"""Soak: the learned node in lockstep with the bridge for a long time, recording, while its resident memory, open
files and threads are sampled. Written to BENCHMARKS.md (`soak`).

    .venv/bin/python benchmarks/soak.py [--minutes 60] [--sample-every 30]

A `cpu`-preset SF-RSSM trained briefly on fixture bags drives highway-fast-v0 (150-step episodes, so the policy
and recurrent state reset over and over) with `--record` on and 100 MB file splits. The node is sampled from /proc
every `--sample-every` seconds. Growth is the least-squares slope over the samples after the warm-up (the first
10% of the run, at least 2 minutes: libtorch's and DDS's buffers settle there). At the end every tick must have
been answered (the bridge's summary: no missing command, no timeout) and the recorded bags must pass `bag check`.
"""
import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from fixture_models import briefly_trained  # noqa: E402
from report import write_section  # noqa: E402
from sim_bridge.launch import NODE_BIN, local_env, start_bridge, start_node  # noqa: E402

DOMAIN = 190


def sample(pid):
    """Anonymous and total resident memory (MB), open file descriptors and threads of process `pid`. The anonymous
    part is the heap a leak would grow; the total also counts libtorch's mapped library pages, which the kernel
    evicts and reloads as other processes need memory."""
    status = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
    mb = lambda key: int(status[key].split()[0]) / 1024  # noqa: E731
    return {"rss_anon_mb": mb("RssAnon"), "rss_mb": mb("VmRSS"),
            "fds": len(list(Path(f"/proc/{pid}/fd").iterdir())), "threads": int(status["Threads"])}


def slope_per_hour(points):
    """Least-squares slope of (seconds, value) points, per hour."""
    n = len(points)
    mean_t = sum(t for t, _ in points) / n
    mean_v = sum(v for _, v in points) / n
    var = sum((t - mean_t) ** 2 for t, _ in points)
    return 3600 * sum((t - mean_t) * (v - mean_v) for t, v in points) / var if var else 0.0


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=60)
    p.add_argument("--sample-every", type=float, default=30)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        model = briefly_trained(tmp, {"model": "cpu"})["model"]
        env = local_env(DOMAIN)
        node = start_node(env, tmp, "--checkpoint", model, "--record", tmp / "soak", "--split-size-mb", "100")
        bridge = start_bridge(env, tmp, "--scenario", "highway-fast-v0", "--episode-steps", "150", "--seed", "0")
        samples = []
        start = time.monotonic()
        try:
            while time.monotonic() - start < args.minutes * 60:
                time.sleep(args.sample_every)
                elapsed = time.monotonic() - start
                for proc in (node, bridge):
                    if proc.popen.poll() is not None:
                        raise RuntimeError(f"{proc.log_path.name} exited {proc.popen.returncode}:\n"
                                           f"{proc.output()[-3000:]}")
                samples.append((elapsed, sample(node.popen.pid)))
                print(f"{elapsed / 60:5.1f} min: {samples[-1][1]}", flush=True)
        finally:
            bridge_rc = bridge.stop(timeout=30)
            node_rc = node.stop(timeout=30)
        assert bridge_rc == 0 and node_rc == 0, (bridge.output()[-3000:], node.output()[-3000:])
        bridged = json.loads(bridge.summary_path.read_text())
        driven = json.loads(node.summary_path.read_text())
        assert bridged["commands_missing"] == 0 and bridged["timeouts"] == 0, bridged
        checked = subprocess.run([NODE_BIN, "bag", "check", *driven["bags"]], capture_output=True, text=True)
        assert checked.returncode == 0, checked.stdout + checked.stderr
        bag_files = len(driven["bags"])
    warm_up_s = max(120.0, 0.1 * args.minutes * 60)
    settled = [(t, s) for t, s in samples if t >= warm_up_s] or samples
    keys = ("rss_anon_mb", "rss_mb", "fds", "threads")
    growth = {key: slope_per_hour([(t, s[key]) for t, s in settled]) for key in keys}
    ranges = {key: (min(s[key] for _, s in settled), max(s[key] for _, s in settled)) for key in growth}
    hours = samples[-1][0] / 3600
    body = "\n".join([
        f"The `cpu`-preset SF-RSSM (trained 2 updates on fixture bags) drove highway-fast-v0 in lockstep for "
        f"{hours * 60:.0f} minutes ({bridged['ticks']:,} ticks, {len(bridged['episodes'])} episodes of up to 150 "
        f"steps: a model this briefly trained crashes often, so the node resets over and over; "
        f"{bridged['steps_per_s']:.1f} steps/s), recording {driven['recorded_messages']:,} messages into "
        f"{bag_files} bag file(s) (100 MB splits; `sf-rssm bag check` passed on each). "
        f"Every tick was answered: {bridged['commands_missing']} missing commands, {bridged['timeouts']} timeouts, "
        f"{driven['record_errors']} record errors, {driven['record_dropped']} recorder drops. The node sampled every "
        f"{args.sample_every:.0f} s; growth is the least-squares slope after the first {warm_up_s / 60:.0f} minutes.",
        "",
        "| quantity | at the first sample | after the warm-up, min - max | growth per hour |",
        "|---|---|---|---|",
        *(f"| {key} | {samples[0][1][key]:.1f} | {ranges[key][0]:.1f} - {ranges[key][1]:.1f} | {growth[key]:+.2f} |"
          for key in growth),
        "",
        f"Anonymous resident memory (the heap) grew **{growth['rss_anon_mb']:.2f} MB/h** after the warm-up (goal at "
        "most 5); the total resident memory also counts libtorch's library pages, which the kernel evicts and reads "
        "back as other processes need memory.",
    ])
    write_section("soak", "python benchmarks/soak.py " + " ".join(sys.argv[1:]), body,
                  {"soak_rss_growth_mb_per_h": f"{growth['rss_anon_mb']:.2f}"})


if __name__ == "__main__":
    main()
