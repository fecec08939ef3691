"""Simulator backends. Each offers reset(seed) -> EgoState, step(accel, steer) -> EgoState, camera() and close()."""
from dataclasses import dataclass

# The ego's mass for collision impulses [kg]: neither simulator reports contact forces.
EGO_MASS_KG = 1500.0
# How far the front radar sees [m]: beyond an IDM driver's wanted gap at motorway speed (5 m + 1.5 s x 36 m/s).
RADAR_RANGE_M = 80.0
# What the radar reports with no vehicle ahead within its range: (lead_gap, lead_closing).
NO_LEADER = (RADAR_RANGE_M, 0.0)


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
    # The current lane's speed limit [m/s].
    speed_limit: float
    # The front radar: gap to the nearest vehicle ahead in the ego's lane, bumper to bumper [m], and how fast it
    # closes (ego speed minus the leader's) [m/s]; RADAR_RANGE_M and 0 when none is within range. The camera sees
    # about 22 m ahead, under a second at motorway speed; a driving stack keeps its distance with a radar.
    lead_gap: float = NO_LEADER[0]
    lead_closing: float = NO_LEADER[1]
    # A privileged expert's decision for the next tick from the true state (None from a backend without one):
    # acceleration [m/s^2] and steering angle [rad, +left], within the vehicle's limits.
    expert_accel: float | None = None
    expert_steer: float | None = None
    # Terminated at the scenario's goal (an exit reached, the end of the ego's route), not by a crash or the road's
    # edge.
    goal_reached: bool = False


def radar(gap, ego_speed, leader_speed):
    """(lead_gap, lead_closing) of a leader `gap` metres ahead, NO_LEADER beyond the radar's range."""
    if gap >= RADAR_RANGE_M:
        return NO_LEADER
    return max(0.0, float(gap)), float(ego_speed - leader_speed)


class ScenarioError(ValueError):
    """The scenario cannot be driven: a network SUMO cannot load or with nowhere to start, an environment the
    contract cannot drive. The message says why, in one line."""


class SpawnError(RuntimeError):
    """The ego cannot be placed with this seed (for example, the traffic is too dense where it may start)."""


def make_backend(config):
    """The backend of a validated config; each is imported only when chosen (highway-env and libsumo are slow)."""
    if config.backend == "highway":
        from .highway import HighwayBackend
        return HighwayBackend(config)
    if config.backend == "sumo":
        from .sumo import SumoBackend
        return SumoBackend(config)
    raise ValueError(f"unknown backend {config.backend!r}")
