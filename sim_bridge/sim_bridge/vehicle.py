"""The command mapping shared with the node: a TwistStamped (speed, yaw rate) <-> a bicycle's accel and steering.

The node turns its normalised action [steer, throttle_brake] into `linear.x = v + throttle_brake * max_accel * dt`
and `angular.z = v sin(beta) / (length / 2)` with `beta = atan(tan(steer * max_steer) / 2)`; the bridge inverts
both with the same constants, so the sim receives exactly the acceleration and steering angle the policy chose.
These are highway-env's kinematic-bicycle constants (vehicle/kinematics.py, envs/common/action.py).
"""
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class VehicleLimits:
    length: float = 5.0
    max_accel: float = 5.0
    max_steer: float = math.pi / 4
    min_speed_for_steering: float = 0.5


def slip_angle(steer):
    """The kinematic bicycle's slip angle at the centre of the car [rad] for a steering angle [rad]."""
    return math.atan(math.tan(steer) / 2)


def command_to_controls(speed_cmd, yaw_rate_cmd, speed, dt, limits=VehicleLimits()):
    """Inverts the node's mapping: returns (acceleration [m/s^2], steering angle [rad], REP-103 +left).

    Non-finite commands give the safe brake (full deceleration, wheels straight).
    """
    if not all(map(math.isfinite, (speed_cmd, yaw_rate_cmd, speed, dt))) or dt <= 0:
        return -limits.max_accel, 0.0
    accel = max(-limits.max_accel, min(limits.max_accel, (speed_cmd - speed) / dt))
    if abs(speed) < limits.min_speed_for_steering:
        return accel, 0.0
    max_sin_beta = math.sin(slip_angle(limits.max_steer))
    sin_beta = max(-max_sin_beta, min(max_sin_beta, yaw_rate_cmd * (limits.length / 2) / speed))
    steer = math.atan(2 * math.tan(math.asin(sin_beta)))
    return accel, steer


def controls_to_command(accel, steer, speed, dt, limits=VehicleLimits()):
    """The node's mapping, mirrored here for tests: (acceleration, steering angle) -> (speed, yaw rate)."""
    return speed + accel * dt, speed * math.sin(slip_angle(steer)) / (limits.length / 2)
