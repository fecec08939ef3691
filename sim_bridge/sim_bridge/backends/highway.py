"""highway-env backend: a continuous-action ego on highway-v0 / highway-fast-v0 / merge-v0 / racetrack-v0, top-down
camera, and a privileged IDM/MOBIL expert that proposes each next action from the true state."""
import math
import os
import tempfile
import warnings

import numpy as np

from ..frames import angle_to_ros, position_to_ros, wrap_angle
from ..vehicle import VehicleLimits, slip_angle
from . import EGO_MASS_KG, NO_LEADER, EgoState, radar

# pygame (used by highway-env's renderer) warns on every start without it. Never set SDL_VIDEODRIVER=dummy:
# highway-env then disables drawing and every frame is black.
os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="sim_bridge_xdg_"))

import gymnasium as gym  # noqa: E402
import highway_env  # noqa: E402,F401  (registers the environments)
from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402

# A lane change the expert planned lives on only while the ego closes on the target lane by this much a tick [m]
# (the expert's own change closes 0.2 m or more in its first tick at highway speeds).
MIN_LANE_CHANGE_CLOSING_M = 0.02


class HighwayBackend:
    name = "highway-env"

    def __init__(self, config):
        self.config = config
        self.limits = VehicleLimits()
        self.dt = 1.0 / config.policy_hz
        sim_hz = 15 if config.scenario == "highway-v0" else 5
        sim_hz = max(sim_hz, int(math.ceil(config.policy_hz)))
        env_config = {
            # Both controls everywhere: the racetrack's own action steers only, at a fixed speed.
            "action": {"type": "ContinuousAction", "longitudinal": True, "lateral": True,
                       "acceleration_range": (-self.limits.max_accel, self.limits.max_accel),
                       "steering_range": (-self.limits.max_steer, self.limits.max_steer)},
            "observation": {"type": "Kinematics"},
            "simulation_frequency": sim_hz,
            "policy_frequency": config.policy_hz,
            # Half a tick short of the limit: highway-env sums 1/policy_hz per step and compares with >=, so an
            # exact multiple would end one tick late or early with rounding.
            "duration": (config.episode_steps - 0.5) / config.policy_hz,
            "vehicles_density": config.density,
            "vehicles_count": config.vehicles,
            "screen_width": config.image_width,
            "screen_height": config.image_height,
            "scaling": config.pixels_per_metre,
            "offroad_terminal": True,
        }
        if config.scenario == "racetrack-v0":
            # Connected lanes are what racetrack-v1 adds (hence its deprecation warning is muted): without them
            # IDM drivers, the expert too, miss a car just across one of the short segments' ends and run into it.
            env_config.update({"other_vehicles": config.vehicles, "controlled_vehicles": 1,
                               "terminate_off_road": True, "neighbour_vehicles_connected_lanes": True})
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", ".*racetrack-v0 is out of date", DeprecationWarning)
            self.env = gym.make(config.scenario, render_mode="rgb_array", config=env_config)
        self.action_repeat = max(1, round(sim_hz / config.policy_hz))

    def reset(self, seed):
        self.env.reset(seed=seed)
        self._last_heading = self._vehicle.heading
        self._expert = self._make_expert()
        self._target_lane_distance = None
        return self._state(reward=0.0, terminated=False, truncated=False, last_position=None)

    def step(self, accel, steer):
        """Applies accel [m/s^2] and steering [rad, +left] for one policy period."""
        action = np.array([accel / self.limits.max_accel, -steer / self.limits.max_steer], dtype=np.float32)
        last_position = np.array(self._vehicle.position, dtype=float)
        _, reward, terminated, truncated, _ = self.env.step(np.clip(action, -1.0, 1.0))
        # The shadow is never stepped, so its MOBIL decision timer is advanced here.
        self._expert.timer += self.dt
        return self._state(float(reward), bool(terminated), bool(truncated), last_position)

    def camera(self):
        """The top-down ego camera, (height, width, 3) uint8 RGB."""
        frame = self.env.render()
        expected = (self.config.image_height, self.config.image_width, 3)
        if frame is None or frame.shape != expected:
            raise RuntimeError(f"highway-env rendered {None if frame is None else frame.shape}, expected {expected}")
        return np.ascontiguousarray(frame, dtype=np.uint8)

    @property
    def _vehicle(self):
        return self.env.unwrapped.vehicle

    def _make_expert(self):
        """The episode's shadow of the ego: an IDM/MOBIL driver that is synced to the ego and asked to act, never
        stepped, so its lane-change plan lives on between ticks. IDMVehicle.create_from reads a ControlledVehicle's
        target lane and speed, which the ego (a plain kinematic Vehicle) lacks, so it is built from the same fields;
        it wants to drive at the speed limit (IDM caps its wish at the current lane's)."""
        ego = self._vehicle
        return IDMVehicle(ego.road, np.array(ego.position, dtype=float), heading=ego.heading, speed=ego.speed,
                          target_lane_index=ego.lane_index, target_speed=ego.lane.speed_limit)

    def _expert_action(self):
        """The shadow's decision in the ego's current state: (accel [m/s^2], steer [rad, +left]), within limits."""
        ego, expert = self._vehicle, self._expert
        expert.position = np.array(ego.position, dtype=float)
        expert.heading, expert.speed = ego.heading, ego.speed
        expert.lane_index, expert.lane = ego.lane_index, ego.lane
        self._drop_unfollowed_lane_change()
        # Standing in for the ego among the vehicles, or its car-following would brake for the ego itself.
        vehicles = ego.road.vehicles
        i = vehicles.index(ego)
        vehicles[i] = expert
        try:
            expert.act()
        finally:
            vehicles[i] = ego
        self._target_lane_distance = self._distance_to_target_lane()
        # highway-env's IDM brakes on through zero into reverse; the node's command (a speed setpoint, never below
        # 0) cannot ask for that, so the expert stops instead.
        min_accel = min(self.limits.max_accel, max(-self.limits.max_accel, -ego.speed / self.dt))
        accel = np.clip(expert.action["acceleration"], min_accel, self.limits.max_accel)
        steer = np.clip(-expert.action["steering"], -self.limits.max_steer, self.limits.max_steer)
        return float(accel), float(steer)

    def _distance_to_target_lane(self):
        """How far the ego is from the centre of the lane the expert is changing to [m]; None when it keeps its
        lane."""
        ego, target = self._vehicle, self._expert.target_lane_index
        if target == ego.lane_index:
            return None
        return abs(ego.road.network.get_lane(target).local_coordinates(ego.position)[1])

    def _drop_unfollowed_lane_change(self):
        """Forgets a lane change the ego did not follow in the last tick. MOBIL never reconsiders a change once
        planned, so under another driver (the learned one, whose states DAgger labels with this expert) an ignored
        plan would label every later state with full steering toward that lane and braking for its traffic; the
        expert's own changes close on the target every tick and are kept to the end."""
        before, now = self._target_lane_distance, self._distance_to_target_lane()
        if before is not None and now is not None and now > before - MIN_LANE_CHANGE_CLOSING_M:
            self._expert.target_lane_index = self._vehicle.lane_index

    def _radar(self):
        """(lead_gap, lead_closing) of the vehicle ahead in the ego's lane (connected segments included where the
        scenario links them); the range is a radar's, straight-line, less half of each car's length."""
        ego = self._vehicle
        front, _ = ego.road.neighbour_vehicles(ego, ego.lane_index)
        if front is None:
            return NO_LEADER
        gap = np.linalg.norm(np.asarray(front.position) - np.asarray(ego.position)) - (ego.LENGTH + front.LENGTH) / 2
        return radar(gap, ego.speed, front.speed)

    def _state(self, reward, terminated, truncated, last_position):
        v = self._vehicle
        lane = self.env.unwrapped.road.network.get_lane(v.lane_index)
        longitudinal, lateral = lane.local_coordinates(v.position)
        lane_heading = lane.heading_at(longitudinal)
        progress = 0.0
        if last_position is not None:
            direction = np.array([math.cos(lane_heading), math.sin(lane_heading)])
            progress = float(np.dot(np.asarray(v.position) - last_position, direction))
        beta = slip_angle(float(v.action.get("steering", 0.0))) if hasattr(v, "action") else 0.0
        yaw_rate = -wrap_angle(v.heading - self._last_heading) / self.dt
        self._last_heading = v.heading
        x, y = position_to_ros(*v.position)
        expert_accel, expert_steer = self._expert_action()
        lead_gap, lead_closing = self._radar()
        return EgoState(
            x=x, y=y, yaw=angle_to_ros(v.heading), speed=float(v.speed),
            vx=float(v.speed * math.cos(beta)), vy=float(-v.speed * math.sin(beta)), yaw_rate=float(yaw_rate),
            reward=reward, terminated=terminated, truncated=truncated and not terminated,
            # No contact impulse in highway-env: a crash counts as stopping the ego from its speed [N s].
            collision_impulse=EGO_MASS_KG * abs(float(v.speed)) if (terminated and v.crashed) else 0.0,
            lane_offset=-float(lateral), heading_error=angle_to_ros(v.heading - lane_heading), progress=progress,
            speed_limit=float(lane.speed_limit), lead_gap=lead_gap, lead_closing=lead_closing,
            expert_accel=expert_accel, expert_steer=expert_steer,
        )

    def close(self):
        self.env.close()
