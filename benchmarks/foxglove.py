"""What a Foxglove viewer costs the node, written to BENCHMARKS.md (`foxglove`, and `foxglove-memory`).

    .venv/bin/python benchmarks/foxglove.py [--steps 600] [--rounds 2]
    .venv/bin/python benchmarks/foxglove.py --memory-steps 6000

The `cpu`-preset SF-RSSM (trained briefly on fixture bags) drives highway-fast-v0 in lockstep with `--foxglove`
three ways per round, alternated: no viewer connected; a viewer (a plain WebSocket client on the protocol's
subprotocol) subscribed to every channel and reading every frame; and one subscribed to every channel that never
reads, so the server's queue for it fills. Latency is the node's own, from a step's last part to its command. The
figures: p50 with the reading viewer over p50 without (goal at most 1.05), p99 with the stuck viewer over p99
without (goal at most 1.1), the node's anonymous memory growth beside the stuck viewer, and the camera frames per
second the reading viewer received against the lockstep rate. `--memory-steps` runs instead one long drive without a
viewer and one beside a stuck viewer, and reports the heap's growth after the first third of each.
"""
import argparse
import json
import statistics
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

import websocket

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))
from fixture_models import briefly_trained  # noqa: E402
from report import write_section  # noqa: E402
from sim_bridge.launch import local_env, start_bridge, start_node  # noqa: E402
from soak import sample  # noqa: E402
from test_foxglove import MESSAGE_DATA, connect, next_op, served_port  # noqa: E402

CAMERA = "/ego/camera/image_raw"
VIEWERS = ("none", "reading", "stuck")


class Viewer:
    """A WebSocket client subscribed to every advertised channel; `reading` ones count what arrives."""

    def __init__(self, port, reading):
        self.ws = connect(port)
        channels = next_op(self.ws, "advertise")["channels"]
        self.camera = next(c["id"] for c in channels if c["topic"] == CAMERA)
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": c["id"], "channelId": c["id"]}
                                                                      for c in channels]}))
        self.frames, self.camera_frames = 0, 0
        if reading:
            threading.Thread(target=self.read, daemon=True).start()

    def read(self):
        while True:
            try:
                frame = self.ws.recv()
            except websocket.WebSocketException:
                return
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                self.frames += 1
                self.camera_frames += struct.unpack_from("<I", frame, 1)[0] == self.camera


def run(tmp, model, steps, domain, viewer_kind, name):
    env = local_env(domain)
    node = start_node(env, tmp, "--checkpoint", model, "--greedy", "--foxglove", "127.0.0.1:0", name=name)
    viewer = None
    try:
        port = served_port(node)
        if viewer_kind != "none":
            viewer = Viewer(port, reading=viewer_kind == "reading")
        bridge = start_bridge(env, tmp, "--max-steps", str(steps), "--episode-steps", "150", "--seed", "1",
                              name=f"{name}_bridge")
        memory = [sample(node.popen.pid)["rss_anon_mb"]]
        while bridge.popen.poll() is None:
            time.sleep(2)
            memory.append(sample(node.popen.pid)["rss_anon_mb"])
        assert bridge.stop() == 0, bridge.output()[-3000:]
    finally:
        if viewer:
            viewer.ws.close()
        node.stop()
    bridged = json.loads(bridge.summary_path.read_text())
    driven = json.loads(node.summary_path.read_text())
    assert bridged["commands_missing"] == 0 and bridged["timeouts"] == 0, bridged
    return {"p50": driven["latency"]["p50_ms"], "p99": driven["latency"]["p99_ms"], "steps_per_s":
            bridged["steps_per_s"], "wall_s": bridged["ticks"] / bridged["steps_per_s"],
            "camera_frames": viewer.camera_frames if viewer else 0, "memory_growth_mb": memory[-1] - memory[1]
            if len(memory) > 2 else 0.0, "sent": driven["viewer_sent"], "dropped": driven["viewer_dropped"],
            "memory": memory}


def memory_section(tmp, model, steps):
    """One long run without a viewer and one beside a stuck viewer; the heap after the first third (the SDK's
    per-client backlog and the allocator's caches fill early) must stay flat beside the stuck viewer."""
    growth, minutes = {}, {}
    for i, kind in enumerate(("none", "stuck")):
        result = run(tmp, model, steps, 220 + i, kind, f"long_{kind}")
        memory = result["memory"]
        growth[kind] = memory[-1] - memory[len(memory) // 3]
        minutes[kind] = result["wall_s"] / 60
        print(kind, f"{growth[kind]:+.2f} MB after the first third", memory, flush=True)
    body = "\n".join([
        f"The `cpu`-preset SF-RSSM with `--foxglove`, {steps} lockstep steps of highway-fast-v0 without a viewer and "
        "beside a viewer subscribed to every channel that never reads; the node's anonymous resident memory "
        "(RssAnon) every 2 s, its growth from a third of the run to its end.",
        "",
        "| viewer | minutes | heap growth after the first third MB |",
        "|---|---|---|",
        *[f"| {kind} | {minutes[kind]:.1f} | {growth[kind]:+.2f} |" for kind in growth],
    ])
    write_section("foxglove-memory", "python benchmarks/foxglove.py " + " ".join(sys.argv[1:]), body, {
        "foxglove_stuck_viewer_heap_growth_mb": f"{growth['stuck']:.2f}",
    })


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--memory-steps", type=int, metavar="STEPS",
                   help="instead: one long run without a viewer and one beside a stuck viewer, their heap growth")
    args = p.parse_args()
    results = {kind: [] for kind in VIEWERS}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        model = briefly_trained(tmp, {"model": "cpu"})["model"]
        if args.memory_steps:
            return memory_section(tmp, model, args.memory_steps)
        for r in range(args.rounds):
            for i, kind in enumerate(VIEWERS):
                results[kind].append(run(tmp, model, args.steps, 200 + 3 * r + i, kind, f"{kind}{r}"))
                print(kind, results[kind][-1], flush=True)
    median = {kind: {key: statistics.median(r[key] for r in rs) for key in rs[0] if key != "memory"}
              for kind, rs in results.items()}
    p50_ratio = median["reading"]["p50"] / median["none"]["p50"]
    p99_ratio = median["stuck"]["p99"] / median["none"]["p99"]
    fps = median["reading"]["camera_frames"] / median["reading"]["wall_s"]

    def listed(runs, key):
        return ", ".join(f"{r[key]:.3f}" for r in runs)

    rows = [f"| {kind} | {listed(rs, 'p50')} | {listed(rs, 'p99')} | {median[kind]['steps_per_s']:.1f} | "
            f"{median[kind]['camera_frames']:.0f} | {median[kind]['memory_growth_mb']:+.1f} |"
            for kind, rs in results.items()]
    body = "\n".join([
        f"The `cpu`-preset SF-RSSM with `--foxglove`, {args.steps} lockstep steps of highway-fast-v0 per run, "
        f"{args.rounds} rounds alternating no viewer, a viewer reading every channel, and a viewer subscribed to "
        "every channel that never reads; latency from a step's last part to its command (the node's summary).",
        "",
        "| viewer | p50 ms per round | p99 ms per round | steps/s | camera frames received | node heap growth MB |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
        f"p50 with a reading viewer over none: **{p50_ratio:.3f}** (goal at most 1.05); p99 with a stuck viewer over "
        f"none: **{p99_ratio:.3f}** (goal at most 1.1). The reading viewer got {fps:.1f} camera frames per second "
        f"at a lockstep rate of {median['reading']['steps_per_s']:.1f} steps per second.",
    ])
    write_section("foxglove", "python benchmarks/foxglove.py " + " ".join(sys.argv[1:]), body, {
        "foxglove_latency_ratio": f"{p50_ratio:.3f}",
        "foxglove_stuck_viewer_p99_ratio": f"{p99_ratio:.3f}",
        "foxglove_camera_fps": f"{fps:.1f}",
    })


if __name__ == "__main__":
    main()
