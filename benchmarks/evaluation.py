"""The Table 1 analogue with `sf-rssm evaluate`, written to BENCHMARKS.md: baselines and learned students scored on
scenarios x camera conditions with the CARLA-style return and the driving metrics, on held-out seeds.

    .venv/bin/python benchmarks/evaluation.py [--policies scripted,random]
        [--students NAME=CAMPAIGN_{seed}[,NAME=...] --seeds 5] [--bridge-config configs/bridge/FILE.yaml]
        [--scenarios highway-fast-v0,roundabout-v0,sumo:highway-ramp] [--conditions default,hard_rain_noon | all]
        [--episodes 10] [--seed 2000000] [--jobs 1] [--section evaluation] [--work runs/bench-evaluation]

A student is one learned variant over several training seeds: `--students camera=runs/bench-driving/B/
highway-fast-v0_camera_{seed}` scores each seed's campaign (its last round's model, greedy) in every cell, and its
row pools the seeds, with a 95% bootstrap interval over seeds and then episodes (driving.py's). Every student and the
baselines drive the same bridge seeds in a cell (from 2,000,000, below which campaigns collect, or from `--seed`:
1,000,000 on are the development seeds that choices between students are made on), through the
`--bridge-config` the students were trained with. Each (student, seed) and the baselines are one `sf-rssm evaluate`
under --work, `--jobs` at a time on ROS domains of their own, so an interrupted benchmark resumes cell by cell.
The `evaluation-camera` section writes `camera_condition_worst_over_default` (the first student's worst condition
over its default, first scenario), on the held-out seeds only.
"""
import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from driving import EVAL_SEED_BASE, map_on_domains, summarise  # noqa: E402
from report import write_section  # noqa: E402
from sim_bridge.conditions import CONDITIONS  # noqa: E402
from sim_bridge.launch import BRIDGE_BIN, NODE_BIN  # noqa: E402

EPISODE_STEPS = 150
LEGEND_COLUMNS = 6
WORST_CONDITION_FIGURE = {"evaluation-camera": "camera_condition_worst_over_default"}


def evaluate(out, driver_args, a, conditions, env):
    """One `sf-rssm evaluate` into `out`; returns {(scenario, condition, policy): episodes}."""
    command = [str(a.node_bin), "evaluate", "--out", str(out), "--bridge", str(BRIDGE_BIN), *driver_args,
               "--scenarios", ",".join(a.scenarios),
               "--conditions", ",".join(conditions), "--episodes", str(a.episodes),
               "--episode-steps", str(EPISODE_STEPS), "--seed", str(a.seed),
               *(["--bridge-config", a.bridge_config] if a.bridge_config else [])]
    proc = subprocess.run(command, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed:\n{proc.stderr[-3000:]}")
    return {(s["scenario"], s["condition"], s["policy"]): json.loads((out / s["summary"]).read_text())["episodes"]
            for s in json.loads((out / "evaluation.json").read_text())}


def plot(stats, scenarios, conditions, policies, png):
    """One panel per scenario: a group of bars per condition, a bar per policy, with its interval."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(len(scenarios), 1, figsize=(11, 3.4 * len(scenarios)), squeeze=False)
    width = 0.8 / len(policies)
    colours = plt.get_cmap("tab10" if len(policies) <= 10 else "tab20")
    legend_rows = -(-len(policies) // LEGEND_COLUMNS)
    for ax, scenario in zip(axes[:, 0], scenarios):
        for i, policy in enumerate(policies):
            cells = [stats[scenario, c, policy] for c in conditions]
            means = [s["return"] for s in cells]
            errors = [[m - s["ci"][0] for m, s in zip(means, cells)], [s["ci"][1] - m for m, s in zip(means, cells)]]
            ax.bar([k + (i - (len(policies) - 1) / 2) * width for k in range(len(conditions))], means, width,
                   yerr=errors, capsize=2, label=policy, color=colours(i))
        ax.set_xticks(range(len(conditions)), conditions, fontsize=8)
        ax.set(ylabel="CARLA return", title=scenario)
        ax.set_ylim(top=ax.get_ylim()[1] * (1 + 0.2 * legend_rows))  # room for the legend above the bars
    axes[0, 0].legend(fontsize=8, ncol=min(len(policies), LEGEND_COLUMNS))
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=90)
    plt.close(fig)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policies", default="scripted,random")
    p.add_argument("--students", default="",
                   help="NAME=CAMPAIGN_DIR with {seed} in it, comma-separated (the campaign's run/ is scored)")
    p.add_argument("--seeds", type=int, default=5, help="training seeds per student: {seed} = 0 .. SEEDS-1")
    p.add_argument("--scenarios", type=lambda v: v.split(","),
                   default=["highway-fast-v0", "roundabout-v0", "sumo:highway-ramp"])
    p.add_argument("--conditions", default="default,hard_rain_noon", help="comma-separated, or all (the six)")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=EVAL_SEED_BASE,
                   help=f"the first bridge seed of every cell: held out from {EVAL_SEED_BASE:,}; "
                        "development seeds below")
    p.add_argument("--bridge-config", help="bridge settings (a YAML file) for every cell")
    p.add_argument("--jobs", type=int, default=1, help="evaluations at a time (each node on one thread then)")
    p.add_argument("--section", default="evaluation")
    p.add_argument("--node-bin", type=Path, default=NODE_BIN,
                   help="the sf-rssm build to run (default: this checkout's)")
    p.add_argument("--work", type=Path, default=ROOT / "runs" / "bench-evaluation")
    a = p.parse_args()
    conditions = list(CONDITIONS) if a.conditions == "all" else a.conditions.split(",")
    students = dict(s.split("=", 1) for s in a.students.split(",") if s)
    if any("{seed}" not in pattern for pattern in students.values()):
        p.error("each --students NAME=DIR names its seeds' campaigns with {seed}")
    work = a.work / a.section
    # (row name, evaluate arguments, out folder); the baselines drive once.
    tasks = [("", ["--policies", a.policies], work / "baselines")] if a.policies else []
    for name, pattern in students.items():
        for seed in range(a.seeds):
            run = Path(pattern.format(seed=seed)) / "run"
            tasks.append((name, ["--checkpoint", str(run)], work / f"{name}_{seed}"))

    def drive(task, env):
        name, driver_args, out = task
        cells = evaluate(out, driver_args, a, conditions, env)
        print(f"[evaluation] {out.name}: {len(cells)} cells", flush=True)
        return {(s, c, name or policy): episodes for (s, c, policy), episodes in cells.items()}

    # rows[(scenario, condition, policy)] = one episode list per seed
    rows = {}
    for cells in map_on_domains(drive, tasks, a.jobs, first_domain=180):
        for key, episodes in cells.items():
            rows.setdefault(key, []).append(episodes)
    policies = [*students, *(a.policies.split(",") if a.policies else [])]
    table = ["| scenario | condition | policy | seeds x episodes | CARLA return [95% CI] | crash-free | speed m/s | "
             "distance m | collisions/km | off road |", "|---|---|---|---|---|---|---|---|---|---|"]
    stats = {}
    for scenario in a.scenarios:
        for condition in conditions:
            for policy in policies:
                s = stats[scenario, condition, policy] = summarise(rows[scenario, condition, policy])
                table.append(
                    f"| {scenario} | {condition} | {policy} | {len(rows[scenario, condition, policy])} x "
                    f"{a.episodes} | {s['return']:.1f} [{s['ci'][0]:.1f}, {s['ci'][1]:.1f}] | "
                    f"{100 * s['crash_free']:.0f}% | {s['speed']:.1f} | {s['distance']:.0f} | "
                    f"{s['collisions_per_km']:.2f} | {s['offroad']} |")
    png = ROOT / "benchmarks" / "results" / f"{a.section}.png"
    plot(stats, a.scenarios, conditions, policies, png)
    figures = {"evaluation_scores": str(len(stats))}
    # Each student's worst condition over its default on the first scenario; the section's figure is the first's.
    worst_over_default = {}
    if "default" in conditions and len(conditions) > 1:
        for name in students:
            returns = {c: stats[a.scenarios[0], c, name]["return"] for c in conditions}
            worst = min((c for c in conditions if c != "default"), key=returns.get)
            worst_over_default[name] = (returns[worst] / returns["default"], worst)
    held_out = a.seed >= EVAL_SEED_BASE
    figure = WORST_CONDITION_FIGURE.get(a.section) if held_out else None  # never from the seeds choices are made on
    if worst_over_default and figure:
        figures[figure] = f"{next(iter(worst_over_default.values()))[0]:.3f}"
    ratios = ", ".join(f"`{n}` {ratio:.3f} ({c})" for n, (ratio, c) in worst_over_default.items())
    whose = " (the figure is the first's)" if figure else ""
    worst_words = f"Worst condition over the default, per student{whose}: {ratios}. " if worst_over_default else ""
    seed_words = ("held out: campaigns collect below them" if held_out
                  else f"development seeds, for choices; the held-out ones start at {EVAL_SEED_BASE:,}")
    steering = ("the baselines with each scenario's steering range (0.1 rad on the motorways, 0.6 elsewhere), "
                "the students with their run's")
    body = "\n".join([
        f"`sf-rssm evaluate`: {a.episodes} episodes of {EPISODE_STEPS} ticks per policy, seed and cell on the bridge "
        f"seeds from {a.seed:,} ({seed_words}), every policy on the same seeds; "
        f"{steering}; bridge settings {a.bridge_config or 'the defaults'}. "
        + "".join(f"Student `{n}`: `{pat}`, seeds 0 to {a.seeds - 1}, each campaign's last model, greedy. "
                  for n, pat in students.items())
        + "CARLA return: progress along the lane minus impulse and steering costs; the interval is a 95% bootstrap "
        f"over seeds, then episodes. {worst_words}Bars: `benchmarks/results/{png.name}`.", "", *table])
    write_section(a.section, "python benchmarks/evaluation.py " + " ".join(sys.argv[1:]), body, figures)


if __name__ == "__main__":
    main()
