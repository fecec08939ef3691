"""Helpers for the end-to-end tests: real bridge and node processes on a private ROS_DOMAIN_ID each."""
import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NODE_BIN = ROOT / "target" / "release" / "sf-rssm"
BRIDGE_BIN = Path(sys.executable).parent / "sim-bridge"
# One machine: loopback only, as a single-host sim setup should run (and about four times cheaper per publish).
# Set here so the in-process rclpy peers and every child process agree.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# Each test gets its own DDS domain, so tests that run side by side never drive each other's car.
_domains = itertools.count(int(os.environ.get("SF_RSSM_TEST_DOMAIN_BASE", "100")) + os.getpid() % 50)


@pytest.fixture
def domain_env():
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(next(_domains))
    return env


class Proc:
    """A child process whose output goes to a log file; stopped with SIGINT like a user's Ctrl-C."""

    def __init__(self, args, env, log_path):
        self.log_path = log_path
        self.log = open(log_path, "w")
        self.popen = subprocess.Popen([str(a) for a in args], env=env, stdout=self.log, stderr=subprocess.STDOUT)

    def wait(self, timeout):
        return self.popen.wait(timeout=timeout)

    def stop(self, timeout=10):
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        self.log.close()
        return self.popen.returncode

    def output(self):
        if not self.log.closed:
            self.log.flush()
        return Path(self.log_path).read_text()


def start_node(env, tmp_path, *args, name="node"):
    assert NODE_BIN.exists(), f"{NODE_BIN} missing: run scripts/setup.sh"
    summary = tmp_path / f"{name}.json"
    proc = Proc([NODE_BIN, "drive", "--summary", summary, *args], env, tmp_path / f"{name}.log")
    proc.summary_path = summary
    return proc


def start_bridge(env, tmp_path, *args, name="bridge"):
    summary = tmp_path / f"{name}.json"
    proc = Proc([BRIDGE_BIN, "--summary", summary, *args], env, tmp_path / f"{name}.log")
    proc.summary_path = summary
    return proc


def run_lockstep(env, tmp_path, policy, bridge_args, node_args=(), timeout=240, name=None):
    """Runs node and bridge to the bridge's end; returns (bridge summary, node summary)."""
    name = name or policy
    node = start_node(env, tmp_path, "--policy", policy, *node_args, name=f"{name}_node")
    bridge = start_bridge(env, tmp_path, *bridge_args, name=f"{name}_bridge")
    try:
        rc = bridge.wait(timeout)
        assert rc == 0, f"bridge exited {rc}:\n{bridge.output()[-3000:]}\nnode:\n{node.output()[-3000:]}"
    finally:
        bridge.stop()
        node_rc = node.stop()
    assert node_rc == 0, f"node exited {node_rc}:\n{node.output()[-3000:]}"
    return json.loads(bridge.summary_path.read_text()), json.loads(node.summary_path.read_text())


def wait_until(predicate, timeout, interval=0.05):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()
