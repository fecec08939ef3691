"""highway-env backend: a continuous-action ego on highway-v0 / highway-fast-v0 / merge-v0, top-down camera."""
import math
import os
import tempfile

import numpy as np

from ..frames import angle_to_ros, position_to_ros, wrap_angle
from ..vehicle import VehicleLimits, slip_angle
from . import EGO_MASS_KG, EgoState

# pygame (used by highway-env's renderer) warns on every start without it. Never set SDL_VIDEODRIVER=dummy:
# highway-env then disables drawing and every frame is black.
os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="sim_bridge_xdg_"))

import gymnasium as gym  # noqa: E402
import highway_env  # noqa: E402,F401  (registers the environments)



class HighwayBackend:
    name = "highway-env"

    def __init__(self, config):
        self.config = config
        self.limits = VehicleLimits()
        self.dt = 1.0 / config.policy_hz
        sim_hz = 15 if config.scenario == "highway-v0" else 5
        sim_hz = max(sim_hz, int(math.ceil(config.policy_hz)))
        self.env = gym.make(config.scenario, render_mode="rgb_array", config={
            "action": {"type": "ContinuousAction",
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
        })
        self.action_repeat = max(1, round(sim_hz / config.policy_hz))

    def reset(self, seed):
        self.env.reset(seed=seed)
        self._last_heading = self._vehicle.heading
        return self._state(reward=0.0, terminated=False, truncated=False, last_position=None)

    def step(self, accel, steer):
        """Applies accel [m/s^2] and steering [rad, +left] for one policy period."""
        action = np.array([accel / self.limits.max_accel, -steer / self.limits.max_steer], dtype=np.float32)
        last_position = np.array(self._vehicle.position, dtype=float)
        _, reward, terminated, truncated, _ = self.env.step(np.clip(action, -1.0, 1.0))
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
        return EgoState(
            x=x, y=y, yaw=angle_to_ros(v.heading), speed=float(v.speed),
            vx=float(v.speed * math.cos(beta)), vy=float(-v.speed * math.sin(beta)), yaw_rate=float(yaw_rate),
            reward=reward, terminated=terminated, truncated=truncated and not terminated,
            # No contact impulse in highway-env: a crash counts as stopping the ego from its speed [N s].
            collision_impulse=EGO_MASS_KG * abs(float(v.speed)) if (terminated and v.crashed) else 0.0,
            lane_offset=-float(lateral), heading_error=angle_to_ros(v.heading - lane_heading), progress=progress,
            speed_limit=float(lane.speed_limit),
        )

    def close(self):
        self.env.close()
