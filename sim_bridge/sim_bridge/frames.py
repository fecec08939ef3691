"""Conversions from highway-env's frame (x along the road, y to the right, heading toward +y) to REP-103.

REP-103: x forward, y left, z up, yaw counter-clockwise. So y and every angle change sign.
"""
import math


def wrap_angle(a):
    """Wraps an angle to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def position_to_ros(x, y):
    return float(x), -float(y)


def angle_to_ros(heading):
    return wrap_angle(-float(heading))


def yaw_to_quaternion(yaw):
    """(x, y, z, w) of a rotation by yaw about +z."""
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)
