"""Malformed inputs from a plain rclpy publisher: counted, reported, never commanded from; the node survives."""
import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy_peer import RclpyPeer
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, Joy
from sim_bridge.backends import EgoState
from sim_bridge.launch import start_node

from sim_bridge import messages

DT = 0.2


def ego_state(**overrides):
    values = dict(x=1.0, y=0.0, yaw=0.0, speed=20.0, vx=20.0, vy=0.0, yaw_rate=0.0, reward=0.5, terminated=False,
                  truncated=False, collision_impulse=0.0, lane_offset=0.2, heading_error=0.0, progress=4.0,
                  speed_limit=30.0)
    values.update(overrides)
    return EgoState(**values)


def stamp_ns(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_bad_images_and_nan_odometry_are_counted_and_never_commanded(domain_env, tmp_path):
    peer = RclpyPeer(domain_env["ROS_DOMAIN_ID"])
    pubs = {
        "clock": peer.publisher(Clock, "/clock"),
        "status": peer.publisher(DiagnosticArray, "/sim/status"),
        "odom": peer.publisher(Odometry, "/ego/odom"),
        "camera": peer.publisher(Image, "/ego/camera/image_raw"),
    }
    cmds = peer.subscribe(TwistStamped, "/ego/cmd_vel")
    actions = peer.subscribe(Joy, "/sf_rssm/action")
    diagnostics = peer.subscribe(DiagnosticArray, "/sf_rssm/diagnostics")
    node = start_node(domain_env, tmp_path, "--policy", "scripted", "--stale-after", "1.0")
    good_frame = np.full((64, 64, 3), 90, dtype=np.uint8)

    def publish_tick(tick, image=None, state=None):
        stamp = messages.stamp_of(tick, DT)
        pubs["clock"].publish(messages.clock_msg(stamp))
        pubs["status"].publish(messages.status_msg(ego_state(), stamp, 0, tick, "test", "default", DT))
        pubs["odom"].publish(messages.odometry_msg(state or ego_state(), stamp, "ego"))
        pubs["camera"].publish(image if image is not None else messages.image_msg(good_frame, stamp, "ego/camera"))
        peer.spin_for(0.05)
        return messages.stamp_key(stamp)

    def bad_image(tick, **fields):
        msg = messages.image_msg(good_frame, messages.stamp_of(tick, DT), "ego/camera")
        for name, value in fields.items():
            setattr(msg, name, value)
        return msg

    try:
        # Matched both ways: our side has, and the node's diagnostics reach us.
        assert peer.spin_until(lambda: peer.matched() and diagnostics, 60), "the node never matched the peer"
        # The node may match our publishers later than we matched it, and lose what came before: the first tick is
        # sent again (its parts then come late for a settled stamp) until the node has answered it.
        deadline = time.monotonic() + 60
        good = [publish_tick(0)]
        while not peer.spin_until(lambda: actions or int(values(diagnostics[-1])["steps"]) > 0, 1.0):
            assert time.monotonic() < deadline, "the node never answered the first tick"
            publish_tick(0)
        assert peer.spin_until(lambda: actions, 60), "the first tick's action never came"
        bad = [
            publish_tick(1, image=bad_image(1, width=32, height=32, step=96, data=bytes(32 * 32 * 3))),
            publish_tick(2, image=bad_image(2, encoding="bgr8")),
            publish_tick(3, image=bad_image(3, data=bytes(100))),
            publish_tick(4, state=ego_state(x=math.nan, speed=math.inf)),
        ]
        good += [publish_tick(t) for t in range(5, 9)]
        assert peer.spin_until(lambda: len(actions) == len(good), 60), (len(actions), len(good))
        # The watchdog: no further steps, so after its second the node commands a stop.
        assert peer.spin_until(lambda: any(c.twist.linear.x == 0.0 for c in cmds), 60), "no stop command"
        assert peer.spin_until(lambda: values(diagnostics[-1])["watchdog"] == "stale", 60), "watchdog not reported"
        # And the node keeps running: good steps afterwards are answered again, and while they keep coming (a
        # few a second, so a loaded machine cannot let the watchdog lapse between them) it reports ok.
        tick, deadline = 9, time.monotonic() + 60
        while values(diagnostics[-1])["watchdog"] != "ok":
            assert time.monotonic() < deadline, "the watchdog never recovered"
            good.append(publish_tick(tick))
            peer.spin_for(0.15)
            tick += 1
        assert peer.spin_until(lambda: len(actions) == len(good), 60)
        assert peer.spin_until(lambda: int(values(diagnostics[-1])["steps"]) == len(good), 60)
    finally:
        rc = node.stop()
        peer.close()
    assert rc == 0, node.output()

    assert [stamp_ns(a) for a in actions] == good, "actions only for the good steps"
    step_cmds = [c for c in cmds if c.twist.linear.x != 0.0]
    assert [stamp_ns(c) for c in step_cmds] == good
    assert not any(stamp_ns(c) in bad for c in step_cmds)
    last = values(diagnostics[-1])
    assert last["rejected_image_wrong_size"] == "1"
    assert last["rejected_image_wrong_encoding"] == "1"
    assert last["rejected_image_bad_length"] == "1"
    assert last["rejected_odometry_non_finite"] == "1"
    assert int(last["partial_steps_dropped"]) == 4
    assert int(last["steps"]) == len(good) and int(last["stop_commands"]) >= 1
    # rclpy gives `byte` fields as bytes: WARN is b"\x01".
    assert any(d.status[0].level == b"\x01" and d.status[0].message == "rejecting malformed inputs"
               for d in diagnostics)
    assert "rejected input stamped" in node.output()


def values(array):
    return {kv.key: kv.value for kv in array.status[0].values}
