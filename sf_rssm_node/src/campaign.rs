//! `sf-rssm campaign`: collect with the current policy while recording, train on every bag so far, evaluate
//! the greedy policy on held-out seeds; R rounds, resumable.
//!
//! ```text
//! CAMPAIGN/bags/round_NNN/   the recordings of each collection
//! CAMPAIGN/run/              the training run (resumed every round; the node drives from it)
//! CAMPAIGN/rounds.csv        one row per evaluated round; rounds.png, the learning curve
//! CAMPAIGN/logs/             bridge and node output of every phase
//! ```
//! A round's phases are skipped when their result is already there, so an interrupted campaign continues.
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{anyhow, bail, Context as _, Result};
use tch::Device;

use crate::train::checkpoint::{self, RunDir};
use crate::train::metrics::{self, MetricsLog};
use crate::train::parse_device;
use crate::train::trainer::{train, TrainOptions};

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
    /// Greedy evaluation episodes per round, on held-out seeds.
    #[arg(long, default_value_t = 3)]
    pub eval_episodes: u32,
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
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RoundResult {
    pub round: u32,
    pub env_steps: u64,
    pub train_steps: u64,
    pub model: String,
    pub episodes: usize,
    pub return_mean: f64,
    pub return_std: f64,
    pub length_mean: f64,
    pub crashes: usize,
}

/// The venv's `sim-bridge` beside this checkout's `target/release/sf-rssm`.
pub fn default_bridge() -> PathBuf {
    let exe = std::env::current_exe().unwrap_or_default();
    let root = exe.ancestors().nth(3).map(Path::to_path_buf).unwrap_or_default();
    root.join(".venv").join("bin").join("sim-bridge")
}

struct Phase<'a> {
    options: &'a CampaignOptions,
    stop: &'a AtomicBool,
}

fn interrupt(child: &mut Child) {
    // Safety: sending SIGINT to our own child process.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGINT);
    }
}

impl Phase<'_> {
    fn log(&self, name: &str) -> Result<std::fs::File> {
        let dir = self.options.out.join("logs");
        std::fs::create_dir_all(&dir)?;
        std::fs::File::create(dir.join(name)).with_context(|| format!("creating the log {name}"))
    }

    /// Runs the node with `node_args` against a lockstep bridge with `bridge_args`; returns the bridge summary.
    fn drive(&self, name: &str, node_args: &[String], bridge_args: &[String]) -> Result<serde_json::Value> {
        let o = self.options;
        let summary = o.out.join("logs").join(format!("{name}_bridge.json"));
        let exe = std::env::current_exe().context("finding sf-rssm itself")?;
        let node_log = self.log(&format!("{name}_node.log"))?;
        let mut node = Command::new(&exe)
            .arg("drive")
            .args(node_args)
            .stdout(node_log.try_clone()?)
            .stderr(node_log)
            .spawn()
            .context("starting sf-rssm drive")?;
        let bridge_log = self.log(&format!("{name}_bridge.log"))?;
        let mut bridge = Command::new(&o.bridge);
        if let Some(file) = &o.bridge_config {
            bridge.arg("--config").arg(file);
        }
        let settings = [
            ("--backend", o.backend.clone()),
            ("--scenario", o.scenario.clone()),
            ("--condition", o.condition.clone()),
            ("--episode-steps", o.episode_steps.map(|n| n.to_string())),
        ];
        for (flag, value) in settings {
            if let Some(value) = value {
                bridge.args([flag, &value]);
            }
        }
        let bridge = bridge
            .args(bridge_args)
            .arg("--summary")
            .arg(&summary)
            .stdin(Stdio::null())
            .stdout(bridge_log.try_clone()?)
            .stderr(bridge_log)
            .spawn()
            .with_context(|| format!("starting the bridge {}", o.bridge.display()));
        let result = bridge.and_then(|mut bridge| loop {
            if self.stop.load(Ordering::Relaxed) {
                interrupt(&mut bridge);
            }
            if let Some(status) = bridge.try_wait()? {
                break Ok(status);
            }
            std::thread::sleep(Duration::from_millis(100));
        });
        interrupt(&mut node);
        let node_status = node.wait()?;
        let status = result?;
        if self.stop.load(Ordering::Relaxed) {
            bail!("interrupted during {name}; run the same command again to continue");
        }
        if !status.success() {
            bail!("the bridge failed in {name} ({status}); see {}", o.out.join("logs").display());
        }
        if !node_status.success() {
            bail!("the node failed in {name} ({node_status}); see {}", o.out.join("logs").display());
        }
        let text = std::fs::read_to_string(&summary)?;
        serde_json::from_str(&text).map_err(|e| anyhow!("{}: {e}", summary.display()))
    }
}

fn read_rounds(path: &Path) -> Result<Vec<RoundResult>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path)?;
    text.lines().skip(1).filter(|l| !l.trim().is_empty()).map(parse_row).collect()
}

const CSV_HEADER: &str = "round,env_steps,train_steps,model,episodes,return_mean,return_std,length_mean,crashes";

fn parse_row(line: &str) -> Result<RoundResult> {
    let f: Vec<&str> = line.split(',').collect();
    let bad = || anyhow!("rounds.csv: bad row {line:?}");
    if f.len() != 9 {
        return Err(bad());
    }
    Ok(RoundResult {
        round: f[0].parse().map_err(|_| bad())?,
        env_steps: f[1].parse().map_err(|_| bad())?,
        train_steps: f[2].parse().map_err(|_| bad())?,
        model: f[3].to_string(),
        episodes: f[4].parse().map_err(|_| bad())?,
        return_mean: f[5].parse().map_err(|_| bad())?,
        return_std: f[6].parse().map_err(|_| bad())?,
        length_mean: f[7].parse().map_err(|_| bad())?,
        crashes: f[8].parse().map_err(|_| bad())?,
    })
}

fn write_rounds(path: &Path, rounds: &[RoundResult]) -> Result<()> {
    let mut text = format!("{CSV_HEADER}\n");
    for r in rounds {
        let _ = writeln!(
            text,
            "{},{},{},{},{},{:.4},{:.4},{:.2},{}",
            r.round, r.env_steps, r.train_steps, r.model, r.episodes, r.return_mean, r.return_std, r.length_mean, r.crashes
        );
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Episode returns and lengths from a bridge summary.
fn evaluation(summary: &serde_json::Value) -> (Vec<f64>, Vec<f64>, usize) {
    let episodes = summary["episodes"].as_array().cloned().unwrap_or_default();
    let returns = episodes.iter().filter_map(|e| e["episode_return"].as_f64()).collect();
    let lengths = episodes.iter().filter_map(|e| e["length"].as_f64()).collect();
    let crashes = episodes.iter().filter(|e| e["terminated"].as_bool() == Some(true)).count();
    (returns, lengths, crashes)
}

fn mean_std(x: &[f64]) -> (f64, f64) {
    if x.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = x.iter().sum::<f64>() / x.len() as f64;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / x.len() as f64;
    (mean, var.sqrt())
}

pub fn campaign(options: &CampaignOptions, stop: &AtomicBool) -> Result<Vec<RoundResult>> {
    if !options.bridge.exists() {
        bail!("the bridge {} does not exist: run scripts/setup.sh, or pass --bridge", options.bridge.display());
    }
    std::fs::create_dir_all(&options.out).with_context(|| format!("creating {}", options.out.display()))?;
    let phase = Phase { options, stop };
    let run = RunDir(options.out.join("run"));
    let csv = options.out.join("rounds.csv");
    let mut rounds = read_rounds(&csv)?;
    for round in 0..options.rounds {
        if rounds.iter().any(|r| r.round == round) {
            eprintln!("[campaign] round {round} already evaluated, skipping");
            continue;
        }
        let bags = options.out.join("bags").join(format!("round_{round:03}"));
        let collected = bags.join("done");
        if !collected.exists() {
            let _ = std::fs::remove_dir_all(&bags);
            let seed = options.seed + 1000 * round as u64;
            let mut node_args = vec!["--record".to_string(), bags.display().to_string(), "--seed".into(), seed.to_string()];
            if round == 0 {
                node_args.extend(["--policy".into(), "random".into()]);
            } else {
                node_args.extend(["--checkpoint".into(), run.0.display().to_string()]);
            }
            eprintln!("[campaign] round {round}: collecting {} steps ({})", options.collect_steps, if round == 0 { "random" } else { "learned policy" });
            let bridge_args = ["--seed".to_string(), seed.to_string(), "--max-steps".into(), options.collect_steps.to_string()];
            phase.drive(&format!("round{round:03}_collect"), &node_args, &bridge_args)?;
            std::fs::write(&collected, "")?;
        }
        let target = options.train_updates * (round as u64 + 1);
        let done = checkpoint::load_progress(&run).map(|p| p.step).unwrap_or(0);
        if done < target {
            eprintln!("[campaign] round {round}: training to update {target}");
            let mut overrides = options.overrides.clone();
            overrides.push(format!("train.steps={target}"));
            let resume = run.progress().exists();
            let train_options = TrainOptions {
                bags: Vec::new(), // every finished round's folder, filled in below
                configs: if resume { vec![] } else { options.configs.clone() },
                overrides: if resume { vec![format!("train.steps={target}")] } else { overrides },
                out: run.0.clone(),
                resume,
                device: options.device,
                role: "ego".into(),
                quiet: false,
            };
            train_with_all_rounds(&train_options, options, stop)?;
        }
        eprintln!("[campaign] round {round}: evaluating the greedy policy for {} episodes", options.eval_episodes);
        let eval_seed = 1_000_000 + options.seed + 100 * round as u64;
        let node_args = ["--checkpoint".to_string(), run.0.display().to_string(), "--greedy".into()];
        let bridge_args = ["--seed".to_string(), eval_seed.to_string(), "--max-episodes".into(), options.eval_episodes.to_string()];
        let summary = phase.drive(&format!("round{round:03}_eval"), &node_args, &bridge_args)?;
        let (returns, lengths, crashes) = evaluation(&summary);
        let (return_mean, return_std) = mean_std(&returns);
        let progress = checkpoint::load_progress(&run)?;
        let result = RoundResult {
            round,
            env_steps: progress.env_steps,
            train_steps: progress.step,
            model: run.model_id(progress.step),
            episodes: returns.len(),
            return_mean,
            return_std,
            length_mean: mean_std(&lengths).0,
            crashes,
        };
        eprintln!("[campaign] round {round}: return {return_mean:.2} +- {return_std:.2} over {} episodes, {crashes} crashes", result.episodes);
        rounds.push(result);
        write_rounds(&csv, &rounds)?;
        plot_rounds(&options.out, &rounds)?;
    }
    Ok(rounds)
}

/// Bag folders hold a `done` marker file besides the MCAP files; training reads every round's folder.
fn train_with_all_rounds(train_options: &TrainOptions, options: &CampaignOptions, stop: &AtomicBool) -> Result<()> {
    let mut folders: Vec<PathBuf> = std::fs::read_dir(options.out.join("bags"))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("done").exists())
        .collect();
    folders.sort();
    let mut t = train_options.clone();
    t.bags = folders;
    train(&t, stop)?;
    if stop.load(Ordering::Relaxed) {
        bail!("interrupted during training; run the same command again to continue");
    }
    Ok(())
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

/// The summary table of a campaign, in markdown.
pub fn format_rounds(rounds: &[RoundResult]) -> String {
    let mut out = String::from("| round | env steps | updates | model | episodes | return | length | crashes |\n|---|---|---|---|---|---|---|---|\n");
    for r in rounds {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {:.2} +- {:.2} | {:.1} | {} |",
            r.round, r.env_steps, r.train_steps, r.model, r.episodes, r.return_mean, r.return_std, r.length_mean, r.crashes
        );
    }
    out
}
