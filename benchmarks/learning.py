"""Learning on highway-fast-v0: full SF-RSSM, single-scale, no-curiosity, the scripted baseline and random, at
one env-step budget, several seeds each; mean and standard deviation of the final greedy evaluation return.

    .venv/bin/python benchmarks/learning.py [--seeds 3] [--rounds 6] [--collect-steps 2000] [--train-updates 500]
                                            [--eval-episodes 10] [--work runs/bench-learning]

Each learned variant is one `sf-rssm campaign` per seed (`cpu` preset plus the variant's preset); its last round's
evaluation is the result. Scripted and random drive the same held-out evaluation seeds. With the defaults a
campaign is 12000 env steps and 3000 updates (about 30 minutes here), so the whole benchmark takes about five hours;
the run time is measured and written with the results. Every campaign lives under `--work` and is resumable, so
running the same command again after an interruption continues where it stopped.
"""
import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from report import campaign_eval_seed, write_section  # noqa: E402
from sim_bridge.launch import NODE_BIN, local_env, run_lockstep  # noqa: E402

VARIANTS = {"full": "cpu,full", "single_scale": "cpu,single_scale", "no_curiosity": "cpu,no_curiosity"}


def campaign_return(out, presets, seed, a, env):
    args = [NODE_BIN, "campaign", "--out", out, "--rounds", a.rounds, "--collect-steps", a.collect_steps,
            "--train-updates", a.train_updates, "--eval-episodes", a.eval_episodes, "--configs", presets,
            "--seed", seed]
    subprocess.run([str(x) for x in args], env=env, check=True, capture_output=True)
    last = (Path(out) / "rounds.csv").read_text().strip().splitlines()[-1].split(",")
    return float(last[5])


def baseline_return(out_dir, policy, seed, a, env):
    eval_seed = campaign_eval_seed(1_000_000, seed, a.rounds - 1)  # the campaign's default --eval-seed
    run = run_lockstep(env, out_dir, policy, ["--seed", str(eval_seed), "--max-episodes", str(a.eval_episodes),
                                          "--episode-steps", "150"], node_args=["--seed", str(seed)],
                       name=f"{policy}{seed}")
    return statistics.mean(e["episode_return"] for e in run.bridge["episodes"])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--collect-steps", type=int, default=2000)
    p.add_argument("--train-updates", type=int, default=500)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--work", type=Path, default=ROOT / "runs" / "bench-learning",
                   help="campaigns and finished results, kept so that a rerun resumes")
    a = p.parse_args()
    work = a.work / f"r{a.rounds}_n{a.collect_steps}_m{a.train_updates}_e{a.eval_episodes}"
    work.mkdir(parents=True, exist_ok=True)
    # Finished results and the hours spent on them survive an interruption.
    done_file = work / "results.json"
    done = json.loads(done_file.read_text()) if done_file.exists() else {"hours": 0.0, "returns": {}}
    start = time.monotonic()
    results = {name: [] for name in [*VARIANTS, "scripted", "random"]}
    for seed in range(a.seeds):
        env = local_env(190 + seed)
        for name in results:
            key = f"{name}_{seed}"
            if key not in done["returns"]:
                if name in VARIANTS:
                    done["returns"][key] = campaign_return(work / key, VARIANTS[name], seed, a, env)
                else:
                    done["returns"][key] = baseline_return(work, name, seed, a, env)
                done["hours"] += (time.monotonic() - start) / 3600
                start = time.monotonic()
                done_file.write_text(json.dumps(done, indent=1))
            results[name].append(done["returns"][key])
            print(name, seed, results[name][-1], flush=True)
    hours = done["hours"]
    stats = {k: (statistics.mean(v), statistics.pstdev(v)) for k, v in results.items()}
    rows = [f"| {k} | {m:.2f} | {s:.2f} | {', '.join(f'{x:.2f}' for x in results[k])} |" for k, (m, s) in stats.items()]
    body = "\n".join([
        f"highway-fast-v0, {a.seeds} seeds, {a.rounds} rounds x {a.collect_steps} env steps "
        f"({a.rounds * a.collect_steps} per campaign) and {a.train_updates} updates per round, greedy evaluation on "
        f"{a.eval_episodes} held-out episodes after the last round. Ran {hours:.2f} hours.",
        "",
        "| policy | mean return | std | per seed |",
        "|---|---|---|---|",
        *rows,
    ])
    write_section("learning", "python benchmarks/learning.py " + " ".join(sys.argv[1:]), body, {
        "return_sf_over_single": f"{stats['full'][0] / stats['single_scale'][0]:.3f}",
        "return_sf_over_random": f"{stats['full'][0] / stats['random'][0]:.3f}",
    })


if __name__ == "__main__":
    main()
