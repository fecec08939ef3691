import math

import numpy as np
import pytest
from sim_bridge.birdseye import Lane
from sim_bridge.frames import angle_to_ros, position_to_ros, wrap_angle, yaw_to_quaternion
from sim_bridge.vehicle import VehicleLimits, command_to_controls, controls_to_command


@pytest.mark.parametrize("accel", [-5.0, -1.0, 0.0, 2.5, 5.0])
@pytest.mark.parametrize("steer", [-0.7, -0.1, 0.0, 0.05, 0.7])
def test_bridge_inverts_the_nodes_command_mapping(accel, steer):
    speed, dt = 18.0, 0.2
    speed_cmd, yaw_rate = controls_to_command(accel, steer, speed, dt)
    got_accel, got_steer = command_to_controls(speed_cmd, yaw_rate, speed, dt)
    assert got_accel == pytest.approx(accel, abs=1e-9)
    assert got_steer == pytest.approx(steer, abs=1e-9)


def test_commands_beyond_the_limits_are_clipped():
    limits = VehicleLimits()
    accel, steer = command_to_controls(100.0, 50.0, 20.0, 0.2)
    assert accel == limits.max_accel
    assert steer == pytest.approx(limits.max_steer)


def test_non_finite_commands_brake_and_a_standing_car_does_not_steer():
    assert command_to_controls(math.nan, 0.0, 20.0, 0.2) == (-5.0, 0.0)
    assert command_to_controls(10.0, math.inf, 20.0, 0.2) == (-5.0, 0.0)
    assert command_to_controls(1.0, 0.5, 0.0, 0.2)[1] == 0.0


def test_highway_frame_flips_y_and_angles_for_rep103():
    assert position_to_ros(10.0, 4.0) == (10.0, -4.0)
    # highway-env heading +0.3 turns toward +y (right): counter-clockwise yaw -0.3.
    assert angle_to_ros(0.3) == pytest.approx(-0.3)
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)
    x, y, z, w = yaw_to_quaternion(math.pi / 2)
    assert (x, y) == (0.0, 0.0) and z == pytest.approx(math.sqrt(0.5)) and w == pytest.approx(math.sqrt(0.5))


def test_a_point_projects_on_the_nearest_segment_of_a_lane():
    """An L-shaped lane: 10 m east, then 10 m north. Offsets are + to the left of the driving direction."""
    lane = Lane(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]), width=3.0, left="", right="")
    assert lane.project(4.0, 1.0) == pytest.approx((4.0, 1.0, 0.0))
    assert lane.project(11.0, 6.0) == pytest.approx((16.0, -1.0, math.pi / 2))
    assert lane.project(-2.0, 0.0) == pytest.approx((0.0, 2.0, 0.0)), "before the start: its first point"
    assert lane.near(11.0, 6.0, 1.5) and lane.near(-1.0, 0.0, 1.5) and not lane.near(-2.0, 0.0, 1.5)
