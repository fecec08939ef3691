//! `sf-rssm campaign`: collect with the current policy while recording, train on every bag so far, evaluate
//! the greedy policy on held-out seeds; R rounds, resumable.
//!
//! Round 0 is the prefill: recorded bags given with `--prefill`, or a collection with `--prefill-policy`
//! (random by default; the noisy lane keeper or the expert give the world model real driving to learn from),
//! optionally followed by `--pretrain-updates` updates before imagination starts (cloning runs from the first).
//!
//! ```text
//! CAMPAIGN/bags/round_NNN/   the recordings of each collection (round_000: the prefill)
//! CAMPAIGN/run/              the training run (resumed every round; the node drives from it)
//! CAMPAIGN/rounds.csv        one row per evaluated round; rounds.png, the learning curve
//! CAMPAIGN/logs/             bridge and node output of every phase
//! ```
//! A round's phases are skipped when their result is already there, so an interrupted campaign continues.
//!
//! `rounds` keeps the table of evaluated rounds; `collectors` runs a round's parallel collection with learning.
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context as _, Result, bail};
use tch::Device;

use crate::cli::parse_device;
use crate::config::Config;
use crate::data::bag::bag_files;
use crate::data::bag_folder;
use crate::launch::{Launcher, default_bridge};
use crate::model::precision::Precision;
use crate::policy::PolicyKind;
use crate::run::{self, RunDir};
use crate::train::trainer::{TrainOptions, train};

mod collectors;
mod rounds;

use collectors::{MAX_COLLECTORS, collect_while_learning};
pub use rounds::{RoundResult, format_rounds};
use rounds::{evaluation, mean_std, plot_rounds, read_rounds, write_rounds};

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
    /// From round 1 on, collect with the greedy actor plus this exploration noise (drive --action-noise: a level
    /// per episode in [0, SIGMA]) instead of sampling the actor, so that DAgger labels the states of the driver
    /// the rounds evaluate.
    #[arg(long, value_name = "SIGMA")]
    pub collect_noise: Option<f64>,
    /// Updates on the prefill before imagination starts (behavior.start_after): the world model learns its
    /// dynamics first, while cloning the labelled steps (which needs no dynamics) runs from the first update.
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
    /// The camera's weather (default: default; sim-bridge --help lists them).
    #[arg(long)]
    pub condition: Option<String>,
    /// The camera's weather while collecting, when it differs from the evaluation's --condition: `randomized`
    /// draws a new weather every episode, so the camera student trains under many and is scored under one.
    #[arg(long)]
    pub collect_condition: Option<String>,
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
    /// What the training's batched products compute in: auto (bf16 on CUDA and on CPUs with AMX-BF16 or
    /// AVX512-BF16, else fp32), fp32 or bf16 (README "Precision").
    #[arg(long, value_enum, default_value = "auto")]
    pub precision: Precision,
    /// From round 1 on, collect with K bridge + node pairs at once, each under its own ROS namespace (/c0, /c1,
    /// ...), while the learner trains on the files they record (DreamerV3's loop: collection and training overlap
    /// at the train ratio, and the nodes hot-reload each checkpoint). Without it a round collects, then trains.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=MAX_COLLECTORS as i64))]
    pub collectors: Option<u32>,
    /// With --collectors: seconds after which a collector's node closes its bag file and starts the next, so that
    /// the learner reads what it recorded (a recording's files are one stream: splitting loses nothing).
    #[arg(long, default_value_t = 20.0)]
    pub collector_file_s: f64,
}

/// The flags every bridge of a campaign gets: its config file and the scenario settings given, under `condition`.
fn bridge_flags(o: &CampaignOptions, condition: Option<&String>) -> Vec<String> {
    let mut flags = Vec::new();
    if let Some(file) = &o.bridge_config {
        flags.extend(["--config".to_string(), file.display().to_string()]);
    }
    let settings = [
        ("--backend", o.backend.clone()),
        ("--scenario", o.scenario.clone()),
        ("--condition", condition.cloned()),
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
    let mut copies = Vec::with_capacity(files.len());
    for (i, file) in files.iter().enumerate() {
        let name = file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let target = dir.join(format!("prefill_{i:04}_{name}"));
        if std::fs::hard_link(file, &target).is_err() {
            std::fs::copy(file, &target)
                .with_context(|| format!("copying {} to {}", file.display(), target.display()))?;
        }
        copies.push(target);
    }
    // The round's folder is a rosbag2 bag like the collected rounds'.
    bag_folder::describe(dir, &copies)?;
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

/// How the later rounds collect, as the CSV names it.
fn learned_collector(options: &CampaignOptions) -> String {
    match options.collect_noise {
        Some(noise) => format!("learned greedy+noise{noise}"),
        None => "learned".into(),
    }
}

/// The node flags of a learned collection beside its checkpoint: none samples the actor.
fn learned_collection_flags(options: &CampaignOptions) -> Vec<String> {
    match options.collect_noise {
        Some(noise) => vec!["--greedy".into(), "--action-noise".into(), noise.to_string()],
        None => vec![],
    }
}

/// The options' own conflicts, before anything starts.
fn check_options(options: &CampaignOptions) -> Result<()> {
    let sets_start = options.overrides.iter().any(|o| o.trim_start().starts_with("behavior.start_after="));
    if options.pretrain_updates > 0 && sets_start {
        bail!("--pretrain-updates and --set behavior.start_after both say when imagination starts: give one");
    }
    if options.train_ratio.is_some_and(|r| !(r.is_finite() && r > 0.0)) {
        bail!("--train-ratio must be a positive number");
    }
    if options.collect_noise.is_some_and(|n| !(n.is_finite() && n >= 0.0)) {
        bail!("--collect-noise must be a non-negative number");
    }
    if !(options.collector_file_s.is_finite() && options.collector_file_s > 0.0) {
        bail!("--collector-file-s must be a positive number of seconds");
    }
    Ok(())
}

pub fn campaign(options: &CampaignOptions, stop: &AtomicBool) -> Result<Vec<RoundResult>> {
    check_options(options)?;
    if !options.bridge.exists() {
        bail!("the bridge {} does not exist: run scripts/setup.sh, or pass --bridge", options.bridge.display());
    }
    std::fs::create_dir_all(&options.out).with_context(|| format!("creating {}", options.out.display()))?;
    let evaluation_flags = bridge_flags(options, options.condition.as_ref());
    let phase = Launcher::new(&options.bridge, evaluation_flags, options.out.join("logs"), stop)?;
    let collect_condition = options.collect_condition.as_ref().or(options.condition.as_ref());
    let collecting = Launcher { bridge_flags: bridge_flags(options, collect_condition), ..phase.clone() };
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
            (_, Some(k)) => format!("{} x{k}", learned_collector(options)),
            (_, None) => learned_collector(options),
        };
        if !collected.exists() {
            let _ = std::fs::remove_dir_all(&bags);
            if round == 0 && !options.prefill.is_empty() {
                let files = copy_prefill(&options.prefill, &bags)?;
                eprintln!("[campaign] round 0: prefill of {files} recorded bag files");
            } else if let (Some(collectors), true) = (options.collectors, round > 0) {
                let train_options = train_options(options, &run, round);
                collect_while_learning(options, &collecting, &train_options, round, collectors, seeds.collect, &bags)?;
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
                    node_args.extend(learned_collection_flags(options));
                }
                eprintln!("[campaign] round {round}: collecting {} steps ({collector})", options.collect_steps);
                let bridge_args =
                    ["--seed".to_string(), seed.to_string(), "--max-steps".into(), options.collect_steps.to_string()];
                collecting.drive(&format!("round{round:03}_collect"), &node_args, &bridge_args)?;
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
        precision: options.precision,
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

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use super::*;

    fn parsed(args: &[&str]) -> CampaignOptions {
        #[derive(clap::Parser)]
        struct Command {
            #[command(flatten)]
            options: CampaignOptions,
        }
        <Command as clap::Parser>::parse_from(["campaign", "--out", "unused"].iter().chain(args)).options
    }

    /// --pretrain-updates set start_after after the user's --set, silently overriding it.
    #[test]
    fn pretraining_and_a_start_after_of_ones_own_are_refused_together() {
        let both = parsed(&["--pretrain-updates", "300", "--set", "behavior.start_after=100"]);
        let err = check_options(&both).expect_err("two settings of one thing").to_string();
        assert!(err.contains("give one"), "{err}");
        check_options(&parsed(&["--pretrain-updates", "300"])).expect("one setting");
        check_options(&parsed(&["--set", "behavior.start_after=100"])).expect("one setting");
    }

    #[test]
    fn collect_noise_makes_the_rounds_collect_greedily_with_noise_and_is_named() {
        let sampled = parsed(&[]);
        assert!(learned_collection_flags(&sampled).is_empty(), "the actor samples by default");
        assert_eq!(learned_collector(&sampled), "learned");
        let noisy = parsed(&["--collect-noise", "0.2"]);
        assert_eq!(learned_collection_flags(&noisy), ["--greedy", "--action-noise", "0.2"]);
        assert_eq!(learned_collector(&noisy), "learned greedy+noise0.2");
        check_options(&noisy).expect("a noise level");
        let err = check_options(&parsed(&["--collect-noise", "NaN"])).expect_err("not a level").to_string();
        assert!(err.contains("--collect-noise"), "{err}");
    }

    #[test]
    fn collection_can_have_a_weather_of_its_own_and_evaluation_keeps_the_campaigns() {
        let weather = |flags: Vec<String>| flags.windows(2).find(|w| w[0] == "--condition").map(|w| w[1].clone());
        let plain = parsed(&["--scenario", "highway-fast-v0"]);
        assert_eq!(weather(bridge_flags(&plain, plain.condition.as_ref())), None, "the bridge's default weather");
        let o = parsed(&["--condition", "hard_rain_noon", "--collect-condition", "randomized"]);
        assert_eq!(weather(bridge_flags(&o, o.condition.as_ref())).as_deref(), Some("hard_rain_noon"));
        assert_eq!(weather(bridge_flags(&o, o.collect_condition.as_ref())).as_deref(), Some("randomized"));
    }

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
