"""Starting the bridge and the node together, like a ROS launch file: for scripts, benchmarks and tests.

Each process logs to a file; the node is stopped with SIGINT (a user's Ctrl-C) once the bridge has finished,
so both write their JSON summaries.
"""
import json
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from .claims import Claims

ROOT = Path(__file__).resolve().parents[2]
NODE_BIN = ROOT / "target" / "release" / "sf-rssm"
BRIDGE_BIN = Path(sys.executable).parent / "sim-bridge"


class Proc:
    """A child process whose output goes to a log file."""

    def __init__(self, args, env, log_path):
        self.log_path = Path(log_path)
        self.log = open(log_path, "w")
        self.popen = subprocess.Popen([str(a) for a in args], env=env, stdout=self.log, stderr=subprocess.STDOUT)

    def wait(self, timeout):
        return self.popen.wait(timeout=timeout)

    def stop(self, timeout=10):
        """SIGINT, then SIGKILL after `timeout` seconds; returns the exit code."""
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
        return self.log_path.read_text()


def start_node(env, out_dir, *args, name="node", node_bin=NODE_BIN):
    if not Path(node_bin).exists():
        raise FileNotFoundError(f"{node_bin} missing: run scripts/setup.sh")
    proc = Proc([node_bin, "drive", "--summary", Path(out_dir) / f"{name}.json", *args], env,
                Path(out_dir) / f"{name}.log")
    proc.summary_path = Path(out_dir) / f"{name}.json"
    return proc


def start_bridge(env, out_dir, *args, name="bridge"):
    proc = Proc([BRIDGE_BIN, "--summary", Path(out_dir) / f"{name}.json", *args], env, Path(out_dir) / f"{name}.log")
    proc.summary_path = Path(out_dir) / f"{name}.json"
    return proc


@dataclass
class LockstepRun:
    bridge: dict
    node: dict


def run_lockstep(env, out_dir, policy, bridge_args, node_args=(), timeout=240, name=None, node_bin=NODE_BIN):
    """Runs node and bridge until the bridge ends; raises with both logs if either fails. `node_bin`: another
    build of sf-rssm, e.g. a benchmark's baseline."""
    name = name or policy
    node = start_node(env, out_dir, "--policy", policy, *node_args, name=f"{name}_node", node_bin=node_bin)
    bridge = start_bridge(env, out_dir, *bridge_args, name=f"{name}_bridge")
    try:
        rc = bridge.wait(timeout)
        if rc != 0:
            raise RuntimeError(f"bridge exited {rc}:\n{bridge.output()[-3000:]}\nnode:\n{node.output()[-3000:]}")
    finally:
        bridge.stop()
        node_rc = node.stop()
    if node_rc != 0:
        raise RuntimeError(f"node exited {node_rc}:\n{node.output()[-3000:]}")
    return LockstepRun(bridge=json.loads(bridge.summary_path.read_text()),
                       node=json.loads(node.summary_path.read_text()))


def local_env(domain_id):
    """This process's environment on its own ROS domain, DDS kept on loopback."""
    return dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")


# Shared by every process on this machine that claims domains this way.
DOMAIN_CLAIMS = Claims("sf-rssm-ros-domains")


def claim_domain(first=100, last=232):
    """A ROS_DOMAIN_ID from `first` to `last` that no other claim on this machine holds, held until
    `release_domain` or this process's exit: tests running side by side, in one session or in several, never drive
    each other's car. 232 is the highest id DDS maps to ports."""
    domain = DOMAIN_CLAIMS.claim(range(first, last + 1))
    if domain is None:
        raise RuntimeError(f"every ROS domain from {first} to {last} is claimed by a process on this machine")
    return domain


def release_domain(domain):
    """Gives a claimed domain back (once nothing runs on it any more)."""
    DOMAIN_CLAIMS.release(domain)
