"""highway-env backend: a continuous-action ego on any of highway-env's single-car driving environments (highway,
merge, racetrack, roundabout, intersection, exit, two-way, u-turn, lane keeping, ...), top-down camera, and a
privileged IDM/MOBIL expert that proposes each next action from the true state.

Every environment is driven the same way: `[steer, throttle_brake]` continuous control, the camera at the configured
size, the policy rate, and an episode that ends on a crash, on leaving the road, at the environment's own goal
(intersection's exit reached, merge's ramp passed) or at `episode_steps` ticks, whichever the environment itself
checks or not (roundabout, exit, two-way and lane keeping let a car drive on through the grass).
"""
import atexit
import inspect
import math
import os
import shutil
import tempfile
import warnings

import numpy as np

from ..birdseye import Box, Lane, RoadMap, birdseye_camera, map_resolution
from ..frames import angle_to_ros, position_to_ros, wrap_angle
from ..vehicle import VehicleLimits, slip_angle
from . import EGO_MASS_KG, NO_LEADER, EgoState, ScenarioError, radar

# pygame (used by highway-env's renderer) warns on every start without it; the folder goes with the process. Never
# set SDL_VIDEODRIVER=dummy: highway-env then disables drawing and every frame is black.
if "XDG_RUNTIME_DIR" not in os.environ:
    os.environ["XDG_RUNTIME_DIR"] = tempfile.mkdtemp(prefix="sim_bridge_xdg_")
    atexit.register(shutil.rmtree, os.environ["XDG_RUNTIME_DIR"], ignore_errors=True)

import gymnasium as gym  # noqa: E402
import highway_env  # noqa: E402,F401  (registers the environments)
from gymnasium.envs.registration import load_env_creator  # noqa: E402
from highway_env import utils  # noqa: E402
from highway_env.envs.common.action import DiscreteMetaAction  # noqa: E402
from highway_env.road.lane import LineType, StraightLane  # noqa: E402
from highway_env.road.regulation import RegulatedRoad  # noqa: E402
from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle  # noqa: E402

# A lane change the expert planned lives on only while the ego closes on the target lane by this much a tick [m]
# (the expert's own change closes 0.2 m or more in its first tick at highway speeds).
MIN_LANE_CHANGE_CLOSING_M = 0.02
# highway-env's line types as the bird's-eye camera paints them.
MARKINGS = {LineType.STRIPED: "dashed", LineType.CONTINUOUS: "solid", LineType.CONTINUOUS_LINE: "solid"}
# The expert tests its way for crossing traffic as if driving at least this fast [m/s], so that standing at a
# roundabout's entry it still sees whether going would cut in front of a car.
YIELD_PROBE_SPEED = 5.0
# RegulatedRoad.is_conflict_possible's horizon and step [s].
CONFLICT_HORIZON_S, CONFLICT_STEP_S = 3.0, 0.25
CONFLICT_TIMES = np.arange(CONFLICT_STEP_S, CONFLICT_HORIZON_S, CONFLICT_STEP_S)
# Only vehicles this close [m] can cross its way within highway-env's conflict horizon (3 s at 10 m/s, both ways).
YIELD_RANGE_M = 60.0
# Observation and action types of environments the contract cannot drive, and why.
UNDRIVABLE_TYPES = {
    "KinematicsGoal": "its observation is goal-conditioned (a parking spot the contract has no topic for)",
    "MultiAgentObservation": "it drives several cars at once and the contract has one ego",
    "MultiAgentAction": "it drives several cars at once and the contract has one ego",
}
# The discrete meta-action an environment's reward terms see: a continuous ego never takes a discrete lane change.
IDLE = next(i for i, name in DiscreteMetaAction.ACTIONS_ALL.items() if name == "IDLE")


def highway_env_ids():
    """Every environment id highway-env registers with gymnasium."""
    return sorted(k for k, spec in gym.registry.items() if str(spec.entry_point).startswith("highway_env."))


def _environment_class(env_id):
    return load_env_creator(gym.spec(env_id).entry_point)


def _undrivable_reason(env_id):
    """Why a registered environment cannot be driven through the contract, or None."""
    defaults = _environment_class(env_id).default_config()
    for part in ("observation", "action"):
        reason = UNDRIVABLE_TYPES.get(defaults[part].get("type"))
        if reason:
            return reason
    if defaults.get("controlled_vehicles", 1) != 1:
        return UNDRIVABLE_TYPES["MultiAgentAction"]
    return None


def scenario_problem(env_id):
    """Why `env_id` cannot be driven through the contract (one line), or None when it can."""
    ids = highway_env_ids()
    if env_id not in ids:
        drivable = [i for i in ids if _undrivable_reason(i) is None]
        return f"unknown highway-env environment {env_id!r}; drivable: {', '.join(drivable)}"
    reason = _undrivable_reason(env_id)
    return f"{env_id} cannot be driven through the contract: {reason}" if reason else None


def _with_continuous_rewards(cls):
    """`cls` whose reward terms read a continuous-action ego: written for highway-env's discrete meta-actions, some
    test the action for a lane change (roundabout, merge) or read the ego's rung on the target-speed ladder
    (two-way, roundabout), which a plain kinematic vehicle does not have. Here they see IDLE and the rung nearest
    the ego's speed; the reward itself is unchanged otherwise."""

    class Continuous(cls):
        def _rewards(self, action):
            ego = self.vehicle
            if not isinstance(ego, ControlledVehicle):
                ego.speed_index = MDPVehicle.speed_to_index_default(ego.speed)
                ego.target_speeds = MDPVehicle.DEFAULT_TARGET_SPEEDS
                ego.target_lane_index = ego.lane_index
            return super()._rewards(IDLE)

    Continuous.__name__ = Continuous.__qualname__ = cls.__name__
    return Continuous


def road_lanes(road):
    """highway-env's lanes as the bird's-eye camera's, in the ROS frame: centre lines sampled every metre (straight
    lanes at their ends), markings from the line types, the first of which is on the lane's left (highway-env's
    lateral coordinate grows to the right)."""
    lanes = []
    for lane in road.network.lanes_list():
        count = 2 if isinstance(lane, StraightLane) else max(2, int(lane.length) + 1)
        shape = np.array([position_to_ros(*lane.position(s, 0.0)) for s in np.linspace(0.0, lane.length, count)])
        left, right = (MARKINGS.get(line, "") for line in lane.line_types)
        lanes.append(Lane(shape, float(lane.width_at(0.0)), left, right))
    return lanes


def _segments_in_line(network, lane_index, reach_m=YIELD_RANGE_M):
    """The road segments (start, end) that drive the way of a car on `lane_index`: its own, and those its road
    leads into or came from within `reach_m` along the road graph. A car on any of their lanes is beside or in line
    with it, not across its way; car following and lane changes keep clear of those. Tested for crossing, a car in
    the racetrack's other lane, predicted straight on out of a curve, cut across the ego's lane and the expert stopped
    for it. Merging and crossing traffic stays out: its road only meets the ego's at the node ahead."""
    out_of = {start: [(end, lanes[0].length) for end, lanes in ends.items()] for start, ends in network.graph.items()}
    into = {}
    for start, ends in out_of.items():
        for end, length in ends:
            into.setdefault(end, []).append((start, length))

    def links_reached(links, node):
        """The (node, neighbour) links followed from `node` while less than reach_m of road lies behind them."""
        reached, frontier = set(), [(node, 0.0)]
        while frontier:
            node, distance = frontier.pop()
            for neighbour, length in links.get(node, ()):
                if (node, neighbour) not in reached:
                    reached.add((node, neighbour))
                    if distance + length < reach_m:
                        frontier.append((neighbour, distance + length))
        return reached

    start, end = lane_index[:2]
    return {(start, end)} | links_reached(out_of, end) | {(a, b) for b, a in links_reached(into, start)}


def _conflict_possible(vehicle, way, other):
    """RegulatedRoad.is_conflict_possible, and the same test with `other` driving straight on at its velocity:
    highway-env predicts a car along its route only, which misses one that cuts into a roundabout from its entry
    (and fails where a route keeps a lane number from a wider road onto a narrower one). `way` is `vehicle`'s
    predict_trajectory_constant_speed(CONFLICT_TIMES), the same for every `other`."""
    try:
        if RegulatedRoad.is_conflict_possible(vehicle, other):
            return True
    except IndexError:
        pass
    for t, position, heading in zip(CONFLICT_TIMES, *way):
        straight = np.asarray(other.position) + np.asarray(other.velocity) * t
        if np.linalg.norm(straight - position) <= vehicle.LENGTH and utils.rotated_rectangles_intersect(
                (position, 1.5 * vehicle.LENGTH, 0.9 * vehicle.WIDTH, heading),
                (straight, 1.5 * other.LENGTH, 0.9 * other.WIDTH, other.heading)):
            return True
    return False


class HighwayBackend:
    name = "highway-env"

    def __init__(self, config):
        self.config = config
        self.limits = VehicleLimits()
        self.dt = 1.0 / config.policy_hz
        # The bird's-eye cameras by road geometry, and the road the last frame was drawn on with its camera.
        self._birdseye_cameras = {}
        self._birdseye_road = (None, None)
        problem = scenario_problem(config.scenario)
        if problem:
            raise ScenarioError(problem)
        cls = _environment_class(config.scenario)
        defaults = cls.default_config()
        # One simulation step a tick (highway-fast-v0's own choice), but on highway-v0, whose own 15 Hz is what sets
        # it apart from highway-fast-v0; at least the policy's rate.
        sim_hz = max(15 if config.scenario == "highway-v0" else 5, int(math.ceil(config.policy_hz)))
        env_config = {
            # Both controls everywhere: the racetrack's own action steers only, at a fixed speed. A dynamical
            # (bicycle-model) ego stays one where the environment has it (lane keeping).
            "action": {"type": "ContinuousAction", "longitudinal": True, "lateral": True,
                       "dynamical": bool(defaults["action"].get("dynamical", False)),
                       "acceleration_range": (-self.limits.max_accel, self.limits.max_accel),
                       "steering_range": (-self.limits.max_steer, self.limits.max_steer)},
            "observation": {"type": "Kinematics"},
            "simulation_frequency": sim_hz,
            "policy_frequency": config.policy_hz,
            # A tick beyond the limit, which the backend counts itself (not every environment has one).
            "duration": (config.episode_steps + 1) / config.policy_hz,
            "vehicles_density": config.density,
            "vehicles_count": config.vehicles,
            "screen_width": config.image_width,
            "screen_height": config.image_height,
            "scaling": config.pixels_per_metre,
            "offroad_terminal": True,
        }
        if config.scenario.startswith("racetrack"):
            # Connected lanes are what racetrack-v1 adds (hence its deprecation warning is muted): without them
            # IDM drivers, the expert too, miss a car just across one of the short segments' ends and run into it.
            env_config.update({"other_vehicles": config.vehicles, "controlled_vehicles": 1,
                               "terminate_off_road": True, "neighbour_vehicles_connected_lanes": True})
        kwargs = dict(gym.spec(config.scenario).kwargs or {}, config=env_config)
        takes_render_mode = "render_mode" in inspect.signature(cls.__init__).parameters
        if takes_render_mode:
            kwargs["render_mode"] = "rgb_array"
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", ".* is out of date", DeprecationWarning)
            self.env = _with_continuous_rewards(cls)(**kwargs)
        if not takes_render_mode:  # lane keeping's constructor has no render_mode
            self.env.render_mode = "rgb_array"

    def reset(self, seed):
        self.env.reset(seed=seed)
        self.step_count = 0
        self._last_heading = self._vehicle.heading
        self._expert = self._make_expert()
        self._target_lane_distance = None
        return self._state(reward=0.0, terminated=False, truncated=False, last_position=None, goal_reached=False)

    def step(self, accel, steer):
        """Applies accel [m/s^2] and steering [rad, +left] for one policy period."""
        action = np.array([accel / self.limits.max_accel, -steer / self.limits.max_steer], dtype=np.float32)
        last_position = np.array(self._vehicle.position, dtype=float)
        _, reward, ended, _, _ = self.env.step(np.clip(action, -1.0, 1.0))
        self.step_count += 1
        # The shadow is never stepped, so its MOBIL decision timer is advanced here.
        self._expert.timer += self.dt
        ego = self._vehicle
        off_road = not ego.on_road
        terminated = bool(ended) or ego.crashed or off_road
        return self._state(float(reward), terminated, self.step_count >= self.config.episode_steps, last_position,
                           goal_reached=bool(ended) and not (ego.crashed or off_road))

    def camera(self):
        """The top-down ego camera, (height, width, 3) uint8 RGB: highway-env's own (north up), or with
        `birdseye` the bridge's heading-up one."""
        if self.config.birdseye:
            ego, others = self.footprints()
            return self._birdseye_camera().render(ego, others)
        frame = self.env.render()
        expected = (self.config.image_height, self.config.image_width, 3)
        if frame is None or frame.shape != expected:
            raise RuntimeError(f"highway-env rendered {None if frame is None else frame.shape}, expected {expected}")
        return np.ascontiguousarray(frame, dtype=np.uint8)

    def footprints(self):
        """The ego's and every other vehicle's footprint on the road, in the odometry frame (REP-103)."""
        def box(v):
            return Box(*position_to_ros(*v.position), angle_to_ros(v.heading), float(v.LENGTH), float(v.WIDTH))
        ego = self._vehicle
        return box(ego), [box(v) for v in self.env.road.vehicles if v is not ego]

    def _birdseye_camera(self):
        """The heading-up camera over this episode's road: its lanes are read once per road (highway-env builds a
        new one at each reset), and rasterised once per distinct geometry (mostly the same one)."""
        road, camera = self._birdseye_road
        if road is self.env.road:
            return camera
        lanes = road_lanes(self.env.road)
        key = tuple((lane.shape.tobytes(), lane.width, lane.left, lane.right) for lane in lanes)
        if key not in self._birdseye_cameras:
            shapes = np.concatenate([lane.shape for lane in lanes])
            margin = max(lane.width for lane in lanes) + 5.0
            bounds = (tuple(shapes.min(axis=0) - margin), tuple(shapes.max(axis=0) + margin))
            road_map = RoadMap(lanes, [], bounds, *map_resolution(self.config.pixels_per_metre))
            self._birdseye_cameras[key] = birdseye_camera(road_map, self.config)
        self._birdseye_road = (self.env.road, self._birdseye_cameras[key])
        return self._birdseye_cameras[key]

    @property
    def _vehicle(self):
        return self.env.vehicle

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
            # Giving way is IDM toward a standstill, as highway-env's own regulated drivers yield (target speed 0).
            expert.target_speed = 0.0 if self._must_yield() else ego.lane.speed_limit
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

    def _must_yield(self):
        """Whether the expert must give way now: another vehicle's way crosses the shadow's within highway-env's
        conflict test (RegulatedRoad.is_conflict_possible: both at constant speed along their lanes for 3 s), and that
        vehicle will not stop for it, having the priority by highway-env's rule (the higher lane priority, else the
        one ahead) or never yielding at all (only a RegulatedRoad's ControlledVehicles yield, so the roundabout's
        drivers give way to nobody). IDMVehicle itself brakes only for a leader in its own lane, so the shadow cut
        in front of the roundabout's traffic at every entry. Cars on the ego's own road (its lane, and those beside
        or in line with it: `_segments_in_line`) are car following's and MOBIL's, and those behind it on its way are
        theirs to keep clear of."""
        ego, expert = self._vehicle, self._expert
        road = ego.road
        # Its way is predicted along the ego's lane (the shadow's route is the lane it was made on).
        speed, route = expert.speed, expert.route
        expert.speed, expert.route = max(expert.speed, YIELD_PROBE_SPEED), [ego.lane_index]
        way, standing_way = None, None
        in_line = _segments_in_line(road.network, ego.lane_index)
        try:
            for other in road.vehicles:
                if other is expert or other.lane_index[:2] in in_line or \
                        np.linalg.norm(np.asarray(other.position) - ego.position) > YIELD_RANGE_M:
                    continue
                behind = ego.front_distance_to(other) < 0 and abs(wrap_angle(other.heading - ego.heading)) < math.pi / 4
                if behind:
                    continue
                # The shadow's way, predicted once for every vehicle it is tested against.
                way = way or expert.predict_trajectory_constant_speed(CONFLICT_TIMES)
                if not _conflict_possible(expert, way, other):
                    continue
                yields = isinstance(road, RegulatedRoad) and isinstance(other, ControlledVehicle) and \
                    not isinstance(other, MDPVehicle)
                if yields and RegulatedRoad.respect_priorities(expert, other) is not expert:
                    continue
                # Standing where it is would still be in the other's way (it is inside the crossing): it clears it.
                expert.speed = 0.0
                standing_way = standing_way or expert.predict_trajectory_constant_speed(CONFLICT_TIMES)
                in_the_way = _conflict_possible(expert, standing_way, other)
                expert.speed = max(speed, YIELD_PROBE_SPEED)
                if not in_the_way:
                    return True
            return False
        finally:
            expert.speed, expert.route = speed, route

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

    def _state(self, reward, terminated, truncated, last_position, goal_reached):
        v = self._vehicle
        lane = self.env.road.network.get_lane(v.lane_index)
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
            reward=reward, terminated=terminated, truncated=truncated and not terminated, goal_reached=goal_reached,
            # No contact impulse in highway-env: a crash counts as stopping the ego from its speed [N s].
            collision_impulse=EGO_MASS_KG * abs(float(v.speed)) if (terminated and v.crashed) else 0.0,
            lane_offset=-float(lateral), heading_error=angle_to_ros(v.heading - lane_heading), progress=progress,
            speed_limit=float(lane.speed_limit), lead_gap=lead_gap, lead_closing=lead_closing,
            expert_accel=expert_accel, expert_steer=expert_steer,
        )

    def close(self):
        self.env.close()
