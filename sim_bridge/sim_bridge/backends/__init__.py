"""Simulator backends. Each offers reset(seed) -> EgoState, step(accel, steer) -> EgoState and camera()."""
from dataclasses import dataclass


@dataclass
class EgoState:
    """One tick of the simulator, already in REP-103 (x forward, y left, yaw counter-clockwise)."""
    x: float
    y: float
    yaw: float
    speed: float
    # Body-frame velocity and yaw rate.
    vx: float
    vy: float
    yaw_rate: float
    reward: float
    terminated: bool
    truncated: bool
    collision_impulse: float
    # Signed distance from the lane centre, +left [m]; heading relative to the lane, +counter-clockwise [rad].
    lane_offset: float
    heading_error: float
    # Distance travelled along the lane during the last tick [m].
    progress: float


def make_backend(config):
    if config.backend == "highway":
        from .highway import HighwayBackend
        return HighwayBackend(config)
    raise ValueError(f"unknown backend {config.backend!r}")
