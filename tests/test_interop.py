"""Interop with plain rclpy: it hears the node's outputs, and `sf-rssm echo` hears rclpy's publishers."""
import subprocess
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy_peer import RclpyPeer
from sensor_msgs.msg import Joy
from sim_bridge.launch import NODE_BIN, start_bridge, start_node
from std_msgs.msg import Float32


def stamp_ns(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def diag_values(array):
    return {kv.key: kv.value for kv in array.status[0].values}


@pytest.fixture
def peer(domain_env):
    p = RclpyPeer(domain_env["ROS_DOMAIN_ID"])
    yield p
    p.close()


def test_rclpy_subscriber_receives_commands_actions_and_diagnostics(domain_env, tmp_path, peer):
    cmds = peer.subscribe(TwistStamped, "/ego/cmd_vel")
    actions = peer.subscribe(Joy, "/sf_rssm/action")
    diagnostics = peer.subscribe(DiagnosticArray, "/sf_rssm/diagnostics")
    node = start_node(domain_env, tmp_path, "--policy", "scripted")
    try:
        # Matched both ways before the first step: our side has, and the node's diagnostics reach us.
        assert peer.spin_until(lambda: peer.matched() and diagnostics, 60), "rclpy never matched the node's publishers"
        bridge = start_bridge(domain_env, tmp_path, "--max-steps", "80", "--episode-steps", "50")
        assert peer.spin_until(lambda: bridge.popen.poll() is not None, 300), bridge.output()
        peer.spin_until(lambda: len(cmds) >= 80 and len(actions) >= 80
                        and diag_values(diagnostics[-1])["steps"] == "80", 60)
        assert bridge.stop() == 0, bridge.output()
    finally:
        node.stop()
    assert len(cmds) == 80 and len(actions) == 80, (len(cmds), len(actions))
    assert [stamp_ns(c) for c in cmds] == [stamp_ns(a) for a in actions]
    assert [stamp_ns(c) for c in cmds] == [round(i * 0.2e9) for i in range(80)], "stamps follow the sim clock"
    assert all(c.header.frame_id == "ego" and c.twist.linear.x > 0 for c in cmds)
    assert all(len(a.axes) == 2 and all(-1 <= x <= 1 for x in a.axes) for a in actions)
    status = diagnostics[-1].status[0]
    values = diag_values(diagnostics[-1])
    assert status.name == "sf_rssm" and values["policy"] == "scripted"
    assert int(values["steps"]) == 80 and values["watchdog"] in ("ok", "stale")


def run_echo(env, topic, count, publish, peer):
    """Publishes until `sf-rssm echo` has printed `count` messages and exited, however long it takes to match."""
    proc = subprocess.Popen([str(NODE_BIN), "echo", topic, "--count", str(count), "--timeout", "120"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    i, deadline = 0, time.monotonic() + 150
    while proc.poll() is None and time.monotonic() < deadline:
        publish(i)
        peer.spin_for(0.05)
        i += 1
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    return out


def test_echo_prints_what_a_plain_rclpy_publisher_sends(domain_env, peer):
    pub = peer.publisher(Float32, "/sf_rssm/curiosity")
    out = run_echo(domain_env, "/sf_rssm/curiosity", 3, lambda i: pub.publish(Float32(data=0.25)), peer)
    assert out.count("---\n") == 3 and out.count("data: 0.25\n") == 3, out

    odom_pub = peer.publisher(Odometry, "/ego/odom")

    def publish_odom(i):
        msg = Odometry(child_frame_id="ego")
        msg.header.frame_id = "map"
        msg.header.stamp.sec = 7
        msg.pose.pose.position.x = 12.5
        odom_pub.publish(msg)

    out = run_echo(domain_env, "/ego/odom", 1, publish_odom, peer)
    assert "child_frame_id: ego" in out and "frame_id: map" in out and "x: 12.5" in out, out
    assert "sec: 7" in out and "covariance:" in out, out


def test_echo_rejects_a_topic_outside_the_contract(domain_env):
    proc = subprocess.run([str(NODE_BIN), "echo", "/chatter", "--count", "1"], env=domain_env,
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode != 0
    assert "/chatter is not a contract topic" in proc.stderr and "/sf_rssm/curiosity" in proc.stderr
