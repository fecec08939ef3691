"""A privileged driver for backends whose ego the bridge moves itself (SUMO: the ego is placed with moveToXY, so
SUMO's own car-following never drives it): IDM car following and a lane-centre steering controller.

The constants are highway-env's IDMVehicle and ControlledVehicle ones (vehicle/behavior.py, vehicle/controller.py),
so the experts of both backends drive alike; the IDM is Treiber's form (the dynamic part of the wanted gap is never
negative), with gaps bumper to bumper.
"""
import math

from ..frames import wrap_angle

COMFORT_ACCEL = 3.0  # [m/s^2]
COMFORT_DECEL = 5.0  # [m/s^2]
MIN_GAP = 5.0  # bumper to bumper at standstill [m]
TIME_HEADWAY = 1.5  # [s]
DELTA = 4.0
# A merge gap is accepted when whoever ends up behind can keep clear braking at most SAFE_DECEL [m/s^2] after
# REACTION_S, with MERGE_MIN_GAP [m] left. (MOBIL's test, that IDM's wish stays above -2 m/s^2, refuses every
# gap of a motorway at 2000 vehicles per hour and lane: cars stood at the end of the acceleration lane.)
SAFE_DECEL = 2.0
REACTION_S = 0.5
MERGE_MIN_GAP = 2.0
# On a lane that ends, the expert drives this much slower than the lane it merges into [m/s], so its gaps pass by.
MERGE_SLOWER = 2.0
TAU_LATERAL = 0.6  # [s]
TAU_HEADING = 0.2  # [s]


def acceleration(speed, desired_speed, gap=None, closing=0.0):
    """IDM's acceleration [m/s^2] toward `desired_speed`, behind a leader `gap` metres ahead closing at `closing`
    m/s (ego speed minus the leader's); no leader when `gap` is None."""
    accel = COMFORT_ACCEL * (1.0 - (max(speed, 0.0) / max(desired_speed, 0.1)) ** DELTA)
    if gap is not None:
        dynamic = speed * TIME_HEADWAY + speed * closing / (2.0 * math.sqrt(COMFORT_ACCEL * COMFORT_DECEL))
        accel -= COMFORT_ACCEL * ((MIN_GAP + max(0.0, dynamic)) / max(gap, 0.1)) ** 2
    return accel


def gap_accepted(gap, follower_speed, closing):
    """Whether a follower `gap` metres (bumper to bumper) behind its new leader, closing at `closing` m/s, keeps
    clear of it."""
    return gap >= MERGE_MIN_GAP + follower_speed * REACTION_S + max(0.0, closing) ** 2 / (2.0 * SAFE_DECEL)


def steering(offset, heading_error, speed, limits, curvature=0.0):
    """The steering angle [rad, +left] that brings the car onto a lane's centre line: a lateral-position loop
    (offset +left [m]) feeding a heading loop (heading relative to the lane [rad]), through the kinematic
    bicycle's slip angle. `curvature` [1/m, +left], the lane's just ahead, is fed forward as the yaw rate that
    follows it: a junction's turn is over in a second or two, before the loops alone would catch up with it."""
    speed = max(speed, 0.1)
    heading_command = math.asin(max(-1.0, min(1.0, -offset / TAU_LATERAL / speed)))
    heading_command = max(-math.pi / 4, min(math.pi / 4, heading_command))
    heading_rate = wrap_angle(heading_command - heading_error) / TAU_HEADING + speed * curvature
    slip = math.asin(max(-1.0, min(1.0, limits.length / 2 / speed * heading_rate)))
    steer = math.atan(2.0 * math.tan(slip))
    return max(-limits.max_steer, min(limits.max_steer, steer))
