"""The SUMO road networks and their traffic, built from SUMO's own tools so nothing large is committed.

    python -m sim_bridge.backends.sumo_networks [--out DIR]   # builds every network (the backend does it on demand)

`highway-ramp` is a 3-lane motorway with an on-ramp that joins through a 250 m acceleration lane (netconvert from
plain node and edge files); `urban-grid` is a 4x4 grid of 2-lane streets with traffic lights (netgenerate). The
networks are cached per SUMO version under $XDG_CACHE_HOME/sf-rssm; the traffic (flows with seeded departures) is
written per episode, since its rates depend on the configured density.
"""
import argparse
import hashlib
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import sumo

SUMO_BIN = Path(sumo.__file__).parent / "bin"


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
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    # The builder's own text is in the key: editing a network here rebuilds it.
    digest = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:10]
    return base / "sf-rssm" / f"sumo-{sumo.__version__}-{digest}"


def _run(tool, args, cwd):
    result = subprocess.run([str(SUMO_BIN / tool), *args], cwd=cwd, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"{tool} failed ({result.returncode}): {result.stderr.strip()[-2000:]}")


def _build_highway(folder):
    (folder / "highway.nod.xml").write_text(HIGHWAY_NODES)
    (folder / "highway.edg.xml").write_text(HIGHWAY_EDGES)
    _run("netconvert", ["--node-files", "highway.nod.xml", "--edge-files", "highway.edg.xml", "--no-turnarounds",
                        "--offset.disable-normalization", "--output-file", "net.xml"], folder)


def _build_grid(folder):
    _run("netgenerate", ["--grid", "--grid.number", "4", "--grid.length", "120", "--grid.attach-length", "80",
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
            if not net.exists():
                raise
    return net


VEHICLE_TYPES = """    <vType id="car" vClass="passenger" length="5" width="1.8" accel="2.6" decel="4.5" sigma="0.5"
           speedFactor="normc(1,0.1,0.2,2)"/>
    <vType id="ego" vClass="passenger" length="5" width="1.8" maxSpeed="40" color="0,1,0"/>
"""


def write_routes(name, path, density, fringe_edges=(), rng=None):
    """Writes the traffic of one episode: flows whose departures SUMO draws from its --seed.

    The highway has one flow per motorway lane and one from the ramp; the grid has flows between random pairs of
    fringe edges (chosen with `rng`), which SUMO routes itself.
    """
    rate = NETWORKS[name].flow_rate * density
    lines = ["<routes>", VEHICLE_TYPES.rstrip("\n")]
    if rate == 0:
        pass  # an empty road (SUMO refuses flows of probability 0)
    elif name == "highway-ramp":
        lines += [
            '    <route id="motorway" edges="main_in accel main_out"/>',
            '    <route id="from_ramp" edges="ramp accel main_out"/>',
            *(f'    <flow id="motorway_{lane}" type="car" route="motorway" begin="0" end="1e6" '
              f'probability="{min(1.0, rate):.4f}" departLane="{lane}" departSpeed="desired"/>' for lane in range(3)),
            f'    <flow id="ramp" type="car" route="from_ramp" begin="0" end="1e6" '
            f'probability="{min(1.0, rate / 2):.4f}" departLane="best" departSpeed="desired"/>',
        ]
    else:
        fringe = sorted(fringe_edges)
        for i in range(24):
            start, goal = rng.choice(len(fringe), size=2, replace=False)
            lines.append(f'    <flow id="f{i}" type="car" from="{fringe[start][0]}" to="{fringe[goal][1]}" begin="0" '
                         f'end="1e6" probability="{min(1.0, rate):.4f}" departLane="best" departSpeed="desired"/>')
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
