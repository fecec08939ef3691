"""The SUMO road networks and their traffic, built from SUMO's own tools so nothing large is committed.

    python -m sim_bridge.backends.sumo_networks [--out DIR]   # builds every network (the backend does it on demand)

`highway-ramp` is a 3-lane motorway with an on-ramp that joins through a 250 m acceleration lane (netconvert from
plain node and edge files); `urban-grid` is a 4x4 grid of 2-lane streets with traffic lights (netgenerate). The
networks are cached per SUMO version under $XDG_CACHE_HOME/sf-rssm; the traffic (flows with seeded departures) is
written per episode, since its rates depend on the configured density.

A user's own network (`--net FILE.net.xml`) gets its traffic from SUMO's randomTrips.py, seeded by the episode's
seed; a `--sumocfg` brings its own routes.
"""
import argparse
import hashlib
import importlib.metadata
import inspect
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import sumo

from ..vehicle import VehicleLimits
from . import ScenarioError

SUMO_BIN = Path(sumo.__file__).parent / "bin"
RANDOM_TRIPS = Path(sumo.__file__).parent / "tools" / "randomTrips.py"
# The ego's footprint and top speed: SUMO's vType and the bridge's bicycle must agree (moveToXY takes the front
# bumper, computed from the length).
EGO_LENGTH_M, EGO_WIDTH_M, EGO_MAX_SPEED_M_S = VehicleLimits().length, 1.8, 40.0
# Flows insert at most one car per second each: density scales the rates up to that cap.
MAX_FLOW_PROBABILITY = 1.0
# A user's network at density 1.0: randomTrips' --insertion-density, vehicles departing per hour and km of lane
# (about 40 cars at a time on a 57-junction spider of 2-lane roads), and the simulated seconds of traffic before the
# ego appears.
USER_INSERTION_DENSITY = 30.0
USER_WARMUP_S = 60.0
# SUMO's --seed takes a 32-bit value.
SUMO_SEEDS = 2**31
# The options of every SUMO run here: the bridge's own simulation and the traffic's warm-up must agree.
SIMULATION_OPTIONS = ["--no-step-log", "--no-warnings", "--time-to-teleport", "-1", "--collision.action", "none",
                      "--ignore-route-errors"]
# randomTrips' cars: SUMO's passenger type without the Krauss model's random dawdling (sigma 0), so their driving
# follows from the warmed-up state alone: libsumo's quick-load of a state does not restore SUMO's random streams.
TRAFFIC_TYPES = """<additional>
    <vType id="passenger" vClass="passenger" sigma="0"/>
</additional>
"""




@dataclass(frozen=True)
class Network:
    name: str
    description: str
    # Where the ego may start, each lane equally likely: (edge, first lane index, last lane index, start range along
    # the edge [m]). Empty: every inner edge.
    spawn_edges: tuple
    # Vehicles per second per lane of each flow at density 1.0.
    flow_rate: float
    # Simulated seconds of traffic before the ego appears, so the road is populated.
    warmup_s: float


HIGHWAY_NODES = """<nodes>
    <node id="start" x="0" y="0"/>
    <node id="ramp_start" x="1150" y="-60"/>
    <node id="merge" x="1500" y="0"/>
    <node id="lane_drop" x="1750" y="0"/>
    <node id="end" x="3500" y="0"/>
</nodes>
"""
HIGHWAY_EDGES = """<edges>
    <edge id="main_in" from="start" to="merge" numLanes="3" speed="33.33"/>
    <edge id="ramp" from="ramp_start" to="merge" numLanes="1" speed="22.22"/>
    <edge id="accel" from="merge" to="lane_drop" numLanes="4" speed="33.33"/>
    <edge id="main_out" from="lane_drop" to="end" numLanes="3" speed="33.33"/>
</edges>
"""

NETWORKS = {
    "highway-ramp": Network(
        "highway-ramp", "3-lane motorway, 120 km/h, with an on-ramp and an acceleration lane",
        spawn_edges=(("main_in", 0, 2, (250.0, 1000.0)), ("ramp", 0, 0, (30.0, 250.0))), flow_rate=0.6,
        warmup_s=45.0),
    "urban-grid": Network(
        "urban-grid", "4x4 grid of 2-lane streets, 120 m blocks, 50 km/h, traffic lights",
        spawn_edges=(), flow_rate=0.08, warmup_s=90.0),
}


def cache_root():
    """$XDG_CACHE_HOME/sf-rssm/sumo-VERSION-DIGEST (~/.cache without it; the temp folder without a home)."""
    try:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    except RuntimeError:
        base = Path(tempfile.gettempdir()) / f"sf-rssm-{os.getuid()}"
    # The networks' inputs are in the key: editing one here rebuilds it. (sumo.__version__ reads 0.0.0: the
    # wheel's distribution is named eclipse-sumo.)
    inputs = HIGHWAY_NODES + HIGHWAY_EDGES + inspect.getsource(_build_highway) + inspect.getsource(_build_grid)
    digest = hashlib.sha256(inputs.encode()).hexdigest()[:10]
    return base / "sf-rssm" / f"sumo-{importlib.metadata.version('eclipse-sumo')}-{digest}"


def run_tool(tool, args, cwd):
    """Runs one of the wheel's SUMO tools (netgenerate, netconvert, ...) in `cwd`; raises with its stderr."""
    result = subprocess.run([str(SUMO_BIN / tool), *args], cwd=cwd, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"{tool} failed ({result.returncode}): {result.stderr.strip()[-2000:]}")


def _build_highway(folder):
    (folder / "highway.nod.xml").write_text(HIGHWAY_NODES)
    (folder / "highway.edg.xml").write_text(HIGHWAY_EDGES)
    run_tool("netconvert", ["--node-files", "highway.nod.xml", "--edge-files", "highway.edg.xml", "--no-turnarounds",
                        "--offset.disable-normalization", "--output-file", "net.xml"], folder)


def _build_grid(folder):
    run_tool("netgenerate", ["--grid", "--grid.number", "4", "--grid.length", "120", "--grid.attach-length", "80",
                         "--default.lanenumber", "2", "--default.speed", "13.89", "--default-junction-type",
                         "traffic_light", "--no-turnarounds", "--offset.disable-normalization",
                         "--output-file", "net.xml"], folder)


BUILDERS = {"highway-ramp": _build_highway, "urban-grid": _build_grid}


def network_file(name, root=None):
    """The path of network `name`'s .net.xml, built first if it is not cached yet."""
    if name not in NETWORKS:
        raise ValueError(f"unknown SUMO network {name!r}; available: {', '.join(NETWORKS)}")
    folder = (root or cache_root()) / name
    net = folder / "net.xml"
    if not net.exists():
        partial = folder.with_name(f"{name}.partial-{os.getpid()}")
        partial.mkdir(parents=True, exist_ok=True)
        BUILDERS[name](partial)
        # A rename is atomic: two bridges building at once both end with a whole network.
        try:
            partial.rename(folder)
        except OSError:
            shutil.rmtree(partial, ignore_errors=True)
            if not net.exists():
                raise
    return net


def user_network(config):
    """The Network of a config's --net or --sumocfg: spawn anywhere drivable, the user's warm-up."""
    path = config.net or config.sumocfg
    return Network(config.scenario, f"the user's {'network' if config.net else 'SUMO config'} {path}",
                   spawn_edges=(), flow_rate=0.0, warmup_s=USER_WARMUP_S)


def first_error(stderr):
    """SUMO's first `Error:` line (without the prefix), or all it printed where it wrote none."""
    errors = [line for line in stderr.splitlines() if line.startswith("Error:")] or [stderr.strip()]
    return errors[0].removeprefix("Error: ")


def check_loads(args):
    """Raises ScenarioError with SUMO's first error line unless the sumo binary loads `args` (e.g. ["-n", FILE])."""
    result = subprocess.run([str(SUMO_BIN / "sumo"), *args, "--end", "0", "--no-step-log"], capture_output=True,
                            text=True)
    if result.returncode != 0:
        raise ScenarioError(f"SUMO cannot load {' '.join(args[1:])}: {first_error(result.stderr)}")


class WarmTraffic:
    """Traffic of a user's network, one episode seed at a time: randomTrips.py's trips, warmed up by the sumo binary
    for `warmup_s` and saved as a SUMO state that the backend quick-loads (tens of milliseconds, where reloading the
    network and stepping the warm-up took hundreds). A long-lived worker (backends/random_trips.py) makes them,
    reading the network once; the next episode's (the bridge's episode i + 1 plays seed + i + 1) is made while this
    one drives."""

    def __init__(self, net, folder, density, duration_s, warmup_s, step_length):
        self.net, self.folder, self.duration_s = net, Path(folder), duration_s
        self.warmup_s, self.step_length = warmup_s, step_length
        self.insertion_density = USER_INSERTION_DENSITY * density
        (self.folder / "types.xml").write_text(TRAFFIC_TYPES)
        self._worker = None
        self._pending = None  # the seed asked for and not yet answered

    def _ask(self, seed):
        if self._worker is None:
            # Its own process group, so the warm-up's sumo goes with it.
            self._worker = subprocess.Popen([sys.executable, "-m", "sim_bridge.backends.random_trips"],
                                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                            start_new_session=True)
        folder = self._folder(seed)
        folder.mkdir(exist_ok=True)
        trips = ["-n", str(self.net), "-o", str(folder / "trips.xml"), "--seed", str(seed), "-b", "0",
                 "-e", f"{self.duration_s:.0f}", "--insertion-density", repr(self.insertion_density),
                 "--vehicle-class", "passenger", "--vtype-output", str(folder / "randomtrips-types.xml"),
                 "--trip-attributes", 'departLane="best" departSpeed="max"',
                 # Not routed by duarouter here (two runs of it, 0.7 s an episode): SUMO drops a trip it cannot
                 # route when it would depart (--ignore-route-errors).
                 "--no-validate"]
        # Every trip loaded at once (--route-steps 0), so the state holds the cars still to depart.
        warm = ["-n", str(self.net), "-a", str(self.folder / "types.xml"), "-r", str(folder / "trips.xml"),
                "--route-steps", "0", "--step-length", repr(self.step_length), "--seed", str(seed % SUMO_SEEDS),
                "--end", repr(self.warmup_s + self.step_length), "--save-state.times", repr(self.warmup_s),
                "--save-state.files", str(folder / "state.xml"), *SIMULATION_OPTIONS]
        self._worker.stdin.write(json.dumps({"trips": trips, "warm": warm}) + "\n")
        self._worker.stdin.flush()
        self._pending = seed

    def _answer(self):
        line = self._worker.stdout.readline().strip()
        self._pending = None
        if line != "ok":
            raise ScenarioError(f"randomTrips.py traffic failed on {self.net}: "
                                f"{line.removeprefix('error: ') or 'its worker died'}")

    def _folder(self, seed):
        return self.folder / f"seed-{seed}"

    def state_for(self, seed):
        """The warmed-up state of `seed`'s traffic (None on an empty road), then asks for seed + 1's."""
        if self.insertion_density <= 0:
            return None
        if self._pending is not None and self._pending != seed:
            # Another seed's, asked for ahead: not this episode's, so neither is its failure.
            self._worker.stdout.readline()
            self._pending = None
        if self._pending != seed:
            self._ask(seed)
        self._answer()
        for old in self.folder.glob("seed-*"):
            if old != self._folder(seed):
                shutil.rmtree(old, ignore_errors=True)
        self._ask(seed + 1)
        return self._folder(seed) / "state.xml"

    def close(self):
        if self._worker is not None:
            os.killpg(self._worker.pid, signal.SIGKILL)
            self._worker.wait()
            self._worker = None


VEHICLE_TYPES = f"""    <vType id="car" vClass="passenger" length="5" width="1.8" accel="2.6" decel="4.5" sigma="0.5"
           speedFactor="normc(1,0.1,0.2,2)"/>
    <vType id="ego" vClass="passenger" length="{EGO_LENGTH_M}" width="{EGO_WIDTH_M}" maxSpeed="{EGO_MAX_SPEED_M_S}"
           color="0,1,0"/>
"""


def write_routes(name, path, density, fringe_edges=(), rng=None):
    """Writes the traffic of one episode: flows whose departures SUMO draws from its --seed.

    The highway has one flow per motorway lane and one from the ramp; the grid has flows between random pairs of
    fringe edges (chosen with `rng`), which SUMO routes itself.
    """
    rate = NETWORKS[name].flow_rate * density
    lines = ["<routes>", VEHICLE_TYPES.rstrip("\n")]

    def flow(flow_id, where, per_second, lane):
        probability = min(MAX_FLOW_PROBABILITY, per_second)
        lines.append(f'    <flow id="{flow_id}" type="car" {where} begin="0" end="1e6" probability="{probability:.6g}" '
                     f'departLane="{lane}" departSpeed="desired"/>')

    if rate < 1e-6:
        pass  # an empty road (SUMO refuses flows of probability 0)
    elif name == "highway-ramp":
        lines.append('    <route id="motorway" edges="main_in accel main_out"/>')
        lines.append('    <route id="from_ramp" edges="ramp accel main_out"/>')
        for lane in range(3):
            flow(f"motorway_{lane}", 'route="motorway"', rate, lane)
        flow("ramp", 'route="from_ramp"', rate / 2, "best")
    else:
        fringe = sorted(fringe_edges)
        for i in range(24):
            start, goal = rng.choice(len(fringe), size=2, replace=False)
            flow(f"f{i}", f'from="{fringe[start][0]}" to="{fringe[goal][1]}"', rate, "best")
    lines.append("</routes>")
    Path(path).write_text("\n".join(lines) + "\n")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, help=f"folder of the networks (default {cache_root()})")
    a = p.parse_args(argv)
    for name, network in NETWORKS.items():
        print(f"{name}: {network_file(name, a.out)} ({network.description})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
