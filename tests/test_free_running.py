"""A free-running bridge (wall-clock ticks at the policy rate) starts its clock only once the node is there, so the
node answers from the first tick whenever it starts, and both summaries keep start-up apart from steady state."""
import json
import subprocess
import time

import numpy as np
from sim_bridge.launch import NODE_BIN, start_bridge, start_node

STEPS = 60


def test_a_node_started_after_a_free_running_bridge_answers_its_first_tick(domain_env, tmp_path):
    bridge = start_bridge(domain_env, tmp_path, "--free-running", "--policy-hz", "15", "--max-steps", str(STEPS),
                          "--episode-steps", "100", "--wait-for-node", "120")
    node = None
    try:
        # The node comes only once the bridge is up and waiting: before the fix, its clock was running by then.
        deadline = time.monotonic() + 120
        while "waiting up to" not in bridge.output():
            assert bridge.popen.poll() is None and time.monotonic() < deadline, bridge.output()[-2000:]
            time.sleep(0.1)
        node = start_node(domain_env, tmp_path, "--policy", "scripted", "--record", tmp_path / "bags")
        assert bridge.wait(240) == 0, bridge.output()[-2000:]
    finally:
        bridge.stop()
        node_rc = node.stop() if node else None
    assert node_rc == 0, node.output()[-2000:]
    b = json.loads(bridge.summary_path.read_text())
    n = json.loads(node.summary_path.read_text())
    assert b["ticks"] == STEPS
    assert b["startup_timeouts"] + b["steady_timeouts"] == b["timeouts"], b
    assert b["first_command_s"] is not None and b["first_command_s"] >= 0, b
    # Start-up apart: the first step's latency, then the window of the steps after it.
    assert n["first_step_latency_ms"] is not None and n["latency"]["samples"] == n["steps"] - 1, n
    assert n["steps"] + n["stale_steps_skipped"] <= STEPS, n
    export = tmp_path / "export"
    proc = subprocess.run([NODE_BIN, "bag", "export", "--out", export, tmp_path / "bags"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    stamps = np.load(export / "stamps.npy")
    assert len(stamps) > 0 and stamps[0] == 0, f"the node's first answered step is stamped {stamps[:3]}, not tick 0"
