"""SUMO backend through libsumo: background traffic from seeded flows, an ego driven by the node's commands.

The ego is a kinematic bicycle integrated here (the same model and limits as highway-env's, so the node's command
mapping means the same on both backends) and placed in SUMO with moveToXY every simulation step; SUMO's traffic
sees it and reacts to it. Collisions (oriented boxes), off-road (outside every lane), lane-relative pose and
progress are computed here from the lanes' shapes, because SUMO checks collisions only between vehicles on the
same lane and never for a vehicle it does not move itself. For the same reason SUMO's own driver models never
drive the ego: the privileged expert is the bridge's (IDM on the true leader, lane keeping, and leaving a lane that
ends, such as the on-ramp's acceleration lane, for a neighbour that goes on once the gap is safe), and at junctions
SUMO's junction model is its judge: it stops where SUMO's lights and right of way say a car must (`_junction_stops`).

libsumo runs one simulation per process: every backend object drives that same simulation, so only the newest
one is valid.
"""
import math
import shutil
import tempfile
from pathlib import Path

import libsumo
import numpy as np
from libsumo import constants as tc

from ..birdseye import Box, Lane, birdseye_camera, cached_road_map, inside_polygon, map_resolution
from ..frames import wrap_angle
from ..vehicle import VehicleLimits, slip_angle
from . import EGO_MASS_KG, NO_LEADER, RADAR_RANGE_M, EgoState, ScenarioError, SpawnError, idm, radar
from .sumo_networks import (
    EGO_LENGTH_M,
    EGO_MAX_SPEED_M_S,
    EGO_WIDTH_M,
    NETWORKS,
    SIMULATION_OPTIONS,
    SUMO_SEEDS,
    WarmTraffic,
    cache_root,
    check_loads,
    network_file,
    user_network,
    write_routes,
)

EGO = "ego"
# SUMO's step [s] (about: SUMO keeps whole milliseconds); a policy tick runs a whole number of them.
SUMO_STEP_S = 0.1
# The ego is off the road when its centre is this far beyond the border of the nearest lane [m].
OFFROAD_MARGIN_M = 0.5
SPAWN_TRIES = 40
# The ego starts on lanes at least this long [m], at least 10 m from their start and 25 m from their end.
MIN_SPAWN_LANE_M = 40.0
# How far from the ego SUMO looks for a lane to put it on (its default, 100 m, makes moveToXY cost about 1 ms a
# call on a 57-junction network; 20 m, 0.02 ms). Beyond it the ego is placed off the network, as off the road.
MATCH_RADIUS_M = 20.0
# What the bridge reads of the vehicles near the ego each SUMO step.
NEARBY_VARIABLES = (tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_LENGTH, tc.VAR_WIDTH)
# The expert slows for a junction's turn once that takes braking harder than this [m/s^2].
TURN_BRAKING = 0.5
# Destinations tried for the ego's route from its start; the longest route found that the car can drive is driven.
ROUTE_TRIES = 10
# The expert's steering feeds forward the curvature of its way over the next PREVIEW_S seconds (at least
# MIN_PREVIEW_M metres).
PREVIEW_S = 0.5
MIN_PREVIEW_M = 2.0
# Traffic-light states (SUMO's link states) the expert stops at: red and red-yellow; at yellow it stops where it
# still can at its comfortable deceleration.
RED_STATES = "rRu"
YELLOW_STATES = "yY"
# The expert stops this far before a stop line or the start of a conflict area [m] (its front bumper).
STOP_MARGIN_M = 1.0
# A crossing is free when the ego and a foe are never within this time of each other in its conflict area [s]
# (SUMO's junction model's default gap for a minor road, jmTimegapMinor).
CROSSING_GAP_S = 1.0
# A foe that stands this slowly [m/s] before its conflict area is waiting (at a red light, for its own foes), not
# coming; it is given way again once it moves.
WAITING_SPEED = 0.1
# A foe cannot stop before the conflict any more within its braking distance at this deceleration [m/s^2]
# (SUMO's passenger car's decel).
FOE_DECEL = 4.5
# The ego starts at this fraction of its lane's speed limit.
START_SPEED_FRACTION = 0.8


def sumo_angle(yaw):
    """SUMO's heading: degrees clockwise from north; REP-103 yaw: radians counter-clockwise from east."""
    return (90.0 - math.degrees(yaw)) % 360.0


def _yaw(sumo_angle):
    return wrap_angle(math.radians(90.0 - sumo_angle))


def boxes_overlap(a, b):
    """Separating-axis test of two oriented rectangles."""
    corners = []
    for box in (a, b):
        c, s = math.cos(box.yaw), math.sin(box.yaw)
        hl, hw = box.length / 2, box.width / 2
        corners.append(np.array([[box.x + c * dl - s * dw, box.y + s * dl + c * dw]
                                 for dl, dw in ((hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw))]))
    for box in (a, b):
        for axis in ((math.cos(box.yaw), math.sin(box.yaw)), (-math.sin(box.yaw), math.cos(box.yaw))):
            pa, pb = corners[0] @ axis, corners[1] @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def _box_of(front, angle, length, width):
    """A SUMO vehicle's footprint: SUMO's position is the front bumper, its angle clockwise from north."""
    yaw = _yaw(angle)
    return Box(front[0] - length / 2 * math.cos(yaw), front[1] - length / 2 * math.sin(yaw), yaw, length, width)


def _edge_of(lane_id):
    """The edge of a lane id (EDGE_INDEX; a junction's internal lanes are :JUNCTION_..._INDEX)."""
    return lane_id.rsplit("_", 1)[0]


def _travel_time(distance, speed, cruise):
    """Seconds to drive `distance` [m] from `speed`, speeding up at IDM's comfortable acceleration to `cruise`."""
    if distance <= 0.0:
        return 0.0
    a, cruise = idm.COMFORT_ACCEL, max(cruise, speed, 0.1)
    accelerating = (cruise ** 2 - speed ** 2) / (2 * a)
    if distance <= accelerating:
        return (math.sqrt(speed ** 2 + 2 * a * distance) - speed) / a
    return (cruise - speed) / a + (distance - accelerating) / cruise


def _heading(segment):
    """The direction [rad] of a two-point segment of a lane's shape."""
    (x0, y0), (x1, y1) = segment
    return math.atan2(y1 - y0, x1 - x0)


def _allows_cars(lane_id):
    """A lane passenger cars may use (SUMO lists no classes when it allows every one)."""
    allowed = libsumo.lane.getAllowed(lane_id)
    return (not allowed or "passenger" in allowed) and "passenger" not in libsumo.lane.getDisallowed(lane_id)


class SumoBackend:
    name = "sumo"
    # libsumo runs one simulation per process: the backend whose network it holds (tests keep several backends).
    _loaded_by = None

    def __init__(self, config):
        self.config = config
        self.limits = VehicleLimits()
        self.dt = 1.0 / config.policy_hz
        self.substeps = max(1, round(self.dt / SUMO_STEP_S))
        self.step_length = self.dt / self.substeps
        if config.net or config.sumocfg:
            # A user's files: SUMO's own verdict on them first, in one line, before libsumo prints its own.
            self.network = user_network(config)
            self._files = ["-n", config.net] if config.net else ["-c", config.sumocfg]
            check_loads(self._files)
        else:
            self.network = NETWORKS[config.scenario]
            self._files = ["-n", str(network_file(config.scenario))]
        self.workdir = Path(tempfile.mkdtemp(prefix="sim_bridge_sumo_"))
        self.traffic = None
        try:
            self._load(self._files)
            # The ego integrates with SUMO's own (millisecond-rounded) step, so both move by the same time.
            self.step_length = libsumo.simulation.getDeltaT()
            if config.net:
                duration = self.network.warmup_s + config.episode_steps * self.dt + 60.0
                self.traffic = WarmTraffic(config.net, self.workdir, config.density, duration, self.network.warmup_s,
                                           self.step_length)
            self._read_geometry()
        except ScenarioError:
            self.close()
            raise
        self.camera_ = birdseye_camera(self.road_map, config)
        # Beyond what the camera shows and the ego can touch (12 m between centres), whatever the zoom.
        self.nearby_m = max(self.camera_.radius + 10.0, 12.0)

    def _load(self, args):
        args = [*args, "--step-length", repr(self.step_length), *SIMULATION_OPTIONS]
        if libsumo.simulation.isLoaded():
            libsumo.load(args)
        else:
            libsumo.start(["sumo", *args])
        SumoBackend._loaded_by = self

    def _read_geometry(self):
        """Lanes (shape, width, markings), junction areas and spawn places, read once from the network."""
        self.lanes, self.edge_lanes = {}, {}
        for lane_id in libsumo.lane.getIDList():
            edge = libsumo.lane.getEdgeID(lane_id)
            index, count = int(lane_id.rsplit("_", 1)[1]), libsumo.edge.getLaneNumber(edge)
            internal = lane_id.startswith(":")
            self.lanes[lane_id] = Lane(
                shape=np.array(libsumo.lane.getShape(lane_id), float), width=libsumo.lane.getWidth(lane_id),
                left="" if internal else ("solid" if index == count - 1 else "dashed"),
                right="" if internal or index > 0 else "solid")
            self.edge_lanes.setdefault(edge, []).append(lane_id)
        shapes = [libsumo.junction.getShape(j) for j in libsumo.junction.getIDList() if not j.startswith(":")]
        self.junctions = [np.array(shape, float) for shape in shapes if len(shape) >= 3]
        (x0, y0), (x1, y1) = libsumo.simulation.getNetBoundary()
        margin = 40.0
        self.road_map = cached_road_map(cache_root() / "road-maps", list(self.lanes.values()), self.junctions,
                                        ((x0 - margin, y0 - margin), (x1 + margin, y1 + margin)),
                                        *map_resolution(self.config.pixels_per_metre))
        # Fringe nodes (one road in, one out): where grid traffic enters and leaves.
        self.fringe = []
        for j in libsumo.junction.getIDList():
            incoming, outgoing = libsumo.junction.getIncomingEdges(j), libsumo.junction.getOutgoingEdges(j)
            if len(incoming) == 1 and len(outgoing) == 1 and not j.startswith(":"):
                self.fringe.append((outgoing[0], incoming[0]))
        fringe_edges = {e for pair in self.fringe for e in pair}
        drivable = [lane for lane in self.lanes if not lane.startswith(":") and _allows_cars(lane)
                    and libsumo.lane.getLength(lane) >= MIN_SPAWN_LANE_M]
        # Where the ego may go: every edge a passenger car may drive on.
        self.destinations = sorted({libsumo.lane.getEdgeID(lane) for lane in drivable})
        self._turns = {}  # (edge, next edge) -> _drivable_turn's answer
        if self.network.spawn_edges:
            self.spawn_lanes = [(f"{edge}_{i}", span) for edge, first, last, span in self.network.spawn_edges
                                for i in range(first, last + 1)]
        else:
            # Anywhere drivable, away from the network's fringe (where traffic enters) if that leaves any lane.
            inner = [lane for lane in drivable if libsumo.lane.getEdgeID(lane) not in fringe_edges] or drivable
            self.spawn_lanes = [(lane, (10.0, libsumo.lane.getLength(lane) - 25.0)) for lane in sorted(inner)]
        if not self.spawn_lanes:
            raise ScenarioError(f"{self.config.scenario} has no lane where the ego can start: none allows passenger "
                               f"cars and is at least {MIN_SPAWN_LANE_M:.0f} m long")

    def reset(self, seed):
        # Its own stream: the conditions draw from [seed, step] keys, which numpy would pad to the same as [seed].
        rng = np.random.default_rng([seed, 0, 2])
        warm = self.traffic.state_for(seed) if self.traffic is not None else None
        if warm is not None:
            if SumoBackend._loaded_by is not self or not libsumo.simulation.isLoaded():
                self._load(self._files)
            libsumo.simulation.loadState(str(warm))
        else:
            traffic = []
            if not (self.config.sumocfg or self.config.net):  # a SUMO config brings its own routes
                routes = self.workdir / "routes.xml"
                write_routes(self.config.scenario, routes, self.config.density, self.fringe, rng)
                traffic = ["-r", str(routes)]
            self._load([*self._files, *traffic, "--seed", str(seed % SUMO_SEEDS)])
            for _ in range(round(self.network.warmup_s / self.step_length)):
                libsumo.simulationStep()
        self._add_ego_type()
        lane_id, along, route = self._free_spawn_place(seed, rng)
        shape = self.lanes[lane_id].shape
        x, y, yaw = self._point_on(shape, along)
        self.speed = START_SPEED_FRACTION * libsumo.lane.getMaxSpeed(lane_id)
        self.x, self.y, self.yaw, self.steer = x, y, yaw, 0.0
        self._expert_target = None
        self.route, self.route_index, self._route_lanes, self._rng = route, 0, {}, rng
        libsumo.route.add(f"ego_{seed}", route)
        libsumo.vehicle.add(EGO, f"ego_{seed}", typeID="ego", departLane=lane_id.rsplit("_", 1)[1],
                            departPos=str(along), departSpeed=str(self.speed))
        libsumo.vehicle.setSpeedMode(EGO, 0)
        libsumo.vehicle.setLaneChangeMode(EGO, 0)
        self._place_ego()
        libsumo.simulationStep()
        libsumo.vehicle.subscribeContext(EGO, tc.CMD_GET_VEHICLE_VARIABLE, self.nearby_m, NEARBY_VARIABLES)
        self.step_count = 0
        return self._state(progress=0.0, impulse=0.0)

    @staticmethod
    def _add_ego_type():
        """The ego's vType where the traffic did not define it (a user's routes, randomTrips' trips)."""
        if "ego" in libsumo.vehicletype.getIDList():
            return
        libsumo.vehicletype.copy("DEFAULT_VEHTYPE", "ego")
        libsumo.vehicletype.setVehicleClass("ego", "passenger")
        libsumo.vehicletype.setLength("ego", EGO_LENGTH_M)
        libsumo.vehicletype.setWidth("ego", EGO_WIDTH_M)
        libsumo.vehicletype.setMaxSpeed("ego", EGO_MAX_SPEED_M_S)
        libsumo.vehicletype.setColor("ego", (0, 255, 0, 255))

    def _free_spawn_place(self, seed, rng):
        """(lane, distance along it, route) of a start clear of the traffic; the route is `_plan_route`'s."""
        others = self._all_boxes()
        for _ in range(SPAWN_TRIES):
            lane_id, (lo, hi) = self.spawn_lanes[rng.integers(len(self.spawn_lanes))]
            along = float(rng.uniform(lo, hi))
            x, y, _ = self._point_on(self.lanes[lane_id].shape, along)
            if all(math.hypot(b.x - x, b.y - y) > self.config.spawn_clearance_m for b in others):
                return lane_id, along, self._plan_route(libsumo.lane.getEdgeID(lane_id), rng)
        raise SpawnError(
            f"seed {seed}: no free place for the ego on {self.config.scenario} after {SPAWN_TRIES} tries "
            f"with {self.config.spawn_clearance_m} m clearance (traffic density {self.config.density}, {len(others)} "
            f"vehicles); use another seed, a lower density or a smaller spawn_clearance_m")

    def _plan_route(self, start_edge, rng):
        """The longest of the routes SUMO plans from `start_edge` to a few random destinations that takes no junction
        turn tighter than the car can steer (`_drivable_turn`); where every one does, the longest one cut before its
        first such turn (the start edge alone where none is reachable). A generated network's junctions may join
        roads at a sharp angle by a lane a couple of metres long that no 5 m car follows, and SUMO's router
        knows nothing of a car's turning circle."""
        best = [start_edge], 0.0
        for goal in rng.choice(self.destinations, size=min(ROUTE_TRIES, len(self.destinations)), replace=False):
            if goal == start_edge:
                continue
            found = libsumo.simulation.findRoute(start_edge, str(goal), vType="ego")
            edges = list(found.edges)
            for i in range(len(edges) - 1):
                if not self._drivable_turn(edges[i], edges[i + 1]):
                    edges = edges[:i + 1]
                    break
            length = sum(libsumo.lane.getLength(f"{edge}_0") for edge in edges)
            if len(edges) > 1 and length > best[1]:
                best = edges, length
        return best[0]

    def _drivable_turn(self, edge, next_edge):
        """Whether some lane of `edge` reaches `next_edge` through junction lanes that each curve no tighter (the
        heading change from the lane before to the lane after, over their length) than the car can steer; the
        first and the last may take half a car's length of the roads beside them, as a driver cuts a corner."""
        key = edge, next_edge
        if key not in self._turns:
            # The kinematic bicycle's tightest curvature, sin(beta) / (length / 2).
            tightest = math.sin(slip_angle(self.limits.max_steer)) / (self.limits.length / 2)
            self._turns[key] = False
            for lane in self.edge_lanes.get(edge, ()):
                for link in libsumo.lane.getLinks(lane):
                    if _edge_of(link[0]) != next_edge:
                        continue
                    way = [lane, *self._junction_chain(link[4]), link[0]]
                    cut = self.limits.length / 2
                    if all(abs(wrap_angle(_heading(self.lanes[after].shape[:2]) -
                                          _heading(self.lanes[before].shape[-2:])))
                           <= tightest * (libsumo.lane.getLength(piece) + cut * ((i == 0) + (i == len(way) - 3)))
                           for i, (before, piece, after) in enumerate(zip(way, way[1:], way[2:]))):
                        self._turns[key] = True
        return self._turns[key]

    @staticmethod
    def _junction_chain(internal):
        """The internal lanes from `internal` on, in order (a junction may chain several); empty for ''."""
        chain = []
        while internal.startswith(":") and internal not in chain:
            chain.append(internal)
            following = [nxt[4] or nxt[0] for nxt in libsumo.lane.getLinks(internal)]
            internal = next((n for n in following if n.startswith(":")), "")
        return chain

    @staticmethod
    def _point_on(shape, along):
        """(x, y, heading) at distance `along` on a lane's centre line."""
        d = np.diff(shape, axis=0)
        lengths = np.hypot(d[:, 0], d[:, 1])
        i = int(min(np.searchsorted(np.cumsum(lengths), along), len(lengths) - 1))
        t = (along - lengths[:i].sum()) / max(lengths[i], 1e-9)
        x, y = shape[i] + t * d[i]
        return float(x), float(y), float(math.atan2(d[i, 1], d[i, 0]))

    def _place_ego(self):
        """moveToXY takes the front bumper; our state is the centre of the car."""
        half = self.limits.length / 2
        libsumo.vehicle.moveToXY(EGO, "", -1, self.x + half * math.cos(self.yaw), self.y + half * math.sin(self.yaw),
                                 sumo_angle(self.yaw), 2, MATCH_RADIUS_M)

    def step(self, accel, steer):
        """Applies accel [m/s^2] and steering [rad, +left] for one policy period (several SUMO steps)."""
        accel = max(-self.limits.max_accel, min(self.limits.max_accel, float(accel)))
        self.steer = max(-self.limits.max_steer, min(self.limits.max_steer, float(steer)))
        lane_heading = self.lane_heading  # of the lane at the tick's start, found by the last _state
        start = (self.x, self.y)
        impulse = 0.0
        beta = slip_angle(self.steer)
        for _ in range(self.substeps):
            h = self.step_length
            self.x += self.speed * math.cos(self.yaw + beta) * h
            self.y += self.speed * math.sin(self.yaw + beta) * h
            self.yaw = wrap_angle(self.yaw + self.speed * math.sin(beta) / (self.limits.length / 2) * h)
            self.speed = max(0.0, min(EGO_MAX_SPEED_M_S, self.speed + accel * h))
            self._place_ego()
            libsumo.simulationStep()
            impulse = self._collision_impulse()
            if impulse > 0:
                break
        self.step_count += 1
        progress = (self.x - start[0]) * math.cos(lane_heading) + (self.y - start[1]) * math.sin(lane_heading)
        return self._state(progress=progress, impulse=impulse)

    def _all_boxes(self):
        """Every other vehicle's footprint, before the ego is on the road (where it may start)."""
        return [_box_of(libsumo.vehicle.getPosition(vid), libsumo.vehicle.getAngle(vid), libsumo.vehicle.getLength(vid),
                        libsumo.vehicle.getWidth(vid)) for vid in libsumo.vehicle.getIDList() if vid != EGO]

    def _nearby(self):
        """(footprint, speed) of each other vehicle within `nearby_m` of the ego, in id order: SUMO's context
        subscription finds them, so a step costs the same on a network of any size."""
        found = libsumo.vehicle.getContextSubscriptionResults(EGO)
        return [(_box_of(v[tc.VAR_POSITION], v[tc.VAR_ANGLE], v[tc.VAR_LENGTH], v[tc.VAR_WIDTH]), v[tc.VAR_SPEED])
                for vid, v in sorted(found.items()) if vid != EGO]

    def footprints(self):
        """The ego's footprint and those of the vehicles within `nearby_m` of it (SUMO's context subscription)."""
        return self._ego_box(), [box for box, _ in self._nearby()]

    def _ego_box(self):
        return Box(self.x, self.y, self.yaw, self.limits.length, EGO_WIDTH_M)

    def _collision_impulse(self):
        """Momentum change [N s] of stopping the ego relative to the first vehicle it overlaps; 0 without contact."""
        ego = self._ego_box()
        for other, v in self._nearby():
            if math.hypot(other.x - ego.x, other.y - ego.y) < 12.0 and boxes_overlap(ego, other):
                dvx = self.speed * math.cos(self.yaw) - v * math.cos(other.yaw)
                dvy = self.speed * math.sin(self.yaw) - v * math.sin(other.yaw)
                # A touch at equal speeds still ends the episode: at least 1 m/s of impact.
                return EGO_MASS_KG * max(1.0, math.hypot(dvx, dvy))
        return 0.0

    def _lane_frame(self):
        """(lane id, distance along it, signed offset from its centre +left, its heading, its width) of the lane the
        ego drives on: the nearest lane of its route (the route's current edge, the next one and the junction lanes
        between them) while the ego is on one, so the frame follows the route through junctions; else the nearest
        lane of the network (convertRoad finds one however far the ego is from the road)."""
        best = None
        for lane_id in self._lanes_ahead():
            lane, reach = self.lanes[lane_id], self.lanes[lane_id].width / 2 + OFFROAD_MARGIN_M
            if not lane.near(self.x, self.y, reach):
                continue
            along, offset, heading = lane.project(self.x, self.y)
            if abs(offset) <= reach and (best is None or abs(offset) < abs(best[2])):
                best = lane_id, along, offset, heading, lane.width
        if best is not None:
            if self.route_index + 1 < len(self.route) and _edge_of(best[0]) == self.route[self.route_index + 1]:
                self.route_index += 1
            return best
        edge, _, index = libsumo.simulation.convertRoad(self.x, self.y, False, "passenger")
        lane_id = f"{edge}_{index}"
        lane = self.lanes[lane_id]
        along, offset, heading = lane.project(self.x, self.y)
        if not edge.startswith(":") and abs(offset) <= lane.width / 2 + OFFROAD_MARGIN_M:
            # On a road off its route (a turn missed): a navigator plans again from here.
            self.route, self.route_index, self._route_lanes = self._plan_route(edge, self._rng), 0, {}
            # SUMO's view of the ego's way ahead (its leader, lights and junction foes) follows the new route.
            if libsumo.vehicle.getRoadID(EGO) == edge:
                libsumo.vehicle.setRoute(EGO, self.route)
        return lane_id, along, offset, heading, lane.width

    def _lanes_ahead(self):
        """The lanes of the route's current edge and the next one, and the junction lanes that join them."""
        i = self.route_index
        if i not in self._route_lanes:
            lanes = list(self.edge_lanes.get(self.route[i], ()))
            if i + 1 < len(self.route):
                lanes += self._junction_lanes(self.route[i], self.route[i + 1])
                lanes += self.edge_lanes.get(self.route[i + 1], [])
            self._route_lanes[i] = lanes
        return self._route_lanes[i]

    def _junction_lanes(self, edge, next_edge):
        """The internal lanes by which the lanes of `edge` reach `next_edge` (a junction may chain several)."""
        found = []
        for lane in self.edge_lanes.get(edge, ()):
            for link in libsumo.lane.getLinks(lane):
                if _edge_of(link[0]) == next_edge:
                    found += [internal for internal in self._junction_chain(link[4]) if internal not in found]
        return found

    def _at_route_end(self, lane_id, along):
        """On the route's last edge, within a car's length of its end."""
        return (self.route_index == len(self.route) - 1 and _edge_of(lane_id) == self.route[-1]
                and along >= libsumo.lane.getLength(lane_id) - self.limits.length)

    def _on_road(self, offset, width):
        """On the nearest lane (with the margin) or inside a junction's area, which the lanes do not all cover."""
        if abs(offset) <= width / 2 + OFFROAD_MARGIN_M:
            return True
        return any(inside_polygon(j, self.x, self.y) for j in self.junctions)

    def _state(self, progress, impulse):
        lane_id, along, offset, lane_heading, width = self._lane_frame()
        self.lane_heading = lane_heading
        goal_reached = impulse == 0 and self._at_route_end(lane_id, along)
        terminated = impulse > 0 or goal_reached or not self._on_road(offset, width)
        beta = slip_angle(self.steer)
        lead_gap, lead_closing = self._radar()
        expert_accel, expert_steer = self._expert_action(lane_id, (lead_gap, lead_closing))
        return EgoState(
            x=self.x, y=self.y, yaw=self.yaw, speed=self.speed,
            vx=self.speed * math.cos(beta), vy=self.speed * math.sin(beta),
            yaw_rate=self.speed * math.sin(beta) / (self.limits.length / 2),
            reward=0.0, terminated=terminated,
            truncated=not terminated and self.step_count >= self.config.episode_steps,
            collision_impulse=impulse,
            lane_offset=float(offset), heading_error=wrap_angle(self.yaw - lane_heading), progress=float(progress),
            speed_limit=libsumo.lane.getMaxSpeed(lane_id), lead_gap=lead_gap, lead_closing=lead_closing,
            expert_accel=expert_accel, expert_steer=expert_steer, goal_reached=goal_reached)

    def _radar(self):
        """(lead_gap, lead_closing) from SUMO's leader along the ego's route (its gap is bumper to bumper; SUMO
        adds the ego's minGap, which is taken back out). No leader: SUMO answers None or an empty id."""
        leader = libsumo.vehicle.getLeader(EGO, RADAR_RANGE_M)
        if not leader or not leader[0]:
            return NO_LEADER
        gap = leader[1] + libsumo.vehicle.getMinGap(EGO)
        return radar(gap, self.speed, libsumo.vehicle.getSpeed(leader[0]))

    def _expert_action(self, lane_id, lead):
        """The privileged expert's decision in the ego's current state: (accel [m/s^2], steer [rad, +left]).

        It keeps its lane behind the radar's leader. On a lane with no continuation (an acceleration lane) it
        drives a little slower than the neighbour that goes on, so that its gaps pass by, moves over as soon as one
        is safe for it and its new follower, and until then brakes for the lane's end as for a stopped car once
        that is within 1.5 times its comfortable stopping distance."""
        lane_id = self._choose_expert_lane(lane_id)
        along, offset, lane_heading = self.lanes[lane_id].project(self.x, self.y)
        desired = libsumo.lane.getMaxSpeed(lane_id)
        leaders = [lead] if lead != NO_LEADER else []
        if self._expert_target is not None:
            leaders += [(gap, closing) for gap, closing, _ in self._neighbours(self._expert_target, leaders=True)]
        elif self._leaves_by_changing(lane_id):
            flow = [speed for lane in self._lanes_going_on(lane_id) for speed in self._neighbour_speeds(lane)]
            desired = min([desired] + [speed - idm.MERGE_SLOWER for speed in flow])
            end = libsumo.lane.getLength(lane_id) - along - self.limits.length / 2
            if end < idm.MIN_GAP + 1.5 * self.speed ** 2 / (2 * idm.COMFORT_DECEL):
                leaders.append((end, self.speed))
        # A place to stop at is a standing leader IDM keeps its standstill gap to, that far beyond it.
        leaders += [(stop + idm.MIN_GAP, self.speed) for stop in self._junction_stops()]
        accel = min([idm.acceleration(self.speed, desired)] +
                    [idm.acceleration(self.speed, desired, gap, closing) for gap, closing in leaders])
        turn = self._turn_ahead(lane_id, along)
        if turn is not None and self.speed > turn[1]:
            # Down to the junction lane's speed (SUMO lowers it for the turn's radius) by the time it is reached,
            # once that takes more than a gentle braking.
            needed = (turn[1] ** 2 - self.speed ** 2) / (2.0 * max(turn[0], 1.0))
            if needed < -TURN_BRAKING:
                accel = min(accel, needed)
        # The node's command (a speed setpoint, never below 0) cannot reverse, so the expert stops instead.
        min_accel = min(self.limits.max_accel, max(-self.limits.max_accel, -self.speed / self.dt))
        accel = max(min_accel, min(self.limits.max_accel, float(accel)))
        preview = max(MIN_PREVIEW_M, self.speed * PREVIEW_S)
        curvature = wrap_angle(self._heading_ahead(lane_id, along + preview) - lane_heading) / preview
        return accel, idm.steering(offset, wrap_angle(self.yaw - lane_heading), self.speed, self.limits, curvature)

    def _heading_ahead(self, lane_id, along):
        """The heading [rad] of the ego's way at `along` metres from the start of `lane_id`, on past its end along
        the junction lanes by which the route goes on and the lane they lead to."""
        if lane_id.startswith(":"):
            way = self._junction_chain(lane_id)
        else:
            i = self.route_index
            link = next((link for link in libsumo.lane.getLinks(lane_id)
                         if i + 1 < len(self.route) and _edge_of(link[0]) == self.route[i + 1]), None)
            way = [lane_id, *self._junction_chain(link[4] if link else "")]
        way += [nxt[0] for nxt in libsumo.lane.getLinks(way[-1])[:1]] if way[-1].startswith(":") else []
        for lane in way:
            shape = self.lanes[lane].shape
            length = float(np.hypot(*np.diff(shape, axis=0).T).sum())
            if along <= length or lane is way[-1]:
                return self._point_on(shape, min(along, length))[2]
            along -= length

    def _junction_stops(self):
        """Where the expert stops for the next junction [m ahead of its front bumper], as SUMO's junction model
        has it: at the stop line of a red light (of a yellow one while it can still stop comfortably), and for each
        foe that SUMO says is approaching a crossing of the ego's way through the junction (getJunctionFoes) and
        would be in the conflict area within CROSSING_GAP_S of the ego, when the ego must give way to it by the
        junction's right of way (SUMO's response matrix: priority roads, right before left, a turn's oncoming
        traffic), or when the foe will be there anyway (it is inside, or too close to stop). It stops at the stop
        line, or inside the junction before the conflict area; nowhere once it cannot stop there any more, since
        standing in a foe's way is worse than clearing it. SUMO's own drivers yield to the ego as to any car: it is
        on its lanes, and they see its approach."""
        stops = []
        braking = self.speed ** 2 / (2 * self.limits.max_accel)
        for _, _, dist, state in libsumo.vehicle.getNextTLS(EGO)[:1]:
            if state in RED_STATES or (state in YELLOW_STATES and dist > self.speed ** 2 / (2 * idm.COMFORT_DECEL)):
                stops.append(dist - STOP_MARGIN_M)
        lane = libsumo.vehicle.getLaneID(EGO)
        if not lane:
            return stops
        if lane.startswith(":"):
            junction, line = lane[1:].rsplit("_", 2)[0], None
        else:
            junction = libsumo.edge.getToJunction(libsumo.lane.getEdgeID(lane))
            line = libsumo.lane.getLength(lane) - libsumo.vehicle.getLanePosition(EGO) - STOP_MARGIN_M
        cruise = libsumo.lane.getMaxSpeed(lane)
        for foe, ego_in, foe_in, ego_out, foe_out, ego_lane, _, ego_yields, foe_yields in \
                libsumo.vehicle.getJunctionFoes(EGO, RADAR_RANGE_M):
            if foe == EGO or not ego_lane.startswith(f":{junction}_"):
                continue
            speed, length = libsumo.vehicle.getSpeed(foe), libsumo.vehicle.getLength(foe)
            inside = foe_in <= 0.0 < foe_out + length
            if not inside and (foe_in <= 0.0 or speed < WAITING_SPEED or self._stops_at_red(foe, foe_in)):
                continue
            committed = inside or foe_in < speed ** 2 / (2 * FOE_DECEL) + STOP_MARGIN_M
            if foe_yields and not ego_yields and not committed:
                continue
            foe_from = 0.0 if inside else foe_in / speed
            foe_until = (foe_out + length) / max(speed, WAITING_SPEED)
            ego_from = _travel_time(ego_in, self.speed, cruise)
            ego_until = _travel_time(ego_out + self.limits.length, self.speed, cruise)
            if ego_from < foe_until + CROSSING_GAP_S and foe_from < ego_until + CROSSING_GAP_S:
                stop = next((d for d in (line, ego_in - STOP_MARGIN_M) if d is not None and d >= braking), None)
                if stop is not None:
                    stops.append(stop)
        return stops

    @staticmethod
    def _stops_at_red(vehicle, distance):
        """Whether `vehicle`, `distance` metres before a conflict area, faces a red light before it."""
        return any(state in RED_STATES and dist <= distance for _, _, dist, state in
                   libsumo.vehicle.getNextTLS(vehicle)[:1])

    def _turn_ahead(self, lane_id, along):
        """(distance [m], speed limit [m/s]) of the junction lane by which `lane_id` joins the route's next edge;
        None on a junction lane, off the route or at its end."""
        i = self.route_index
        if lane_id.startswith(":") or i + 1 >= len(self.route) or _edge_of(lane_id) != self.route[i]:
            return None
        for link in libsumo.lane.getLinks(lane_id):
            if _edge_of(link[0]) == self.route[i + 1] and link[4]:
                return libsumo.lane.getLength(lane_id) - along, libsumo.lane.getMaxSpeed(link[4])
        return None

    def _choose_expert_lane(self, lane_id):
        """The lane the expert steers for: the nearest, or the neighbour it is changing to until it is there."""
        if self._expert_target == lane_id:
            self._expert_target = None
        if self._expert_target is not None:
            return self._expert_target
        for neighbour in self._lanes_going_on(lane_id) if self._leaves_by_changing(lane_id) else ():
            if self._safe_to_enter(neighbour):
                self._expert_target = neighbour
                return neighbour
        return lane_id

    def _goes_on(self, lane_id):
        """Whether the ego can drive on from `lane_id`: it links to the route's next edge (to any lane beyond it
        off the route or on its last edge)."""
        links = libsumo.lane.getLinks(lane_id)
        i = self.route_index
        if _edge_of(lane_id) != self.route[i] or i + 1 >= len(self.route):
            return bool(links)
        return any(_edge_of(link[0]) == self.route[i + 1] for link in links)

    def _lanes_going_on(self, lane_id):
        """The neighbours of `lane_id` on its edge from which the ego can drive on."""
        edge, index = lane_id.rsplit("_", 1)
        return [f"{edge}_{i}" for i in (int(index) + 1, int(index) - 1)
                if f"{edge}_{i}" in self.lanes and self._goes_on(f"{edge}_{i}")]

    def _leaves_by_changing(self, lane_id):
        """A lane the ego cannot drive on from (an acceleration lane that ends, a lane that turns away from the
        route) beside one it can (the network's last lanes end nowhere)."""
        if lane_id.startswith(":") or self._goes_on(lane_id):
            return False
        return bool(self._lanes_going_on(lane_id))

    def _neighbours(self, lane_id, leaders):
        """The leader (or the follower) on `lane_id`, a neighbour of the ego's lane in SUMO: [(gap bumper to bumper
        [m], closing speed [m/s], the follower's speed)], where closing is the follower's speed less its leader's.
        Empty when SUMO has the ego on `lane_id` already (the radar sees that leader)."""
        edge, index = lane_id.rsplit("_", 1)
        # Off every lane (SUMO answers ""), the ego has no neighbours.
        ego_edge, _, ego_index = libsumo.vehicle.getLaneID(EGO).rpartition("_")
        if ego_edge != edge or ego_index == index:
            return []
        found = []
        # getNeighbors' mode: bit 0 right (else left), bit 1 leaders (else followers); gaps are less the follower's
        # minGap.
        for vid, dist in libsumo.vehicle.getNeighbors(EGO, int(int(index) < int(ego_index)) | (2 if leaders else 0)):
            other = libsumo.vehicle.getSpeed(vid)
            if leaders:
                found.append((dist + libsumo.vehicle.getMinGap(EGO), self.speed - other, self.speed))
            else:
                found.append((dist + libsumo.vehicle.getMinGap(vid), other - self.speed, other))
        return found

    def _neighbour_speeds(self, lane_id):
        """The speeds of the leader and the follower beside the ego on `lane_id`."""
        return [self.speed - closing for _, closing, _ in self._neighbours(lane_id, leaders=True)] + \
            [speed for _, _, speed in self._neighbours(lane_id, leaders=False)]

    def _safe_to_enter(self, lane_id):
        return all(idm.gap_accepted(gap, speed, closing)
                   for leaders in (True, False) for gap, closing, speed in self._neighbours(lane_id, leaders))

    def camera(self):
        """The bird's-eye ego camera, (height, width, 3) uint8 RGB."""
        return self.camera_.render(self._ego_box(), [box for box, _ in self._nearby()])

    def close(self):
        if self.traffic is not None:
            self.traffic.close()
        if libsumo.simulation.isLoaded():
            libsumo.close()
        SumoBackend._loaded_by = None
        shutil.rmtree(self.workdir, ignore_errors=True)
