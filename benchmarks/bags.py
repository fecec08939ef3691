"""Recording throughput and dataset loading, written to BENCHMARKS.md.

    .venv/bin/python benchmarks/bags.py [--steps 3000] [--rounds 3]

1. Recorder: `cargo bench --bench record` feeds the real recorder at rising rates (a lockstep step's seven
   topics, 64x64 camera) and reports the highest rate with zero loss and the MB/s written.
2. End to end: the real bridge and node record a seeded run (scripts/make_fixture_bags.py); its drop count.
3. Loading that bag: `cargo bench --bench load` (the Rust dataset: decode, validate, align, episodes) against
   rosbags decoding the same bag's camera, odometry, status and action messages into NumPy arrays in Python,
   alternated `--rounds` times; ratio of the medians. Peak memory of the Rust loader (its own process) against
   the raw pixel bytes of the loaded steps.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "scripts"))
import make_fixture_bags  # noqa: E402
from report import write_section  # noqa: E402

TOPICS = ("/ego/camera/image_raw", "/ego/odom", "/sim/status", "/sf_rssm/action")


def cargo_bench(name, *args):
    # The same build environment as scripts/setup.sh, so cargo reuses its build of tch.
    env = dict(os.environ, PATH=f"{ROOT / '.venv' / 'bin'}:{os.environ['PATH']}", LIBTORCH_USE_PYTORCH="1")
    out = subprocess.run(["cargo", "bench", "--quiet", "--bench", name, "--", *map(str, args)], cwd=ROOT,
                         capture_output=True, text=True, check=True, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def load_with_rosbags(bags):
    """Decodes the dataset's four topics with rosbags into arrays; returns (camera frames, seconds)."""
    start = time.perf_counter()
    images, actions, rewards = [], [], []
    with AnyReader([Path(b) for b in bags]) as reader:
        connections = [c for c in reader.connections if c.topic in TOPICS]
        for connection, _, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, connection.msgtype)
            if connection.topic == TOPICS[0]:
                images.append(np.frombuffer(msg.data, dtype=np.uint8).reshape(msg.height, msg.width, 3))
            elif connection.topic == TOPICS[3]:
                actions.append(np.asarray(msg.axes, dtype=np.float32))
            elif connection.topic == TOPICS[2]:
                values = {kv.key: kv.value for kv in msg.status[0].values}
                rewards.append(float(values["reward"]))
    frames, _, _ = np.stack(images), np.stack(actions), np.asarray(rewards, dtype=np.float32)
    return len(frames), time.perf_counter() - start


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rec = cargo_bench("record", tmp / "record")
        print("recorder:", rec, flush=True)
        run = make_fixture_bags.make(tmp / "run", steps=args.steps, episode_steps=150, seed=0)
        bags = sorted((tmp / "run" / "bags").glob("*.mcap"))
        bag_bytes = sum(b.stat().st_size for b in bags)
        rust, python = [], []
        for _ in range(args.rounds):
            rust.append(cargo_bench("load", *bags))
            python.append(load_with_rosbags(bags))
            print("rust", rust[-1], "rosbags", python[-1], flush=True)
    rust_rate = statistics.median(r["steps_per_s"] for r in rust)
    python_rate = statistics.median(n / s for n, s in python)
    speedup = rust_rate / python_rate
    # The loader's own memory: peak RSS less the RSS before loading (the process with libtorch's code mapped).
    def loader_bytes(r):
        return r["peak_rss_bytes"] - r["baseline_rss_bytes"]

    memory_ratio = statistics.median(loader_bytes(r) / r["raw_pixel_bytes"] for r in rust)
    steps = rust[0]["steps"]
    e2e_rate = run.bridge["steps_per_s"]
    body = "\n".join([
        "**Recording.** The real recorder (bounded queue, writer thread, zstd chunks, flush every second) fed a "
        "lockstep step's seven topics with a 64x64 rgb8 road scene, two seconds per rate, doubling then bisecting.",
        "",
        "| rate steps/s | dropped |",
        "|---|---|",
        *[f"| {t['rate']} | {t['dropped']} |" for t in rec["trials"]],
        "",
        f"Highest zero-loss rate {rec['record_max_hz']} steps/s (first lossy {rec['first_lossy_hz']}), i.e. "
        f"{rec['payload_mb_per_s']:.1f} MB/s of CDR messages in, {rec['mb_per_s']:.2f} MB/s of compressed MCAP "
        f"written (rendered roads compress well). End to end with the real bridge and node: {run.bridge['ticks']} "
        f"lockstep steps at {e2e_rate:.0f} steps/s recorded with {run.node['record_dropped']} dropped, "
        f"{run.node['recorded_messages']} messages, {bag_bytes / 1e6:.2f} MB.",
        "",
        f"**Loading** that bag ({steps} steps, {rust[0]['messages']} messages): the Rust dataset loader (decode, "
        "validate, align by stamp, episodes) against rosbags (AnyReader + deserialize into NumPy, no alignment).",
        "",
        "| round | Rust steps/s | rosbags steps/s | Rust loader memory / raw pixels | process peak RSS MB |",
        "|---|---|---|---|---|",
        *[f"| {i + 1} | {r['steps_per_s']:.0f} | {n / s:.0f} | {loader_bytes(r) / r['raw_pixel_bytes']:.3f} | "
          f"{r['peak_rss_bytes'] / 1e6:.0f} |" for i, (r, (n, s)) in enumerate(zip(rust, python))],
        "",
        f"Median speed-up {speedup:.1f}x (goal at least 5x). The loader's peak memory (peak RSS less the RSS before "
        f"loading, {rust[0]['baseline_rss_bytes'] / 1e6:.0f} MB, mostly libtorch's code) is {memory_ratio:.2f}x the "
        f"raw pixel bytes ({rust[0]['raw_pixel_bytes'] / 1e6:.1f} MB of pixels; the rest is the mapped bag and the "
        "per-step arrays).",
    ])
    write_section("bags", "python benchmarks/bags.py " + " ".join(sys.argv[1:]), body, {
        "record_max_hz": rec["record_max_hz"],
        "record_mb_per_s": f"{rec['mb_per_s']:.3f}",
        "load_speedup_vs_rosbags": f"{speedup:.1f}",
        "load_memory_ratio": f"{memory_ratio:.3f}",
    })


if __name__ == "__main__":
    main()
