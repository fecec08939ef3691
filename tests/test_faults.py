"""Faults a deployment meets, with real processes on their own ROS domain: a simulator that dies and comes back, a
disk that fills up under the recorder, a flood of messages with stamps no step has."""
import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy_peer import RclpyPeer
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from sim_bridge.launch import NODE_BIN, run_lockstep, start_bridge, start_node
from test_bad_input import ego_state
from test_bags import counts_with_mcap_ros2, counts_with_rosbags, steps_answered

from sim_bridge import messages

STALE_AFTER_S = 0.5
DT = 0.2  # the bridge's default tick
BRIDGE_ARGS = ["--scenario", "highway-fast-v0", "--seed", "0", "--episode-steps", "100"]


def kill_the_bridge(env, out_dir, ticks_before_kill, stale_after_s):
    """Starts the node (the lane keeper) and a bridge, SIGKILLs the bridge after exactly `ticks_before_kill` ticks
    and waits for the node's stop command; returns the node, still running, and the seconds from its command for
    the last tick to its first stop command, both stamped by the node's own clock (DDS source timestamps), or None
    without a stop.

    The kill lands there however slow the machine or this test's peer: the bridge runs `--max-steps` ticks and then
    hangs, alive and mid-episode, opening its summary file, a FIFO nobody reads; the node's diagnostics (once a
    second, so a late match still hears them) say when it has answered them all. Counting the ticks the peer heard
    instead let a loaded machine run the bridge past its 100-tick episode before the kill (its end then showed as the
    killed episode's `truncated`)."""
    peer = RclpyPeer(env["ROS_DOMAIN_ID"])
    commands, diagnostics = [], []
    # With the message info: its source_timestamp is when the node published it.
    command_sub = peer.node.create_subscription(TwistStamped, "/ego/cmd_vel",
                                                lambda m, info: commands.append((info, m)), 1000)
    peer.node.create_subscription(DiagnosticArray, "/sf_rssm/diagnostics", diagnostics.append, 1000)
    node = start_node(env, out_dir, "--policy", "scripted", "--stale-after", str(stale_after_s))
    summary = Path(out_dir) / "killed_bridge.json"
    os.mkfifo(summary)
    bridge = None
    try:
        # The node's outputs reach the peer before the bridge starts: its diagnostics came, its commands match.
        heard = peer.spin_until(lambda: diagnostics and command_sub.get_publisher_count() > 0, 120)
        assert heard, node.output()[-3000:]
        bridge = start_bridge(env, out_dir, *BRIDGE_ARGS, "--max-steps", str(ticks_before_kill),
                              "--wait-for-node", "120", name="killed_bridge")

        def answered_all():
            return diagnostics and values(diagnostics[-1])["steps"] == str(ticks_before_kill)

        assert peer.spin_until(answered_all, 120), (bridge.output()[-3000:], node.output()[-3000:])
        assert bridge.popen.poll() is None, bridge.output()[-3000:]
        bridge.popen.send_signal(signal.SIGKILL)
        bridge.wait(10)
        assert peer.spin_until(lambda: first_stop(commands) is not None, 60), node.output()[-3000:]
    except BaseException:
        node.stop()
        raise
    finally:
        if bridge:
            bridge.stop()
        peer.close()
    stop = first_stop(commands)
    driving = [(info, c) for info, c in commands[:stop] if not is_stop(c)]
    if stop is None or not driving:
        return node, None
    last_tick = messages.stamp_key(messages.stamp_of(ticks_before_kill - 1, DT))
    assert messages.stamp_key(driving[-1][1].header.stamp) == last_tick, "the peer missed the last tick's command"
    return node, (commands[stop][0]["source_timestamp"] - driving[-1][0]["source_timestamp"]) / 1e9


def is_stop(command):
    return command.twist.linear.x == 0.0 and command.twist.angular.z == 0.0


def first_stop(commands):
    """The index of the first stop command among (message info, command) pairs; None before one."""
    return next((i for i, (_, c) in enumerate(commands) if is_stop(c)), None)


def values(array):
    return {kv.key: kv.value for kv in array.status[0].values}


# Killed early, its clock had run less than a second: the new clock's first stamps are not newer than the old.
@pytest.mark.parametrize("ticks_before_kill", [3, 20])
def test_a_restarted_simulator_gets_a_stop_then_a_fresh_episode(domain_env, tmp_path, ticks_before_kill):
    """The bridge is SIGKILLed mid-episode and started again: its /clock starts over and its episode number repeats.
    The node commands a stop within its watchdog time of the last tick, starts a new episode (its policy reset) at
    the new bridge's first step instead of continuing the old one, keeps the killed episode in its summary, counts
    the restart, and answers every step of the new bridge."""
    node, stop_latency = kill_the_bridge(domain_env, tmp_path, ticks_before_kill, STALE_AFTER_S)
    try:
        assert stop_latency is not None, "no stop command after the bridge died"
        second = start_bridge(domain_env, tmp_path, *BRIDGE_ARGS, "--max-steps", "30", "--wait-for-node", "120",
                              name="restarted_bridge")
        assert second.wait(300) == 0, second.output()[-3000:]
    finally:
        rc = node.stop()
    assert rc == 0, node.output()[-3000:]
    # The loop wakes at least every 50 ms to check the watchdog; measured by the node's own clock, so this test's
    # spinning adds nothing.
    assert stop_latency <= STALE_AFTER_S + 0.3, (stop_latency, node.output()[-2000:])

    restarted = json.loads(second.summary_path.read_text())
    assert restarted["ticks"] == 30 and restarted["commands_missing"] == 0 and restarted["timeouts"] == 0, restarted
    summary = json.loads(node.summary_path.read_text())
    assert summary["sim_restarts"] == 1, summary
    killed, after = summary["episodes"][0], summary["episodes"][1:]
    # Cut by the kill after exactly that many ticks: its step counter at the last one, and no end of its own.
    assert killed["episode"] == 0 and killed["steps"] == ticks_before_kill - 1, summary["episodes"]
    assert not (killed["terminated"] or killed["truncated"]), summary["episodes"]
    # An episode's `steps` is the bridge's step counter at its last tick, 0 at the reset: 29 after 30 ticks.
    assert [e["episode"] for e in after] == [0] and after[0]["steps"] == 29, summary["episodes"]
    assert summary["stop_commands"] >= 1 and summary["watchdog_trips"] >= 1


@pytest.fixture
def small_disk(tmp_path):
    """A 40 kB tmpfs: a few seconds of recording fill it (mounting needs root, as on this project's CI)."""
    disk = tmp_path / "small_disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=40k", "tmpfs", str(disk)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()}")
    yield disk
    subprocess.run(["umount", str(disk)], check=True)


def test_a_full_disk_stops_the_recording_not_the_driving(domain_env, tmp_path, small_disk):
    """The disk fills a few seconds into the run: every tick is still answered, the node exits cleanly with its
    summary, the lost messages are counted as record errors, and the bag written so far, once `bag recover` has
    rewritten it (onto a disk with room), opens in both independent readers with whole steps."""
    args = ["--scenario", "highway-fast-v0", "--seed", "0", "--episode-steps", "100", "--max-steps", "300"]
    run = run_lockstep(domain_env, tmp_path, "scripted", args, node_args=["--record", small_disk])
    assert run.bridge["ticks"] == 300 and run.bridge["commands_missing"] == 0 and run.bridge["timeouts"] == 0
    node = run.node
    assert node["steps"] == 300 and node["commands"] == 300
    assert node["record_errors"] > 0 and node["recorded_messages"] > 0, node
    (bag,) = [Path(b) for b in node["bags"]]
    recovered = tmp_path / "recovered.mcap"
    proc = subprocess.run([NODE_BIN, "bag", "recover", bag, recovered], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    counts = counts_with_mcap_ros2([recovered])
    assert counts == counts_with_rosbags([recovered]) and counts["/clock"] > 0, counts
    inputs = [counts[t] for t in ("/clock", "/ego/camera/image_raw", "/ego/odom", "/sim/status")]
    assert max(inputs) - min(inputs) <= 1 and counts["/clock"] < 300, counts


def flood(domain_id, stop, sent, per_tick=None):
    """Publishes camera and odometry stamped a few ticks behind the latest /clock, between two ticks, and 2 to 100 s
    ahead of it, until `stop` is set; counts what it sent into `sent`. With `per_tick`, that many of each topic in a
    burst as each new /clock arrives (the issue's "20x the tick rate", landing as the tick's own parts do); without,
    as fast as rclpy can."""
    peer = RclpyPeer(domain_id, name="flooder")
    latest = [0]
    peer.node.create_subscription(Clock, "/clock", lambda m: latest.__setitem__(0, messages.stamp_key(m.clock)), 10)
    camera = peer.publisher(Image, "/ego/camera/image_raw")
    odometry = peer.publisher(Odometry, "/ego/odom")
    frame = np.full((64, 64, 3), 90, dtype=np.uint8)
    offsets_s = [-0.6, -0.2, 0.1, 2.0, 100.0]
    flooded_tick = None
    try:
        while not stop.is_set():
            peer.executor.spin_once(timeout_sec=0 if per_tick is None else 0.005)
            if per_tick is not None and latest[0] == flooded_tick:
                continue
            flooded_tick = latest[0]
            for k in range(per_tick or len(offsets_s)):
                ns = max(0, latest[0] + int(offsets_s[k % len(offsets_s)] * 1e9))
                stamp = messages.stamp_of(ns / 1e9, 1.0)
                camera.publish(messages.image_msg(frame, stamp, "ego/camera"))
                odometry.publish(messages.odometry_msg(ego_state(), stamp, "ego"))
                sent[0] += 2
    finally:
        peer.close()


def rss_mb(pid):
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def test_a_flood_of_stale_and_future_stamps_is_shed_and_every_tick_answered(domain_env, tmp_path):
    """A plain rclpy publisher sends camera and odometry many times faster than the ticks, stamped behind the
    latest /clock, between ticks and far ahead of it, while the bridge runs in lockstep: every tick is answered
    exactly once with its own stamp and no command answers a stamp that never was a complete step; the node
    rejects the stamps ahead of its clock and counts the stale ones as late, and its memory stays flat."""
    stop, sent = threading.Event(), [0]
    flooder = threading.Thread(target=flood, args=(domain_env["ROS_DOMAIN_ID"], stop, sent))
    flooder.start()
    node = start_node(domain_env, tmp_path, "--policy", "scripted", "--progress-every", "0.25")
    bridge = start_bridge(domain_env, tmp_path, *BRIDGE_ARGS, "--max-steps", "800")
    rss, settled = [], []
    try:
        while bridge.popen.poll() is None:
            rss.append(rss_mb(node.popen.pid))
            # Settled: once the node has answered half the ticks (by its progress line), not after half the run's
            # wall time, which holds the bridge's start-up too (seconds, however fast the ticks then come).
            if steps_answered(node.output()) >= 400:
                settled.append(rss[-1])
            time.sleep(0.25)
        assert bridge.wait(1) == 0, bridge.output()[-3000:]
    finally:
        stop.set()
        flooder.join()
        bridge.stop()
        rc = node.stop()
    assert rc == 0, node.output()[-3000:]
    run, summary = json.loads(bridge.summary_path.read_text()), json.loads(node.summary_path.read_text())
    assert run["ticks"] == 800 and run["timeouts"] == 0, run
    for key in ("commands_missing", "commands_duplicate", "commands_unknown_stamp"):
        assert run[key] == 0, (key, run)
    assert summary["steps"] == 800 and summary["commands"] == 800, summary
    assert sent[0] >= 20 * 800, f"the flood sent {sent[0]} messages for 800 ticks"
    assert summary["rejected"]["rejected_stamp_ahead_of_clock"] > 0 and summary["late_parts"] > 0, summary
    # Bounded: the flood's buffers (DDS histories, the allocator's caches) fill within the first ticks, then the
    # resident memory stays flat (measured: 159 MB when the ticks begin, up 25 MB over the first 150 to 190 ticks,
    # then within 3 MB; the run's first half in wall time, the bridge's start-up included, ended inside that rise).
    assert len(settled) >= 4 and max(settled) - settled[0] < 8, (settled, rss)


def thread_policies(pid):
    """{thread name: (scheduling policy, real-time priority)} of a process's threads, from /proc."""
    policies = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        stat = (task / "stat").read_text()
        fields = stat.rsplit(")", 1)[1].split()  # fields 3 onwards; the name may hold spaces
        policies[(task / "comm").read_text().strip()] = (int(fields[38]), int(fields[37]))
    return policies


def realtime_run(env, tmp_path, name, node_bin=NODE_BIN):
    """The lane keeper with --realtime-priority 10, recording and serving Foxglove, for 60 ticks; returns the
    node's thread policies while it drove, its summary and its log."""
    node = start_node(env, tmp_path, "--policy", "scripted", "--realtime-priority", "10", "--record",
                      tmp_path / f"{name}_bags", "--foxglove", "0", "--max-steps", "60", name=name, node_bin=node_bin)
    bridge = None
    try:
        # Every thread is up and placed once the node says it drives; read before the bridge starts, so the node
        # cannot have finished its 60 steps and exited however late this test gets to look.
        deadline = time.monotonic() + 120
        while "driving with policy" not in node.output():
            assert time.monotonic() < deadline and node.popen.poll() is None, node.output()[-3000:]
            time.sleep(0.1)
        policies = thread_policies(node.popen.pid)
        bridge = start_bridge(env, tmp_path, *BRIDGE_ARGS, "--max-steps", "60", name=f"{name}_bridge")
        assert bridge.wait(120) == 0, bridge.output()[-3000:]
        assert node.wait(30) == 0, node.output()[-3000:]
    finally:
        if bridge:
            bridge.stop()
        node.stop()
    summary = json.loads(node.summary_path.read_text())
    assert summary["steps"] == 60 and summary["commands"] == 60, summary
    return policies, summary, node.output()


@pytest.mark.skipif(os.geteuid() != 0 or not Path("/usr/bin/setpriv").exists(),
                    reason="needs root and setpriv to grant and deny SCHED_FIFO")
def test_realtime_priority_raises_the_control_loop_and_dds_only_and_a_refusal_drives_on(domain_env, tmp_path):
    """With the permission, the control thread and the DDS threads run under SCHED_FIFO and the recorder, the
    Foxglove viewer and its server stay ordinary (they must not preempt the simulator); without it (no
    CAP_SYS_NICE, RLIMIT_RTPRIO 0) the node warns, says so in its summary and drives every tick all the same."""
    fifo, other = 1, 0
    policies, summary, _ = realtime_run(domain_env, tmp_path, "granted")
    assert summary["realtime_priority"] == 10, summary
    assert policies["sf-rssm"] == (fifo, 10), policies
    dds = [p for name, p in policies.items() if name.startswith("RustDDS")]
    assert dds and all(p == (fifo, 10) for p in dds), policies
    for name in ("sf-rssm-recorde", "sf-rssm-viewer", "sf-rssm-foxglov"):
        assert policies[name] == (other, 0), (name, policies)
    denied = tmp_path / "denied_node.sh"
    denied.write_text(f'#!/bin/sh\nexec prlimit --rtprio=0:0 setpriv --bounding-set=-sys_nice "{NODE_BIN}" "$@"\n')
    denied.chmod(0o755)
    policies, summary, log = realtime_run(domain_env, tmp_path, "denied", node_bin=str(denied))
    assert summary["realtime_priority"] is None, summary
    assert "cannot run under SCHED_FIFO at priority 10" in log, log[-3000:]
    assert all(p == (other, 0) for p in policies.values()), policies
