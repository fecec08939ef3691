"""Lockstep throughput and control latency: bridge + node over DDS against the bridge alone, in one run.

    .venv/bin/python benchmarks/lockstep.py [--steps 1500] [--rounds 2]

"Lockstep" is the real bridge process and the real node process, the node answering each tick with the scripted
policy. "Alone" then steps the same scenario and seed with the camera but no ROS in the loop, replaying the controls
the lockstep run applied, so both drive the same trajectory, once left to the scheduler and once pinned to a CPU
as the bridge pins its simulator; the ratio is against the faster of the two. Both processes run with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, as a single-machine sim setup should. Rounds alternate so drift of this
shared machine hits both alike; the ratio uses the medians.
"""
import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from report import write_section  # noqa: E402
from sim_bridge.affinity import simulator_cpu  # noqa: E402
from sim_bridge.backends import make_backend  # noqa: E402
from sim_bridge.config import BridgeConfig  # noqa: E402
from sim_bridge.launch import local_env, run_lockstep  # noqa: E402

SCENARIO = dict(scenario="highway-fast-v0", seed=0, episode_steps=150)


def alone(steps, controls, pin):
    with simulator_cpu("auto" if pin else "off"):
        return _alone(steps, controls)


def _alone(steps, controls):
    backend = make_backend(BridgeConfig(**SCENARIO).validate())
    episode, state = 0, backend.reset(SCENARIO["seed"])
    backend.camera()
    replay = iter(controls)
    start = time.perf_counter()
    for _ in range(steps):
        if state.terminated or state.truncated:
            episode += 1
            state = backend.reset(SCENARIO["seed"] + episode)
        else:
            state = backend.step(*next(replay))
        backend.camera()
    elapsed = time.perf_counter() - start
    backend.close()
    return steps / elapsed


def lockstep(steps, domain):
    with tempfile.TemporaryDirectory() as tmp:
        args = ["--scenario", SCENARIO["scenario"], "--seed", str(SCENARIO["seed"]), "--episode-steps",
                str(SCENARIO["episode_steps"]), "--max-steps", str(steps), "--controls-log", f"{tmp}/controls.txt"]
        run = run_lockstep(local_env(domain), tmp, "scripted", args)
        controls = [tuple(map(float, line.split())) for line in Path(f"{tmp}/controls.txt").read_text().splitlines()]
    assert run.bridge["commands_missing"] == 0 and run.bridge["timeouts"] == 0, run.bridge
    return run.bridge, run.node, controls


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--rounds", type=int, default=2)
    args = p.parse_args()
    rows, alone_rates, ros_rates, p50s, p99s = [], [], [], [], []
    for r in range(args.rounds):
        bridge, node, controls = lockstep(args.steps, 180 + r)
        a_free, a_pinned = alone(args.steps, controls, pin=False), alone(args.steps, controls, pin=True)
        a = max(a_free, a_pinned)
        alone_rates.append(a)
        ros_rates.append(bridge["steps_per_s"])
        p50s.append(node["latency"]["p50_ms"])
        p99s.append(node["latency"]["p99_ms"])
        split = bridge["time_split_s"]
        rows.append(f"| {r + 1} | {a_free:.1f} / {a_pinned:.1f} | {bridge['steps_per_s']:.1f} | "
                    f"{bridge['steps_per_s'] / a:.3f} | "
                    f"{node['latency']['p50_ms']:.3f} | {node['latency']['p99_ms']:.3f} | "
                    f"{1e3 * split['sim'] / args.steps:.2f} / {1e3 * split['render'] / args.steps:.2f} / "
                    f"{1e3 * split['publish'] / args.steps:.2f} / {1e3 * split['wait_command'] / args.steps:.2f} |")
        print(rows[-1], flush=True)
    ratio = statistics.median(ros_rates) / statistics.median(alone_rates)
    body = "\n".join([
        f"{SCENARIO['scenario']}, 64x64 rgb8 camera, {args.steps} steps per measurement, {args.rounds} rounds "
        "alternating. Steps/s of bridge + node in lockstep over Fast DDS <-> RustDDS on loopback (scripted policy) "
        "against the bridge alone replaying the same controls without ROS (the ratio against the faster of its free "
        "and pinned runs). Latency: from the DDS receive time of the last message of a step to the node publishing "
        "its command, over every step of the run.",
        "",
        "| round | alone steps/s free / pinned | lockstep steps/s | ratio | latency p50 ms | latency p99 ms | "
        "bridge ms/step sim / render / publish / wait |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"Median ratio {ratio:.3f} (goal at least 0.9).",
    ])
    write_section("lockstep", "python benchmarks/lockstep.py " + " ".join(sys.argv[1:]), body, {
        "lockstep_ratio": f"{ratio:.3f}",
        "control_latency_p50_ms": f"{statistics.median(p50s):.3f}",
        "control_latency_p99_ms": f"{statistics.median(p99s):.3f}",
    })


if __name__ == "__main__":
    main()
