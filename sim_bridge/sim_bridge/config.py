"""The bridge's configuration, validated up front so a bad value fails with one clear line."""
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

from .conditions import BRIDGE_CONDITIONS

# The first of each backend is its default. highway-env's are the ones the tests drive; any other environment
# highway-env registers is checked against its registry when chosen (backends.highway.scenario_problem).
HIGHWAY_SCENARIOS = ("highway-fast-v0", "highway-v0", "merge-v0", "racetrack-v0", "roundabout-v0", "intersection-v0",
                     "exit-v0", "two-way-v0", "u-turn-v0", "lane-keeping-v0")
# The SUMO networks (sumo_networks.NETWORKS, not imported here so that validating never loads libsumo).
SUMO_SCENARIOS = ("highway-ramp", "urban-grid")
SCENARIOS = {"highway": HIGHWAY_SCENARIOS, "sumo": SUMO_SCENARIOS}
# "highway": highway-env's own reward (highway backend only); "carla": progress - impulse - steering.
REWARDS = ("highway", "carla")
MAX_SEED = 2**31 - 1
MIN_IMAGE_SIDE, MAX_IMAGE_SIDE = 16, 512


class ConfigError(ValueError):
    """A configuration value that cannot work; the message says which and why."""


def parse_address(text):
    """`PORT` (binds 127.0.0.1) or `ADDR:PORT` -> (host, port), as `sf-rssm drive --foxglove` reads it."""
    host, _, port = text.rpartition(":")
    if not (port.isdigit() and int(port) <= 65535):
        raise ConfigError(f"foxglove {text!r}: expected [ADDR:]PORT, e.g. 8765 or 0.0.0.0:8765")
    return host.strip("[]") or "127.0.0.1", int(port)


@dataclass
class BridgeConfig:
    backend: str = "highway"
    # Empty: the backend's first scenario (highway-fast-v0, highway-ramp); with net or sumocfg, the file's name.
    scenario: str = ""
    # SUMO: a user's network (.net.xml), its traffic drawn per episode by SUMO's randomTrips.py; or a .sumocfg with
    # its own routes. Either one instead of a built-in scenario.
    net: str = ""
    sumocfg: str = ""
    seed: int = 0
    condition: str = "default"
    # Empty: the backend's own (highway-env's reward; carla on SUMO, which has none).
    reward: str = ""
    # The CARLA-style reward r = progress_weight * (v . u_lane) dt - impulse_weight * impulse - steer_weight * |steer|,
    # steer normalised to [-1, 1] (the Dreamer-family CARLA setup).
    reward_progress_weight: float = 1.0
    reward_impulse_weight: float = 1e-4
    reward_steer_weight: float = 1.0
    # Ticks per episode before the time limit (is_last, not terminal).
    episode_steps: int = 150
    # Traffic: highway-env's vehicles_density and vehicles_count; on SUMO, density scales the flows' rates.
    density: float = 1.0
    vehicles: int = 20
    # SUMO: the ego starts where no other vehicle's centre is within this distance [m].
    spawn_clearance_m: float = 10.0
    policy_hz: float = 5.0
    image_width: int = 64
    image_height: int = 64
    # Metres per pixel inverse: highway-env's `scaling` (pixels per metre) for the top-down camera.
    pixels_per_metre: float = 2.0
    # highway: draw the camera with the bridge's heading-up bird's-eye renderer (the SUMO backend's: the ego 65%
    # down the frame, the road turning with the ego, so a heading error tilts every lane line) instead of
    # highway-env's north-up one. SUMO has only that one.
    birdseye: bool = False
    # The bird's-eye camera's rows: pixels per metre along the heading (0: pixels_per_metre, square pixels) and
    # where the ego sits, as a fraction of the height from the top. 1 px/m with the ego at 0.85 shows 54 m ahead,
    # beyond the 1.5 s gap a car keeps at 25 m/s, at the lateral resolution pixels_per_metre gives.
    birdseye_forward_ppm: float = 0.0
    birdseye_ego_row: float = 0.65
    role: str = "ego"
    # ROS namespace of every topic (e.g. /c0), so several bridges and nodes share a ROS domain; empty: none.
    namespace: str = ""
    lockstep: bool = True
    command_timeout_s: float = 1.0
    # Free-running tick rate multiplier: 1.0 steps at policy_hz in wall-clock time.
    realtime_factor: float = 1.0
    # Stop after this many ticks (0 = run until interrupted) or episodes (0 = unlimited).
    max_steps: int = 0
    max_episodes: int = 0
    wait_for_node_s: float = 30.0
    summary: str = ""
    # Write the applied "accel steer" of every tick here (benchmarks replay it without ROS).
    controls_log: str = ""
    # Save every published tick (image, reward, flags, applied controls) to this .npz (tests compare bags with it).
    dump_steps: str = ""
    # Serve the simulator's view (every vehicle as a box, the camera) over the Foxglove WebSocket protocol on
    # [ADDR:]PORT (a port alone binds 127.0.0.1; 0 picks a free one); empty: no server.
    foxglove: str = ""
    # The CPU the simulator's thread runs on, the bridge's other threads kept off it (sim_bridge.affinity): "auto"
    # (one no other bridge here holds, given two or more CPUs), "off", or a CPU number.
    pin_cpu: str = "auto"
    extra: dict = field(default_factory=dict)

    def _check_types(self):
        """Each setting has its field's type (an int is a fine float) and every number is finite."""
        for f in fields(self):
            value = getattr(self, f.name)
            accepted = (int, float) if f.type is float else f.type
            if not isinstance(value, accepted) or (isinstance(value, bool) and f.type is not bool):
                raise ConfigError(f"{f.name} must be of type {f.type.__name__}, got {value!r}")
            if f.type is float and not math.isfinite(value):
                raise ConfigError(f"{f.name} must be a finite number, got {value!r}")

    def validate(self):
        """Checks every value and fills the backend-dependent defaults; returns self."""
        self._check_types()
        if self.backend not in SCENARIOS:
            raise ConfigError(f"unknown backend {self.backend!r}; available: {', '.join(SCENARIOS)}")
        scenarios = SCENARIOS[self.backend]
        if self.net or self.sumocfg:
            self._check_user_network()
        elif self.backend == "highway" and self.scenario and self.scenario not in scenarios:
            from .backends.highway import scenario_problem  # imports highway-env: only for an id not listed
            problem = scenario_problem(self.scenario)
            if problem:
                raise ConfigError(problem)
        elif self.scenario and self.scenario not in scenarios:
            raise ConfigError(f"unknown scenario {self.scenario!r} for the {self.backend} backend; available: "
                              f"{', '.join(scenarios)}")
        self.scenario = self.scenario or scenarios[0]
        if self.condition not in BRIDGE_CONDITIONS:
            raise ConfigError(f"unknown condition {self.condition!r}; available: {', '.join(BRIDGE_CONDITIONS)}")
        self.reward = self.reward or ("highway" if self.backend == "highway" else "carla")
        if self.reward not in REWARDS or (self.reward == "highway" and self.backend != "highway"):
            allowed = REWARDS if self.backend == "highway" else ("carla",)
            raise ConfigError(f"reward {self.reward!r} is not available on the {self.backend} backend; available: "
                              f"{', '.join(allowed)}")
        if not 0 <= self.seed <= MAX_SEED:
            raise ConfigError(f"seed {self.seed} is out of range: seeds go from 0 to {MAX_SEED}")
        for name in ("image_width", "image_height"):
            side = getattr(self, name)
            if not MIN_IMAGE_SIDE <= side <= MAX_IMAGE_SIDE:
                raise ConfigError(
                    f"{name.replace('_', ' ')} {side} is impossible: it must be between {MIN_IMAGE_SIDE} and "
                    f"{MAX_IMAGE_SIDE} pixels (larger frames are silently lost by DDS)")
        positive = ("episode_steps", "policy_hz", "spawn_clearance_m", "command_timeout_s", "realtime_factor",
                    "pixels_per_metre")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if self.birdseye_forward_ppm < 0 or not 0 < self.birdseye_ego_row <= 1:
            raise ConfigError(f"birdseye_forward_ppm must be non-negative and birdseye_ego_row in (0, 1], got "
                              f"{self.birdseye_forward_ppm}, {self.birdseye_ego_row}")
        for name in ("reward_progress_weight", "reward_impulse_weight", "reward_steer_weight"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be non-negative, got {getattr(self, name)!r}")
        if self.density < 0 or self.vehicles < 0:
            raise ConfigError(f"traffic must be non-negative, got density {self.density}, vehicles {self.vehicles}")
        if not self.role.isidentifier():
            raise ConfigError(f"role {self.role!r} must be a plain ROS name segment (letters, digits, _)")
        if self.namespace and not (self.namespace.startswith("/")
                                   and all(s.isidentifier() for s in self.namespace[1:].split("/"))):
            raise ConfigError(f"namespace {self.namespace!r} must be empty or like /c0 or /fleet/car_1")
        if self.foxglove:
            parse_address(self.foxglove)
        if self.pin_cpu not in ("auto", "off") and not self.pin_cpu.isdigit():
            raise ConfigError(f"pin_cpu {self.pin_cpu!r} must be auto, off or a CPU number")
        return self

    def _check_user_network(self):
        """A readable file of the right kind for SUMO, instead of (not beside) a built-in scenario; the scenario is
        named after the file. Whether SUMO can load it is checked when the backend starts."""
        if self.backend != "sumo":
            raise ConfigError("net and sumocfg are SUMO files: use them with --backend sumo")
        if self.net and self.sumocfg:
            raise ConfigError("give a network (net) or a SUMO config (sumocfg), not both")
        kind, path, suffixes = (("network", self.net, (".net.xml", ".net.xml.gz")) if self.net
                                else ("SUMO config", self.sumocfg, (".sumocfg",)))
        if not path.endswith(suffixes):
            raise ConfigError(f"{kind} file {path} must end with {' or '.join(suffixes)}")
        if not Path(path).is_file():
            raise ConfigError(f"{kind} file {path} does not exist")
        name = Path(path).name.removesuffix(".gz").removesuffix(".xml").removesuffix(".net").removesuffix(".sumocfg")
        if self.scenario and self.scenario != name:
            raise ConfigError(f"scenario {self.scenario!r} and the {kind} file {path} both name the road: give one")
        self.scenario = name
        resolved = str(Path(path).resolve())
        self.net, self.sumocfg = (resolved, "") if self.net else ("", resolved)

    @classmethod
    def field_names(cls):
        return [f.name for f in fields(cls) if f.name != "extra"]
