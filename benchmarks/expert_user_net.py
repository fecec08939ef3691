"""The privileged expert as a teacher on a network the project does not ship, and on highway-env's junctions.

    .venv/bin/python benchmarks/expert_user_net.py [--episodes 10] [--density 1.0] [--seed 2000000]

A 4x4 grid of one-lane roads at 70 km/h is generated with SUMO's netgenerate, its traffic lights guessed
(`--tls.guess`: the four-way junctions get lights, the three-way ones stay priority junctions), and driven with
`--net`, randomTrips traffic drawn per episode. The node's expert (`--policy expert`) drives it in lockstep through
the real bridge with the steering range `sf-rssm evaluate` gives a user's network (0.6 rad), on held-out seeds that
nothing was tuned on; then the same on highway-env's roundabout-v0 and intersection-v0. An episode is crash-free when
it ends neither in a collision nor off the road (at the route's end, the environment's goal or the time limit).
"""
import argparse
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from report import write_section  # noqa: E402
from sim_bridge.backends.sumo_networks import run_tool  # noqa: E402
from sim_bridge.launch import claim_domain, local_env, release_domain, run_lockstep  # noqa: E402

GRID = ["--grid", "--grid.number", "4", "--grid.length", "120", "--default.lanenumber", "1", "--default.speed",
        "19.44", "--tls.guess", "--no-turnarounds"]
# evaluate's range for a user's SUMO network and for highway-env's junctions (evaluation.rs: WIDE_MAX_STEER).
MAX_STEER = "0.6"
EPISODE_STEPS = 150


def drive(bridge_args, a, name, work):
    domain = claim_domain()
    try:
        run = run_lockstep(local_env(domain), work, "expert", [
            *bridge_args, "--seed", str(a.seed), "--max-episodes", str(a.episodes), "--episode-steps",
            str(EPISODE_STEPS)], node_args=["--max-steer", MAX_STEER], timeout=1800, name=name)
    finally:
        release_domain(domain)
    return run.bridge["episodes"]


def row(name, episodes):
    crashes = sum(e["crashed"] for e in episodes)
    offroad = sum(e["offroad"] for e in episodes)
    clean = sum(not (e["crashed"] or e["offroad"]) for e in episodes) / len(episodes)
    goals = sum(e["goal_reached"] for e in episodes)
    distance = sum(e["distance_m"] for e in episodes) / len(episodes)
    return clean, f"| {name} | {len(episodes)} | {clean:.2f} | {crashes} | {offroad} | {goals} | {distance:.0f} |"


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--density", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=2_000_000)
    a = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_expert_net_") as work:
        net = Path(work) / "grid.net.xml"
        run_tool("netgenerate", [*GRID, "-o", str(net)], work)
        kinds = re.findall(r'<junction id="[^:"][^"]*" type="(\w+)"', net.read_text())
        lights, priority = kinds.count("traffic_light"), kinds.count("priority")
        grid = drive(["--backend", "sumo", "--net", str(net), "--density", str(a.density)], a, "grid", work)
        highway = {s: drive(["--backend", "highway", "--scenario", s], a, s, work)
                   for s in ("roundabout-v0", "intersection-v0")}
    user_net, grid_row = row(f"generated grid ({lights} traffic lights, {priority} priority junctions)", grid)
    rows = [grid_row] + [row(s, episodes)[1] for s, episodes in highway.items()]
    body = "\n".join([
        f"The expert (`--policy expert --max-steer {MAX_STEER}`) in lockstep, {a.episodes} episodes of "
        f"{EPISODE_STEPS} ticks from seed {a.seed} per scenario. The SUMO network: `netgenerate {' '.join(GRID)}`, "
        f"randomTrips traffic at density {a.density}.", "",
        "| scenario | episodes | crash-free | crashes | off road | goal | distance m |",
        "|---|---|---|---|---|---|---|", *rows])
    write_section("expert-user-net", "python benchmarks/expert_user_net.py " + " ".join(sys.argv[1:]), body,
                  {"expert_user_net_crash_free": f"{user_net:.2f}"})


if __name__ == "__main__":
    main()
