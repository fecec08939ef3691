"""Builds the contract's ROS messages from an EgoState and a camera frame (pure, no node needed).

Array fields get the types rosidl's setters take as they are (`array.array('B')` for uint8[], a float64 numpy array
for float64[36]): from bytes or a list, each setter checks every element in Python, which cost the bridge about 0.15
ms a tick of the simulator's time."""
import array

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image

from .frames import yaw_to_quaternion

# Ground truth from a simulator: tiny, not zero, so consumers that invert covariances stay finite.
GROUND_TRUTH_VARIANCE = 1e-6
_COVARIANCE = np.array([GROUND_TRUTH_VARIANCE if i % 7 == 0 else 0.0 for i in range(36)])
_COVARIANCE.flags.writeable = False
STATUS_KEYS = ("episode", "step", "reward", "terminated", "truncated", "collision_impulse", "lane_offset",
               "heading_error", "progress", "speed_limit", "lead_gap", "lead_closing", "backend", "condition", "dt")
# Appended after the required keys only when the backend has them (the privileged expert's next action).
OPTIONAL_STATUS_KEYS = ("expert_accel", "expert_steer")


def stamp_of(tick, dt):
    """Sim time of a tick; ticks count from 0 across episodes, so the clock never goes back."""
    nanos = round(tick * dt * 1e9)
    return Time(sec=nanos // 1_000_000_000, nanosec=nanos % 1_000_000_000)


def stamp_key(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def clock_msg(stamp):
    return Clock(clock=stamp)


def image_msg(frame, stamp, frame_id):
    height, width, channels = frame.shape
    msg = Image(height=height, width=width, encoding="rgb8", is_bigendian=0, step=width * channels)
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.data = array.array("B", frame.tobytes())
    return msg


def odometry_msg(state, stamp, child_frame_id):
    msg = Odometry(child_frame_id=child_frame_id)
    msg.header.stamp, msg.header.frame_id = stamp, "map"
    pose = msg.pose.pose
    pose.position.x, pose.position.y = state.x, state.y
    (pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w) = yaw_to_quaternion(state.yaw)
    twist = msg.twist.twist
    twist.linear.x, twist.linear.y, twist.angular.z = state.vx, state.vy, state.yaw_rate
    msg.pose.covariance = _COVARIANCE
    msg.twist.covariance = _COVARIANCE
    return msg


def status_msg(state, stamp, episode, step, backend, condition, dt):
    values = {
        "episode": str(episode), "step": str(step), "reward": repr(state.reward),
        "terminated": str(state.terminated).lower(), "truncated": str(state.truncated).lower(),
        "collision_impulse": repr(state.collision_impulse), "lane_offset": repr(state.lane_offset),
        "heading_error": repr(state.heading_error), "progress": repr(state.progress),
        "speed_limit": repr(state.speed_limit), "lead_gap": repr(state.lead_gap),
        "lead_closing": repr(state.lead_closing),
        "backend": backend, "condition": condition, "dt": repr(dt),
    }
    values.update((k, repr(getattr(state, k))) for k in OPTIONAL_STATUS_KEYS if getattr(state, k) is not None)
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name="sim", message="running", hardware_id=backend,
                              values=[KeyValue(key=k, value=values[k]) for k in STATUS_KEYS + OPTIONAL_STATUS_KEYS
                                      if k in values])
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = stamp
    return msg
