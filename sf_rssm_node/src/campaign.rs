//! `sf-rssm campaign`: collect with the current policy while recording, train on every bag so far, evaluate
//! the greedy policy on held-out seeds; R rounds, resumable.
//!
//! Round 0 is the prefill: recorded bags given with `--prefill`, or a collection with `--prefill-policy`
//! (random by default; the noisy lane keeper or the expert give the world model real driving to learn from),
//! optionally followed by `--pretrain-updates` world-model-only updates before behaviour learning starts.
//!
//! ```text
//! CAMPAIGN/bags/round_NNN/   the recordings of each collection (round_000: the prefill)
//! CAMPAIGN/run/              the training run (resumed every round; the node drives from it)
//! CAMPAIGN/rounds.csv        one row per evaluated round; rounds.png, the learning curve
//! CAMPAIGN/logs/             bridge and node output of every phase
//! ```
//! A round's phases are skipped when their result is already there, so an interrupted campaign continues.
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context as _, Result, anyhow, bail};
use tch::Device;

use crate::cli::parse_device;
use crate::config::Config;
use crate::data::bag::bag_files;
use crate::launch::{Launcher, default_bridge};
use crate::policy::PolicyKind;
use crate::run::{self, RunDir};
use crate::train::metrics::{self, MetricsLog};
use crate::train::trainer::{TrainOptions, train, train_while};

/// The options of `sf-rssm campaign`, as its command line takes them.
#[derive(Debug, Clone, clap::Args)]
pub struct CampaignOptions {
    /// The campaign folder (created; an existing one is continued).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 3)]
    pub rounds: u32,
    /// Environment steps collected per round (random policy in round 0).
    #[arg(long, default_value_t = 1000)]
    pub collect_steps: u64,
    /// Training updates per round.
    #[arg(long, default_value_t = 200)]
    pub train_updates: u64,
    /// Replayed steps per environment step (DreamerV3's train ratio); replaces --train-updates when given.
    #[arg(long)]
    pub train_ratio: Option<f64>,
    /// Recorded bags (files or folders) that make round 0 instead of its collection; they stay in replay.
    #[arg(long, num_args = 1.., value_name = "BAGS")]
    pub prefill: Vec<PathBuf>,
    /// The policy that collects round 0 when no --prefill is given.
    #[arg(long, value_enum, default_value = "random")]
    pub prefill_policy: PolicyKind,
    /// The largest per-episode action noise of round 0's collection (see drive --action-noise).
    #[arg(long, default_value_t = 0.0)]
    pub prefill_noise: f64,
    /// World-model-only updates on the prefill before behaviour learning starts (behavior.start_after).
    #[arg(long, default_value_t = 0)]
    pub pretrain_updates: u64,
    /// Greedy evaluation episodes per round, on held-out seeds.
    #[arg(long, default_value_t = 3)]
    pub eval_episodes: u32,
    /// Round r evaluates on the bridge seeds from EVAL_SEED + SEEDS_PER_CAMPAIGN seed + 100 r (see
    /// `bridge_seeds`). Development looks at the default; a benchmark reports on seeds it was never tuned on.
    #[arg(long, default_value_t = 1_000_000)]
    pub eval_seed: u64,
    /// A YAML file of bridge settings (configs/bridge/*.yaml); the four flags below override it.
    #[arg(long)]
    pub bridge_config: Option<PathBuf>,
    /// The bridge's simulator: highway (highway-env, the bridge's default) or sumo.
    #[arg(long)]
    pub backend: Option<String>,
    /// The bridge's scenario (default: the backend's first, highway-fast-v0 or highway-ramp).
    #[arg(long)]
    pub scenario: Option<String>,
    /// The camera's weather (default: default; sim-bridge --help lists the six).
    #[arg(long)]
    pub condition: Option<String>,
    /// Ticks per episode (the bridge's default: 150).
    #[arg(long)]
    pub episode_steps: Option<u32>,
    /// The bridge's reward: highway (highway-env's own, the bridge's default there) or carla.
    #[arg(long)]
    pub reward: Option<String>,
    /// World-model presets, as for train.
    #[arg(long, value_delimiter = ',', default_value = "cpu")]
    pub configs: Vec<String>,
    #[arg(long = "set")]
    pub overrides: Vec<String>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The bridge executable: the venv's sim-bridge of this checkout unless given.
    #[arg(long, default_value_os_t = default_bridge())]
    pub bridge: PathBuf,
    /// cpu, cuda or cuda:N
    #[arg(long, default_value = "cpu", value_parser = parse_device)]
    pub device: Device,
    /// Intra-op threads of the training phases (default: one per core this process may use; README "Threads").
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..))]
    pub threads: Option<u16>,
    /// From round 1 on, collect with K bridge + node pairs at once, each under its own ROS namespace (/c0, /c1,
    /// ...), while the learner trains on the files they record (DreamerV3's loop: collection and training overlap
    /// at the train ratio, and the nodes hot-reload each checkpoint). Without it a round collects, then trains.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=MAX_COLLECTORS as i64))]
    pub collectors: Option<u32>,
    /// With --collectors: seconds after which a collector's node closes its bag file and starts the next, so that
    /// the learner reads what it recorded (a new file also starts a new training episode).
    #[arg(long, default_value_t = 20.0)]
    pub collector_file_s: f64,
}

/// Collectors of one round play disjoint blocks of 100 bridge seeds within the round's 1000.
const MAX_COLLECTORS: u32 = 10;
const SEEDS_PER_COLLECTOR: u64 = 100;

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RoundResult {
    pub round: u32,
    /// What collected this round's data: `random`, `scripted+noise0.3`, `prefill:N files`, `learned`, ...
    pub collector: String,
    pub env_steps: u64,
    pub train_steps: u64,
    pub model: String,
    pub episodes: usize,
    /// The bridge's configured reward.
    pub return_mean: f64,
    pub return_std: f64,
    pub length_mean: f64,
    /// Episodes that ended in a collision or off the road.
    pub crashes: usize,
    /// The CARLA-style return, whatever reward the bridge trained with.
    pub carla_return_mean: f64,
    pub distance_mean_m: f64,
    pub speed_mean: f64,
    /// Wall-clock seconds of the campaign so far (collection, training and evaluation).
    pub wall_s: f64,
}

/// The flags every bridge of a campaign gets: its config file and the scenario settings given.
fn bridge_flags(o: &CampaignOptions) -> Vec<String> {
    let mut flags = Vec::new();
    if let Some(file) = &o.bridge_config {
        flags.extend(["--config".to_string(), file.display().to_string()]);
    }
    let settings = [
        ("--backend", o.backend.clone()),
        ("--scenario", o.scenario.clone()),
        ("--condition", o.condition.clone()),
        ("--episode-steps", o.episode_steps.map(|n| n.to_string())),
        ("--reward", o.reward.clone()),
    ];
    for (flag, value) in settings {
        if let Some(value) = value {
            flags.extend([flag.to_string(), value]);
        }
    }
    flags
}

fn read_rounds(path: &Path) -> Result<Vec<RoundResult>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path)?;
    let mut lines = text.lines();
    if lines.next() != Some(CSV_HEADER) {
        bail!(
            "{}: written by another version of sf-rssm (its header differs); move it away to start over",
            path.display()
        );
    }
    lines.filter(|l| !l.trim().is_empty()).map(parse_row).collect()
}

const CSV_HEADER: &str = "round,collector,env_steps,train_steps,model,episodes,return_mean,return_std,length_mean,crashes,\
carla_return_mean,distance_mean_m,speed_mean,wall_s";

fn parse_row(line: &str) -> Result<RoundResult> {
    let f: Vec<&str> = line.split(',').collect();
    let bad = || anyhow!("rounds.csv: bad row {line:?}");
    if f.len() != 14 {
        return Err(bad());
    }
    let number = |i: usize| f[i].parse::<f64>().map_err(|_| bad());
    Ok(RoundResult {
        round: f[0].parse().map_err(|_| bad())?,
        collector: f[1].to_string(),
        env_steps: f[2].parse().map_err(|_| bad())?,
        train_steps: f[3].parse().map_err(|_| bad())?,
        model: f[4].to_string(),
        episodes: f[5].parse().map_err(|_| bad())?,
        return_mean: number(6)?,
        return_std: number(7)?,
        length_mean: number(8)?,
        crashes: f[9].parse().map_err(|_| bad())?,
        carla_return_mean: number(10)?,
        distance_mean_m: number(11)?,
        speed_mean: number(12)?,
        wall_s: number(13)?,
    })
}

impl RoundResult {
    /// The row's fields in `CSV_HEADER`'s order, as the CSV and the summary table show them.
    fn fields(&self) -> [String; 14] {
        [
            self.round.to_string(),
            self.collector.clone(),
            self.env_steps.to_string(),
            self.train_steps.to_string(),
            self.model.clone(),
            self.episodes.to_string(),
            format!("{:.4}", self.return_mean),
            format!("{:.4}", self.return_std),
            format!("{:.2}", self.length_mean),
            self.crashes.to_string(),
            format!("{:.4}", self.carla_return_mean),
            format!("{:.2}", self.distance_mean_m),
            format!("{:.3}", self.speed_mean),
            format!("{:.1}", self.wall_s),
        ]
    }
}

fn write_rounds(path: &Path, rounds: &[RoundResult]) -> Result<()> {
    let mut text = format!("{CSV_HEADER}\n");
    for r in rounds {
        let _ = writeln!(text, "{}", r.fields().join(","));
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// One evaluation's episodes, from a bridge summary.
struct Evaluation {
    returns: Vec<f64>,
    lengths: Vec<f64>,
    crashes: usize,
    carla_returns: Vec<f64>,
    distances: Vec<f64>,
    speeds: Vec<f64>,
}

fn evaluation(summary: &serde_json::Value) -> Evaluation {
    let episodes = summary["episodes"].as_array().cloned().unwrap_or_default();
    let field = |key: &str| episodes.iter().filter_map(|e| e[key].as_f64()).collect::<Vec<f64>>();
    Evaluation {
        returns: field("episode_return"),
        lengths: field("length"),
        // Ended early, but not at the scenario's goal (an intersection's exit, the end of a SUMO route).
        crashes: episodes
            .iter()
            .filter(|e| e["terminated"].as_bool() == Some(true) && e["goal_reached"].as_bool() != Some(true))
            .count(),
        carla_returns: field("carla_return"),
        distances: field("distance_m"),
        speeds: field("mean_speed"),
    }
}

fn mean_std(x: &[f64]) -> (f64, f64) {
    if x.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = x.iter().sum::<f64>() / x.len() as f64;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / x.len() as f64;
    (mean, var.sqrt())
}

/// The run's config: the saved one once training has started, else the one the options resolve to.
fn run_config(options: &CampaignOptions, run: &RunDir) -> Result<Config> {
    if run.config().exists() {
        Ok(Config::from_yaml_file(&run.config())?)
    } else {
        Ok(Config::resolve(&options.configs, &options.overrides)?)
    }
}

/// Copies the prefill bags into `dir` (hard links where the file system allows), keeping their names apart.
fn copy_prefill(paths: &[PathBuf], dir: &Path) -> Result<usize> {
    let files = bag_files(paths)?;
    if files.is_empty() {
        bail!(
            "--prefill: no .mcap files in {}",
            paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    std::fs::create_dir_all(dir)?;
    for (i, file) in files.iter().enumerate() {
        let name = file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let target = dir.join(format!("prefill_{i:04}_{name}"));
        if std::fs::hard_link(file, &target).is_err() {
            std::fs::copy(file, &target)
                .with_context(|| format!("copying {} to {}", file.display(), target.display()))?;
        }
    }
    Ok(files.len())
}

/// Bridge seeds a campaign seed owns: episode i of a drive started with bridge seed S plays traffic seed S + i, so
/// each campaign seed gets a block of its own and campaigns of different seeds share no traffic, neither in what
/// they collect nor in what they are scored on (blocks stay disjoint for fewer than 10 collection rounds of fewer
/// than 1000 episodes and evaluations of at most 100 episodes).
pub const SEEDS_PER_CAMPAIGN: u64 = 10_000;

/// The first bridge seed of a round's collection and of its evaluation.
#[derive(Debug, PartialEq)]
pub struct BridgeSeeds {
    pub collect: u64,
    pub eval: u64,
}

pub fn bridge_seeds(campaign_seed: u64, eval_base: u64, round: u32) -> BridgeSeeds {
    let block = SEEDS_PER_CAMPAIGN * campaign_seed;
    BridgeSeeds { collect: block + 1000 * round as u64, eval: eval_base + block + 100 * round as u64 }
}

/// How round 0 is made, as the CSV names it.
fn prefill_collector(options: &CampaignOptions) -> String {
    let policy = format!("{:?}", options.prefill_policy).to_lowercase();
    match (options.prefill.is_empty(), options.prefill_noise > 0.0) {
        (false, _) => "prefill-bags".into(),
        (true, true) => format!("{policy}+noise{}", options.prefill_noise),
        (true, false) => policy,
    }
}

pub fn campaign(options: &CampaignOptions, stop: &AtomicBool) -> Result<Vec<RoundResult>> {
    if !options.bridge.exists() {
        bail!("the bridge {} does not exist: run scripts/setup.sh, or pass --bridge", options.bridge.display());
    }
    if options.train_ratio.is_some_and(|r| !(r.is_finite() && r > 0.0)) {
        bail!("--train-ratio must be a positive number");
    }
    if !(options.collector_file_s.is_finite() && options.collector_file_s > 0.0) {
        bail!("--collector-file-s must be a positive number of seconds");
    }
    std::fs::create_dir_all(&options.out).with_context(|| format!("creating {}", options.out.display()))?;
    let phase = Launcher::new(&options.bridge, bridge_flags(options), options.out.join("logs"), stop)?;
    let run = RunDir(options.out.join("run"));
    let max_steer = run_config(options, &run)?.action.max_steer.to_string();
    let csv = options.out.join("rounds.csv");
    let mut rounds = read_rounds(&csv)?;
    for round in 0..options.rounds {
        if rounds.iter().any(|r| r.round == round) {
            eprintln!("[campaign] round {round} already evaluated, skipping");
            continue;
        }
        let started = std::time::Instant::now();
        let seeds = bridge_seeds(options.seed, options.eval_seed, round);
        let bags = options.out.join("bags").join(format!("round_{round:03}"));
        let collected = bags.join("done");
        let collector = match (round, options.collectors) {
            (0, _) => prefill_collector(options),
            (_, Some(k)) => format!("learned x{k}"),
            (_, None) => "learned".to_string(),
        };
        if !collected.exists() {
            let _ = std::fs::remove_dir_all(&bags);
            if round == 0 && !options.prefill.is_empty() {
                let files = copy_prefill(&options.prefill, &bags)?;
                eprintln!("[campaign] round 0: prefill of {files} recorded bag files");
            } else if let (Some(collectors), true) = (options.collectors, round > 0) {
                let train_options = train_options(options, &run, round);
                collect_while_learning(options, &phase, &train_options, round, collectors, seeds.collect, &bags)?;
            } else {
                let seed = seeds.collect;
                let mut node_args =
                    vec!["--record".to_string(), bags.display().to_string(), "--seed".into(), seed.to_string()];
                if round == 0 {
                    let policy = format!("{:?}", options.prefill_policy).to_lowercase();
                    node_args.extend(["--policy".into(), policy, "--max-steer".into(), max_steer.clone()]);
                    node_args.extend(["--action-noise".into(), options.prefill_noise.to_string()]);
                } else {
                    node_args.extend(["--checkpoint".into(), run.0.display().to_string()]);
                }
                eprintln!("[campaign] round {round}: collecting {} steps ({collector})", options.collect_steps);
                let bridge_args =
                    ["--seed".to_string(), seed.to_string(), "--max-steps".into(), options.collect_steps.to_string()];
                phase.drive(&format!("round{round:03}_collect"), &node_args, &bridge_args)?;
            }
            std::fs::write(&collected, "")?;
        }
        let target = options.pretrain_updates + options.train_updates * (round as u64 + 1);
        let done = run::load_progress(&run).map(|p| p.step).unwrap_or(0);
        if options.train_ratio.is_some() || done < target {
            eprintln!(
                "[campaign] round {round}: training to {}",
                match options.train_ratio {
                    Some(ratio) => format!("a train ratio of {ratio}"),
                    None => format!("update {target}"),
                }
            );
            let mut train_options = train_options(options, &run, round);
            train_options.bags = finished_rounds(options)?;
            train_with_all_rounds(&train_options, stop)?;
        }
        eprintln!("[campaign] round {round}: evaluating the greedy policy for {} episodes", options.eval_episodes);
        let node_args = ["--checkpoint".to_string(), run.0.display().to_string(), "--greedy".into()];
        let bridge_args =
            ["--seed".to_string(), seeds.eval.to_string(), "--max-episodes".into(), options.eval_episodes.to_string()];
        let summary = phase.drive(&format!("round{round:03}_eval"), &node_args, &bridge_args)?;
        let eval = evaluation(&summary);
        let (return_mean, return_std) = mean_std(&eval.returns);
        let progress = run::load_progress(&run)?;
        let result = RoundResult {
            round,
            collector,
            env_steps: progress.env_steps,
            train_steps: progress.step,
            model: run.model_id(progress.step),
            episodes: eval.returns.len(),
            return_mean,
            return_std,
            length_mean: mean_std(&eval.lengths).0,
            crashes: eval.crashes,
            carla_return_mean: mean_std(&eval.carla_returns).0,
            distance_mean_m: mean_std(&eval.distances).0,
            speed_mean: mean_std(&eval.speeds).0,
            wall_s: rounds.last().map_or(0.0, |r| r.wall_s) + started.elapsed().as_secs_f64(),
        };
        eprintln!(
            "[campaign] round {round}: return {return_mean:.2} +- {return_std:.2} over {} episodes, {} crashes, {:.0} m per episode",
            result.episodes, result.crashes, result.distance_mean_m
        );
        rounds.push(result);
        write_rounds(&csv, &rounds)?;
        plot_rounds(&options.out, &rounds)?;
    }
    Ok(rounds)
}

/// The training of round `round` (its bags are filled in by the caller): a new run with the campaign's presets, or
/// the run resumed, to the round's target number of updates or to the train ratio.
fn train_options(options: &CampaignOptions, run: &RunDir, round: u32) -> TrainOptions {
    let resume = run.progress().exists();
    let mut overrides = if resume { vec![] } else { options.overrides.clone() };
    if !resume && options.pretrain_updates > 0 {
        overrides.push(format!("behavior.start_after={}", options.pretrain_updates));
    }
    if options.train_ratio.is_none() {
        let target = options.pretrain_updates + options.train_updates * (round as u64 + 1);
        overrides.push(format!("train.steps={target}"));
    }
    TrainOptions {
        bags: Vec::new(),
        configs: if resume { vec![] } else { options.configs.clone() },
        overrides,
        out: run.0.clone(),
        resume,
        device: options.device,
        role: "ego".into(),
        quiet: false,
        train_ratio: options.train_ratio,
        threads: options.threads.map(usize::from),
        follow: false,
    }
}

/// Bag folders hold a `done` marker file besides the MCAP files (in collector subfolders with --collectors).
fn finished_rounds(options: &CampaignOptions) -> Result<Vec<PathBuf>> {
    let mut folders: Vec<PathBuf> = std::fs::read_dir(options.out.join("bags"))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("done").exists())
        .collect();
    folders.sort();
    Ok(folders)
}

/// Trains on every finished round's bags.
fn train_with_all_rounds(train_options: &TrainOptions, stop: &AtomicBool) -> Result<()> {
    train(train_options, stop)?;
    if stop.load(Ordering::Relaxed) {
        bail!("interrupted during training; run the same command again to continue");
    }
    Ok(())
}

/// One round's collection by `collectors` bridge + node pairs at once (namespaces /c0, /c1, ..., each recording
/// into its own subfolder of `bags` and playing its own block of seeds), while the learner trains on the
/// finished rounds and on each bag file the collectors close. The nodes reload the run whenever the learner saves it.
fn collect_while_learning(
    options: &CampaignOptions,
    phase: &Launcher,
    train_options: &TrainOptions,
    round: u32,
    collectors: u32,
    first_seed: u64,
    bags: &Path,
) -> Result<()> {
    let steps_each = options.collect_steps.div_ceil(collectors as u64);
    eprintln!(
        "[campaign] round {round}: {collectors} collectors of {steps_each} steps each (learned), learning meanwhile"
    );
    let mut learner_options = train_options.clone();
    learner_options.bags = finished_rounds(options)?;
    learner_options.bags.push(bags.to_path_buf());
    learner_options.follow = true;
    let following = AtomicBool::new(true);
    // Collectors stop on the campaign's stop and when the learner fails.
    let halt = AtomicBool::new(false);
    let collecting = Launcher { stop: &halt, ..phase.clone() };
    std::thread::scope(|scope| {
        let learner = scope.spawn(|| {
            let result = train_while(&learner_options, phase.stop, &following);
            if result.is_err() {
                halt.store(true, Ordering::Relaxed);
            }
            result
        });
        let pairs: Vec<_> = (0..collectors)
            .map(|i| {
                let (name, collecting) = (format!("c{i}"), &collecting);
                let namespace = format!("/{name}");
                let seed = (first_seed + SEEDS_PER_COLLECTOR * i as u64).to_string();
                let node_args = [
                    "--record".to_string(),
                    bags.join(&name).display().to_string(),
                    "--split-minutes".into(),
                    (options.collector_file_s / 60.0).to_string(),
                    "--seed".into(),
                    seed.clone(),
                    "--checkpoint".into(),
                    train_options.out.display().to_string(),
                    "--namespace".into(),
                    namespace.clone(),
                ];
                let bridge_args = [
                    "--seed".to_string(),
                    seed,
                    "--max-steps".into(),
                    steps_each.to_string(),
                    "--namespace".into(),
                    namespace,
                ];
                scope
                    .spawn(move || collecting.drive(&format!("round{round:03}_collect_c{i}"), &node_args, &bridge_args))
            })
            .collect();
        while !pairs.iter().all(|p| p.is_finished()) {
            if phase.stop.load(Ordering::Relaxed) {
                halt.store(true, Ordering::Relaxed);
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        following.store(false, Ordering::Relaxed);
        let collected: Result<Vec<_>> =
            pairs.into_iter().map(|p| p.join().expect("a collector thread panicked")).collect();
        let learned = learner.join().expect("the learner thread panicked");
        collected?;
        learned?;
        if phase.stop.load(Ordering::Relaxed) {
            bail!("interrupted during round {round}'s collection; run the same command again to continue");
        }
        Ok(())
    })
}

fn plot_rounds(out: &Path, rounds: &[RoundResult]) -> Result<()> {
    let series = out.join("logs").join("rounds.jsonl");
    let _ = std::fs::remove_file(&series);
    let mut log = MetricsLog::open(&series)?;
    for r in rounds {
        let values = [
            ("eval_return".to_string(), r.return_mean),
            ("eval_length".to_string(), r.length_mean),
            ("env_steps".to_string(), r.env_steps as f64),
        ];
        log.write(r.round as u64, &values.into_iter().collect())?;
    }
    metrics::plot(&series, &out.join("rounds.png"), &["eval_return", "eval_length", "env_steps"])
}

/// The summary table of a campaign, in markdown: the CSV's columns.
pub fn format_rounds(rounds: &[RoundResult]) -> String {
    let columns: Vec<&str> = CSV_HEADER.split(',').collect();
    let mut out = format!("| {} |\n|{}\n", columns.join(" | "), "---|".repeat(columns.len()));
    for r in rounds {
        let _ = writeln!(out, "| {} |", r.fields().join(" | "));
    }
    out
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use super::*;

    /// Five campaign seeds of two rounds, ten episodes each: no traffic seed is collected or evaluated twice.
    #[test]
    fn campaign_seeds_share_no_traffic() {
        let (rounds, episodes, eval_base) = (2, 10, 2_000_000);
        let mut collected = HashSet::new();
        let mut evaluated = HashSet::new();
        for seed in 0..5 {
            for round in 0..rounds {
                let seeds = bridge_seeds(seed, eval_base, round);
                assert!((0..500).all(|i| collected.insert(seeds.collect + i)), "seed {seed} round {round} collects");
                assert!((0..episodes).all(|i| evaluated.insert(seeds.eval + i)), "seed {seed} round {round} evals");
            }
        }
        assert!(collected.is_disjoint(&evaluated));
        assert_eq!(bridge_seeds(1, eval_base, 1), BridgeSeeds { collect: 11_000, eval: 2_010_100 });
    }
}
