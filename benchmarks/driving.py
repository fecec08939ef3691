"""The driving benchmark: can the learned driver drive, and better than drivers that do nothing clever?

    .venv/bin/python benchmarks/driving.py [--scenarios highway-fast-v0,racetrack-v0,sumo:highway-ramp]
        [--variants full,single_scale] [--seeds 5 | 5,3,3] [--episodes 10] [--pretrain-updates 300]
        [--rounds 3] [--collect-steps 1500] [--train-updates 300] [--jobs 1] [--section driving]
        [--bridge-config configs/bridge/FILE.yaml] [--node-bin PATH] [--work runs/bench-driving]

Scored with the CARLA-style reward (progress along the lane minus collision impulse minus steering), which standing
still cannot win, on held-out seeds, with crash-free episodes (%), mean speed, distance per episode and collisions
per km beside it. Baselines drive the same evaluation seeds as each learned seed's last round: random, zero (keep
speed, wheels straight), cruise (15 m/s straight), the lane keeper (scripted) and the privileged expert (IDM car
following and lane changes on the true state). Each learned variant is one `sf-rssm campaign` per seed: round 0
records the noisy expert (`--prefill-policy expert --prefill-noise 0.2`; `--prefill-policy random`: random actions
with the same noise), the world model pretrains on it, then
behaviour learning, and any later rounds collect with the learned actor (`cpu` preset plus the variant; curved
scenarios add `wide_steer`, and their baselines use its range too). A variant of several presets joins them with `+`
(`camera+single_scale`); `--bridge-config` gives every campaign and baseline the same bridge settings (the
scenario flags win), e.g. the heading-up camera of configs/bridge/birdseye.yaml.

The camera students (`--variants camera,camera+single_scale --section driving-camera`) write the `camera_` figures;
learning from reward alone (`--variants reward_only,reward_only+single_scale,reward_only+no_curiosity
--prefill-policy random --section driving-reward`) the `reward_` figures and `curiosity_gain`; imagination beside
cloning (`--variants camera,camera+cloning_only --section driving-imagination`) `imagination_gain`; the disagreement
charged instead of paid (`--variants reward_only+pessimism,reward_only --prefill-policy random --section
driving-pessimism`) `pessimism_gain`; the critic learning the recorded returns too (`--variants
reward_only+replay_value,reward_only+single_scale+replay_value,reward_only --prefill-policy random --section
driving-reward-replay`) `replay_value_gain`; the camera students with each frame standardised (`--variants
camera+per_frame,camera --bridge-config configs/bridge/birdseye-far.yaml --section driving-camera-per-frame`)
`per_frame_gain`; the camera student on the racetrack (`--scenarios racetrack-v0 --variants camera --rounds 6
--bridge-config configs/bridge/birdseye-far.yaml --section driving-camera-racetrack`) `camera_racetrack_over_expert`
(`--variants camera+single_scale --section driving-camera-racetrack-single`: single-scale there, no figure),
and on SUMO (`--scenarios sumo:highway-ramp --variants camera,camera+single_scale --section driving-camera-sumo`,
same camera) `camera_sumo_sf_over_single`. `--collect-condition randomized` has the campaigns collect under a new
weather every episode, scored in the default one (`--variants camera --section driving-camera-randomized`, same
camera; a --work folder of its own; evaluation.py scores it in the six weathers); with `--train-updates 700` and
`--variants camera,camera+single_scale --section driving-camera-randomized-2x-single` the weather student's
single-scale twin, `camera_randomized_2x_sf_over_single`.

Means come with a 95% bootstrap interval over seeds (seeds resampled, then each seed's episodes). Every campaign
seed owns its own block of traffic seeds (campaign.rs: bridge_seeds), so no two seeds collect or are scored on the
same traffic, and the baselines drive each seed's evaluation block. Every campaign and result is kept under --work
(results.json), so an interrupted run resumes. One learning-curve PNG per scenario (CARLA return against env steps
and against wall-clock hours) goes to benchmarks/results/SECTION_SCENARIO.png. A section of other variants over
the same --work reuses the campaigns and baselines already there (e.g. `--variants full,no_slow --seeds 2
--section driving-ablations`).
"""
import argparse
import concurrent.futures
import csv
import json
import queue
import random
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from report import SEEDS_PER_CAMPAIGN, campaign_eval_seed, write_section  # noqa: E402
from sim_bridge.launch import BRIDGE_BIN, NODE_BIN, local_env, run_lockstep  # noqa: E402

EPISODE_STEPS = 150
BASELINES = ["random", "zero", "cruise", "scripted", "expert"]
# Scenarios whose curves need the wide steering range (configs/model/wide_steer.yaml).
WIDE_STEER = {"racetrack-v0": 0.6, "sumo:urban-grid": 0.6}
DEFAULT_MAX_STEER = 0.1
PREFILL_WORDS = {"expert": "noisy demonstration", "random": "random-action"}


def scenario_flags(name):
    """`sumo:highway-ramp` -> bridge flags for SUMO; a plain name is a highway-env scenario."""
    backend, _, scenario = name.rpartition(":")
    return ["--backend", backend or "highway", "--scenario", scenario]


# The benchmark's evaluation seeds start here, away from the campaigns' default (1_000_000) that development
# looks at: the reported figures come from seeds nothing was tuned on.
EVAL_SEED_BASE = 2_000_000


def campaign_episodes(out, variant, scenario, seed, a, env):
    presets = f"cpu,{'wide_steer,' if scenario in WIDE_STEER else ''}{variant.replace('+', ',')}"
    args = [a.node_bin, "campaign", "--out", out, "--bridge", BRIDGE_BIN, "--rounds", a.rounds,
            "--collect-steps", a.collect_steps,
            "--train-updates", a.train_updates, "--eval-episodes", a.episodes, "--eval-seed", EVAL_SEED_BASE,
            "--configs", presets, "--seed", seed,
            "--prefill-policy", a.prefill_policy, "--prefill-noise", 0.2, "--pretrain-updates", a.pretrain_updates,
            "--reward", "carla", "--episode-steps", EPISODE_STEPS, *scenario_flags(scenario),
            *(["--bridge-config", a.bridge_config] if a.bridge_config else []),
            *(["--collect-condition", a.collect_condition] if a.collect_condition else [])]
    proc = subprocess.run([str(x) for x in args], env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"campaign {out} failed:\n{proc.stderr[-3000:]}")
    summary = json.loads((Path(out) / "logs" / f"round{a.rounds - 1:03}_eval_bridge.json").read_text())
    return summary["episodes"]


def baseline_episodes(work, policy, scenario, seed, a, env):
    first = campaign_eval_seed(EVAL_SEED_BASE, seed, a.rounds - 1)
    bridge_args = [*(["--config", a.bridge_config] if a.bridge_config else []), *scenario_flags(scenario),
                   "--reward", "carla", "--seed", str(first),
                   "--max-episodes", str(a.episodes), "--episode-steps", str(EPISODE_STEPS)]
    max_steer = str(WIDE_STEER.get(scenario, DEFAULT_MAX_STEER))
    run = run_lockstep(env, work, policy, bridge_args, node_args=["--seed", str(seed), "--max-steer", max_steer],
                       timeout=1800, node_bin=a.node_bin, name=f"{scenario.replace(':', '_')}_{policy}{seed}")
    return run.bridge["episodes"]


def bootstrap_ci(per_seed, rounds=2000, seed=0):
    """95% interval of the mean by a two-level bootstrap: seeds drawn with replacement, then episodes within each,
    so the interval carries the spread between training seeds, not only between episodes."""
    rng = random.Random(seed)

    def resampled_mean():
        seeds = rng.choices(per_seed, k=len(per_seed))
        return statistics.fmean([v for values in seeds for v in rng.choices(values, k=len(values))])

    means = sorted(resampled_mean() for _ in range(rounds))
    return means[int(0.025 * rounds)], means[int(0.975 * rounds) - 1]


def summarise(per_seed):
    """Driving metrics over the episodes of every seed (a list of episode lists, one per seed)."""
    episodes = [e for seed_episodes in per_seed for e in seed_episodes]
    returns = [e["carla_return"] for e in episodes]
    lo, hi = bootstrap_ci([[e["carla_return"] for e in seed_episodes] for seed_episodes in per_seed])
    km = sum(e["distance_m"] for e in episodes) / 1000
    return {
        "return": statistics.fmean(returns), "ci": (lo, hi),
        "crash_free": sum(not e["terminated"] for e in episodes) / len(episodes),
        "speed": statistics.fmean(e["mean_speed"] for e in episodes),
        "distance": statistics.fmean(e["distance_m"] for e in episodes),
        "collisions_per_km": sum(e["crashed"] for e in episodes) / km if km > 0 else float("nan"),
        "offroad": sum(e["offroad"] for e in episodes), "episodes": len(episodes),
    }


def plot_curves(work, scenario, variants, seeds, png):
    """Mean over seeds of each variant's per-round CARLA return, against env steps and against hours."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (by_steps, by_hours) = plt.subplots(1, 2, figsize=(10, 3.6))
    for variant in variants:
        rows = []
        for seed in range(seeds):
            path = work / f"{scenario.replace(':', '_')}_{variant}_{seed}" / "rounds.csv"
            if path.exists():
                rows.append(list(csv.DictReader(path.open())))
        if not rows:
            continue
        n = min(len(r) for r in rows)
        def mean(key, rows=rows, n=n):
            return [statistics.fmean(float(r[i][key]) for r in rows) for i in range(n)]

        by_steps.plot(mean("env_steps"), mean("carla_return_mean"), marker="o", label=variant)
        by_hours.plot([s / 3600 for s in mean("wall_s")], mean("carla_return_mean"), marker="o", label=variant)
    by_steps.set(xlabel="env steps in replay", ylabel="greedy CARLA return", title=scenario)
    by_hours.set(xlabel="wall-clock hours per campaign", title=scenario)
    by_steps.legend()
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=90)
    plt.close(fig)


# The figures each section reports, named as its issue asks: the first scenario's, and the racetrack's for the camera
# student there.
# `over` names the first variant's return over a baseline's; `ablations` over the variant ending in that preset.
FIGURE_NAMES = {
    "driving": dict(over={"scripted": "return_sf_over_lane_keeper", "expert": "return_sf_over_expert"},
                    ablations={"single_scale": "return_sf_over_single"}, crash_free="crash_free_sf"),
    "driving-camera": dict(over={"scripted": "camera_return_over_lane_keeper", "expert": "camera_return_over_expert"},
                           ablations={"single_scale": "camera_sf_over_single"}, crash_free="camera_crash_free"),
    "driving-camera-racetrack": dict(over={}, ablations={}, racetrack="camera_racetrack_over_expert"),
    "driving-camera-sumo": dict(over={}, ablations={"single_scale": "camera_sumo_sf_over_single"}),
    "driving-camera-randomized-2x-single": dict(over={},
                                                ablations={"single_scale": "camera_randomized_2x_sf_over_single"}),
    "driving-reward": dict(over={"cruise": "reward_return_over_cruise"}, crash_free="reward_crash_free",
                           ablations={"single_scale": "reward_sf_over_single", "no_curiosity": "curiosity_gain"}),
    "driving-reward-replay": dict(over={"cruise": "replay_value_return_over_cruise"},
                                  ablations={"reward_only": "replay_value_gain"}),
    "driving-imagination": dict(over={}, ablations={"cloning_only": "imagination_gain"}),
    "driving-pessimism": dict(over={"cruise": "pessimism_return_over_cruise"}, crash_free="pessimism_crash_free",
                              ablations={"reward_only": "pessimism_gain"}),
    "driving-camera-per-frame": dict(over={"scripted": "per_frame_return_over_lane_keeper"},
                                     crash_free="per_frame_crash_free", ablations={"camera": "per_frame_gain"}),
}


def section_figures(section, index, scenario, variants, stats):
    """The section's figures from one scenario's statistics (`index` 0: the first scenario)."""
    names, full = FIGURE_NAMES.get(section, {}), stats[variants[0]]
    figures = {}
    if index == 0 and names:
        for baseline, name in names["over"].items():
            figures[name] = f"{full['return'] / stats[baseline]['return']:.3f}"
        for preset, name in names["ablations"].items():
            ablated = next((stats[v] for v in variants[1:] if v.endswith(preset)), None)
            if ablated:
                figures[name] = f"{full['return'] / ablated['return']:.3f}"
        if "crash_free" in names:
            figures[names["crash_free"]] = f"{full['crash_free']:.3f}"
    if scenario == "racetrack-v0" and "racetrack" in names:
        figures[names["racetrack"]] = f"{full['return'] / stats['expert']['return']:.3f}"
    return figures


def policies_of(variants):
    """The learned variants, then the baselines."""
    return [*variants, *BASELINES]


def map_on_domains(fn, tasks, jobs, first_domain):
    """`fn(task, env)` over the tasks, `jobs` at a time, each on a ROS domain of its own (from `first_domain`) and,
    when several run, with one libtorch thread each (two trainers of two threads on two cores collapse); the
    results in task order."""
    domains = queue.Queue()
    for d in range(jobs):
        domains.put(first_domain + d)

    def run(task):
        domain = domains.get()
        try:
            env = local_env(domain)
            if jobs > 1:
                env["OMP_NUM_THREADS"] = "1"
            return fn(task, env)
        finally:
            domains.put(domain)

    with concurrent.futures.ThreadPoolExecutor(jobs) as pool:
        return list(pool.map(run, tasks))


def run_all(tasks, work, variants, a, done, done_file):
    """Runs the (scenario, policy, seed) tasks, `a.jobs` at a time (`map_on_domains`); every result is saved the
    moment it is in, so an interrupted benchmark resumes."""
    lock = threading.Lock()

    def run(task, env):
        scenario, name, seed = task
        start = time.monotonic()
        tag = f"{scenario.replace(':', '_')}_{name}_{seed}"
        if name in variants:
            episodes = campaign_episodes(work / tag, name, scenario, seed, a, env)
        else:
            episodes = baseline_episodes(work, name, scenario, seed, a, env)
        with lock:
            done["episodes"][f"{scenario}/{name}/{seed}"] = episodes
            done["hours"][f"{scenario}/{name}/{seed}"] = (time.monotonic() - start) / 3600
            done_file.write_text(json.dumps(done, indent=1))
        print(scenario, name, seed, f"{statistics.fmean(e['carla_return'] for e in episodes):.1f}", flush=True)

    map_on_domains(run, tasks, a.jobs, first_domain=170)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenarios", default="highway-fast-v0,racetrack-v0,sumo:highway-ramp")
    p.add_argument("--variants", default="full,single_scale")
    p.add_argument("--seeds", type=lambda v: [int(n) for n in v.split(",")], default=[5],
                   help="seeds per scenario: one count for all, or one per scenario (5,3,3)")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--pretrain-updates", type=int, default=300)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--collect-steps", type=int, default=1500)
    p.add_argument("--train-updates", type=int, default=300)
    p.add_argument("--prefill-policy", choices=["expert", "random"], default="expert",
                   help="round 0's recording: the noisy expert, or random actions (reward-only runs: bags that steer)")
    p.add_argument("--jobs", type=int, default=1, help="tasks at a time (each campaign then trains on one thread)")
    p.add_argument("--section", default="driving",
                   help="the BENCHMARKS.md section to write; the issue's figures come only with the default one")
    p.add_argument("--bridge-config", help="bridge settings (a YAML file) for every campaign and baseline")
    p.add_argument("--collect-condition",
                   help="the camera's weather while the campaigns collect (randomized: a new one each episode); "
                        "they and the baselines are scored in the default weather")
    p.add_argument("--node-bin", type=Path, default=NODE_BIN,
                   help="the sf-rssm build to run (default: this checkout's), e.g. a copy kept apart while the tree "
                        "is rebuilt")
    p.add_argument("--work", type=Path, default=ROOT / "runs" / "bench-driving")
    a = p.parse_args()
    scenarios, variants = a.scenarios.split(","), a.variants.split(",")
    if len(a.seeds) not in (1, len(scenarios)):
        p.error("--seeds takes one count, or one per scenario")
    seeds = dict(zip(scenarios, a.seeds * len(scenarios) if len(a.seeds) == 1 else a.seeds))
    budget = (f"r{a.rounds}_n{a.collect_steps}_p{a.pretrain_updates}_m{a.train_updates}_e{a.episodes}"
              f"_s{EVAL_SEED_BASE}_b{SEEDS_PER_CAMPAIGN}" + ("" if a.prefill_policy == "expert" else "_random")
              + (f"_{Path(a.bridge_config).stem}" if a.bridge_config else "")
              + (f"_collect-{a.collect_condition}" if a.collect_condition else ""))
    work = a.work / budget
    work.mkdir(parents=True, exist_ok=True)
    done_file = work / "results.json"
    done = json.loads(done_file.read_text()) if done_file.exists() else {"hours": {}, "episodes": {}}
    sections, figures = [], {}
    tasks = [(scenario, name, seed) for scenario in scenarios for seed in range(seeds[scenario])
             for name in policies_of(variants) if f"{scenario}/{name}/{seed}" not in done["episodes"]]
    started = time.monotonic()
    run_all(tasks, work, variants, a, done, done_file)
    done["wall_hours"] = done.get("wall_hours", 0.0) + (time.monotonic() - started) / 3600
    done_file.write_text(json.dumps(done, indent=1))
    for si, scenario in enumerate(scenarios):
        pooled = {name: [] for name in policies_of(variants)}
        for seed in range(seeds[scenario]):
            for name in pooled:
                pooled[name].append(done["episodes"][f"{scenario}/{name}/{seed}"])
        stats = {name: summarise(eps) for name, eps in pooled.items()}
        png = ROOT / "benchmarks" / "results" / f"{a.section}_{scenario.replace(':', '_')}.png"
        plot_curves(work, scenario, variants, seeds[scenario], png)
        learned_hours = sum(done["hours"][f"{scenario}/{variants[0]}/{seed}"] for seed in range(seeds[scenario]))
        rows = [f"| {n} | {s['return']:.1f} [{s['ci'][0]:.1f}, {s['ci'][1]:.1f}] | {100 * s['crash_free']:.0f}% | "
                f"{s['speed']:.1f} | {s['distance']:.0f} | {s['collisions_per_km']:.2f} | {s['offroad']} |"
                for n, s in stats.items()]
        sections += [f"### {scenario}", "",
                     f"{seeds[scenario]} seeds x {a.episodes} held-out episodes of {EPISODE_STEPS} ticks; "
                     "learned campaigns: "
                     f"{a.collect_steps} {PREFILL_WORDS[a.prefill_policy]} steps, {a.pretrain_updates} world-model "
                     "updates, then "
                     f"{a.rounds} rounds of {a.train_updates} updates ({a.rounds - 1} more collections of "
                     f"{a.collect_steps} learned steps), so {a.rounds * a.collect_steps} env steps and "
                     f"{a.pretrain_updates + a.rounds * a.train_updates} updates per campaign; "
                     f"{learned_hours:.2f} hours for the {seeds[scenario]} `{variants[0]}` campaigns. "
                     f"Learning curves: `benchmarks/results/{png.name}`.", "",
                     "| policy | CARLA return [95% CI] | crash-free | speed m/s | distance m | collisions/km "
                     "| off road |",
                     "|---|---|---|---|---|---|---|", *rows, ""]
        figures.update(section_figures(a.section, si, scenario, variants, stats))
    body = "\n".join([f"Ran {done['wall_hours']:.2f} hours of wall-clock in all (resumed runs add up; "
                      f"{sum(done['hours'].values()):.2f} hours summed over the tasks, {a.jobs} at a time). "
                      f"The figures are from {scenarios[0]}.", "",
                      *sections])
    write_section(a.section, "python benchmarks/driving.py " + " ".join(sys.argv[1:]), body, figures)


if __name__ == "__main__":
    main()
