//! `sf-rssm`: a thin dispatcher over the node's subcommands.
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Result, bail};
use clap::{Parser, Subcommand};
use sf_rssm_node::campaign::{CampaignOptions, campaign, format_rounds};
use sf_rssm_node::data::{dataset::Dataset, inspect, recover};
use sf_rssm_node::node::drive::{DriveOptions, RecordSettings, drive};
use sf_rssm_node::node::echo::{EchoOptions, echo};
use sf_rssm_node::policy::PolicyKind;
use sf_rssm_node::train::evaluate::{EvalOptions, evaluate, format_table};
use sf_rssm_node::train::parse_device;
use sf_rssm_node::train::trainer::{TrainOptions, train};
use sf_rssm_node::vehicle::DEFAULT_MAX_STEER;

#[derive(Parser)]
#[command(name = "sf-rssm", version, about = "ROS 2 driving node of the SF-RSSM world-model agent")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Drive the ego: answer every step of the bridge with a command, in lockstep.
    Drive {
        #[arg(long, value_enum, default_value = "scripted")]
        policy: PolicyKind,
        /// Topic namespace of the ego.
        #[arg(long, default_value = "ego")]
        role: String,
        /// Seed of the random policy.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Expected camera size; frames of another size are rejected.
        #[arg(long, default_value = "64x64")]
        image_size: String,
        /// Stop after this many steps (0: run until Ctrl-C).
        #[arg(long, default_value_t = 0)]
        max_steps: u64,
        /// Seconds without a complete step before the watchdog commands a stop.
        #[arg(long, default_value_t = 2.0)]
        stale_after: f64,
        /// Seconds between progress lines.
        #[arg(long, default_value_t = 5.0)]
        progress_every: f64,
        /// Write a JSON summary of the run here on exit.
        #[arg(long)]
        summary: Option<PathBuf>,
        /// Record every subscribed and published topic to rosbag2-compatible MCAP files in this folder.
        #[arg(long, value_name = "DIR")]
        record: Option<PathBuf>,
        /// Start a new bag file past this size (0: never).
        #[arg(long, default_value_t = 1024)]
        split_size_mb: u64,
        /// Start a new bag file after this many minutes (0: never).
        #[arg(long, default_value_t = 0.0)]
        split_minutes: f64,
        /// Seconds between chunk flushes: at most this much is lost if the node is killed.
        #[arg(long, default_value_t = 1.0)]
        flush_interval: f64,
        /// Drive with the world model and actor of this training run (a newer checkpoint is picked up live).
        #[arg(long, value_name = "RUN")]
        checkpoint: Option<PathBuf>,
        /// With --checkpoint: take the actor's mode (the default samples).
        #[arg(long)]
        greedy: bool,
        /// The steering angle [rad] of a normalised steer of 1 (recorded in bags; a checkpoint uses its run's).
        #[arg(long, default_value_t = DEFAULT_MAX_STEER)]
        max_steer: f64,
        /// Record training data: each episode draws a noise level in [0, SIGMA] (and the lane keeper a target
        /// speed), and every action gets Gaussian noise of that level (the executed action is recorded).
        #[arg(long, value_name = "SIGMA", default_value_t = 0.0)]
        action_noise: f64,
    },
    /// Train the world model offline from bags.
    Train {
        /// Bag files or folders.
        #[arg(long, required = true, num_args = 1..)]
        bags: Vec<PathBuf>,
        /// Presets (debug, cpu, small, full, no_slow, no_residual, no_cross, no_curiosity, single_scale,
        /// fast_fast) or YAML files, applied in order over configs/model/defaults.yaml.
        #[arg(long, value_delimiter = ',')]
        configs: Vec<String>,
        /// Dotted overrides applied last, e.g. --set train.steps=2000 --set model.slow_k=8.
        #[arg(long = "set")]
        overrides: Vec<String>,
        /// The run folder to create.
        #[arg(long, required_unless_present = "resume")]
        out: Option<PathBuf>,
        /// Continue the run in this folder from its last checkpoint.
        #[arg(long, conflicts_with = "out")]
        resume: Option<PathBuf>,
        /// cpu, cuda or cuda:N.
        #[arg(long, default_value = "cpu")]
        device: String,
        #[arg(long, default_value = "ego")]
        role: String,
        /// Replayed steps per step in the bags (DreamerV3's train ratio): train to
        /// ceil(ratio x steps / (batch x length)) updates instead of train.steps.
        #[arg(long)]
        train_ratio: Option<f64>,
    },
    /// Evaluate a trained world model open loop on held-out bags (image error by horizon, reward error, KL).
    EvalWm {
        /// A run folder, or a snapshot inside its checkpoints/.
        #[arg(long)]
        checkpoint: PathBuf,
        #[arg(long, required = true, num_args = 1..)]
        bags: Vec<PathBuf>,
        /// Context steps observed with the posterior before imagining.
        #[arg(long, default_value_t = 5)]
        context: usize,
        /// Imagined steps with the fast prior.
        #[arg(long, default_value_t = 50)]
        horizon: usize,
        /// Evaluation windows, spread over the bags.
        #[arg(long, default_value_t = 32)]
        windows: usize,
        /// Folder for eval.json, eval.md and openloop.png (default: RUN/eval).
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long, default_value = "cpu")]
        device: String,
        #[arg(long, default_value = "ego")]
        role: String,
    },
    /// Collect with the current policy while recording, train on all bags so far, evaluate; R rounds.
    Campaign(CampaignOptions),
    /// Inspect, validate, repair and export recorded bags.
    #[command(subcommand)]
    Bag(BagCommand),
    /// Print each message of a contract topic, like `ros2 topic echo`.
    Echo {
        topic: String,
        #[arg(long, default_value = "ego")]
        role: String,
        /// Stop after N messages (0: until Ctrl-C).
        #[arg(long, default_value_t = 0)]
        count: u64,
        /// Arrays longer than this are cut.
        #[arg(long, default_value_t = 16)]
        array_limit: usize,
        /// Fail when nothing arrives for this many seconds.
        #[arg(long)]
        timeout: Option<f64>,
    },
}

#[derive(Subcommand)]
enum BagCommand {
    /// Topics, types, counts, duration, episodes and steps of each bag.
    Info {
        #[arg(required = true)]
        files: Vec<PathBuf>,
        #[arg(long, default_value = "ego")]
        role: String,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Validate each bag against MCAP and the contract; exit 1 on any problem, one line each.
    Check {
        #[arg(required = true)]
        files: Vec<PathBuf>,
        #[arg(long, default_value = "ego")]
        role: String,
    },
    /// Rewrite a bag that was cut off mid-write into a whole one holding every complete chunk.
    Recover { input: PathBuf, output: PathBuf },
    /// Export the aligned steps of bags (files or folders) as NumPy .npy arrays.
    Export {
        #[arg(required = true)]
        bags: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "ego")]
        role: String,
    },
}

fn parse_size(text: &str) -> Result<(u32, u32)> {
    let parsed = text.split_once(['x', 'X']).and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)));
    match parsed {
        Some((w, h)) if (1..=4096).contains(&w) && (1..=4096).contains(&h) => Ok((w, h)),
        _ => bail!("--image-size {text:?} must look like 64x64"),
    }
}

fn seconds(value: f64, flag: &str) -> Result<Duration> {
    if !(value.is_finite() && value > 0.0) {
        bail!("{flag} must be a positive number of seconds, got {value}");
    }
    Ok(Duration::from_secs_f64(value))
}

fn run(cli: Cli, stop: &AtomicBool) -> Result<ExitCode> {
    match cli.command {
        Command::Drive {
            policy,
            role,
            seed,
            image_size,
            max_steps,
            stale_after,
            progress_every,
            summary,
            record,
            split_size_mb,
            split_minutes,
            flush_interval,
            checkpoint,
            greedy,
            max_steer,
            action_noise,
        } => {
            let (image_width, image_height) = parse_size(&image_size)?;
            if !(max_steer > 0.0 && max_steer <= std::f64::consts::FRAC_PI_4) {
                bail!("--max-steer must be in (0, pi/4] rad (the car's physical limit), got {max_steer}");
            }
            if !(action_noise.is_finite() && action_noise >= 0.0) {
                bail!("--action-noise must be a non-negative number, got {action_noise}");
            }
            let record = match record {
                None => None,
                Some(dir) => Some(RecordSettings {
                    dir,
                    split_bytes: split_size_mb.saturating_mul(1 << 20),
                    split_duration: if split_minutes == 0.0 {
                        Duration::ZERO
                    } else {
                        seconds(split_minutes * 60.0, "--split-minutes")?
                    },
                    flush_interval: seconds(flush_interval, "--flush-interval")?,
                }),
            };
            let options = DriveOptions {
                role,
                policy,
                seed,
                image_width,
                image_height,
                max_steps,
                stale_after: seconds(stale_after, "--stale-after")?,
                summary,
                progress_every: seconds(progress_every, "--progress-every")?,
                record,
                checkpoint,
                greedy,
                max_steer,
                action_noise,
            };
            let s = drive(options, stop)?;
            let ended: Vec<_> = s.episodes.iter().filter(|e| e.terminated || e.truncated).collect();
            let crashes = ended.iter().filter(|e| e.terminated).count();
            let mean_length = match ended.len() {
                0 => "-".to_string(),
                n => format!("{:.1}", ended.iter().map(|e| e.steps as f64).sum::<f64>() / n as f64),
            };
            println!(
                "sf-rssm drive: {} steps, {} commands, {} episodes ended ({crashes} terminated, mean length {mean_length}), \
                 control latency p50 {:.3} ms p99 {:.3} ms, {} inputs rejected, {} partial steps dropped",
                s.steps,
                s.commands,
                ended.len(),
                s.latency.p50_ms,
                s.latency.p99_ms,
                s.rejected.values().sum::<u64>(),
                s.partial_steps_dropped
            );
        }
        Command::Bag(command) => return bag_command(command),
        Command::Campaign(options) => {
            let results = campaign(&options, stop)?;
            print!("{}", format_rounds(&results));
            println!("wrote {}/rounds.csv and rounds.png", options.out.display());
        }
        Command::EvalWm { checkpoint, bags, context, horizon, windows, out, device, role } => {
            let run_dir = if checkpoint.is_dir() {
                checkpoint.clone()
            } else {
                checkpoint.parent().and_then(|p| p.parent()).map(PathBuf::from).unwrap_or_default()
            };
            let options = EvalOptions {
                out: out.unwrap_or_else(|| run_dir.join("eval")),
                checkpoint,
                bags,
                context,
                horizon,
                windows,
                device: parse_device(&device)?,
                role,
            };
            let report = evaluate(&options)?;
            print!("{}", format_table(&report));
            println!("wrote {}/eval.json, eval.md and openloop.png", options.out.display());
        }
        Command::Train { bags, configs, overrides, out, resume, device, role, train_ratio } => {
            if train_ratio.is_some_and(|r| !(r.is_finite() && r > 0.0)) {
                bail!("--train-ratio must be a positive number");
            }
            let options = TrainOptions {
                bags,
                configs,
                overrides,
                resume: resume.is_some(),
                out: resume.or(out).expect("clap requires --out or --resume"),
                device: parse_device(&device)?,
                role,
                quiet: false,
                train_ratio,
            };
            let summary = train(&options, stop)?;
            println!(
                "sf-rssm train: step {} in {}, loss {:.3} -> {:.3}, {:.2} updates/s",
                summary.steps,
                options.out.display(),
                summary.first_loss,
                summary.last_loss,
                summary.updates_per_s
            );
        }
        Command::Echo { topic, role, count, array_limit, timeout } => {
            let timeout = timeout.map(|t| seconds(t, "--timeout")).transpose()?;
            let options = EchoOptions { topic, role, count, array_limit, timeout };
            echo(&options, stop, &mut std::io::stdout().lock())?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs a bag tool. Problems with the bags themselves are reported one line each and give exit code 1;
/// errors of the tool (a folder it cannot write) come back as `Err`.
fn bag_command(command: BagCommand) -> Result<ExitCode> {
    match command {
        BagCommand::Info { files, role, json } => {
            let mut failed = 0;
            for file in &files {
                match inspect::info(file, &role) {
                    Ok(info) if json => println!("{}", serde_json::to_string_pretty(&info)?),
                    Ok(info) => print!("{}", inspect::format_info(&info)),
                    Err(e) => {
                        eprintln!("sf-rssm: error: {e}");
                        failed += 1;
                    }
                }
            }
            if failed > 0 {
                return Ok(ExitCode::FAILURE);
            }
        }
        BagCommand::Check { files, role } => {
            let mut problems = 0;
            for file in &files {
                let found = inspect::check(file, &role);
                if found.is_empty() {
                    println!("ok {}", file.display());
                }
                for line in &found {
                    eprintln!("{line}");
                }
                problems += found.len();
            }
            if problems > 0 {
                return Ok(ExitCode::FAILURE);
            }
        }
        BagCommand::Recover { input, output } => {
            let report = recover::recover(&input, &output)?;
            let how = match (&report.stopped, report.input_complete) {
                (_, true) => "the input was complete".to_string(),
                (Some(why), false) => format!("the input was cut off ({why}); its last partial chunk is lost"),
                (None, false) => "the input was cut off at a record boundary; nothing was lost".to_string(),
            };
            println!(
                "recovered {} messages on {} channels into {}: {how}",
                report.messages,
                report.channels,
                output.display()
            );
        }
        BagCommand::Export { bags, out, role } => {
            let dataset = Dataset::load(&bags, &role, None)?;
            sf_rssm_node::data::npy::export(&dataset, &out)?;
            println!(
                "exported {} steps in {} episodes ({} dropped with missing parts) to {}",
                dataset.len(),
                dataset.stats.episodes,
                dataset.stats.align.dropped_steps,
                out.display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        eprintln!("sf-rssm: cannot install the Ctrl-C handler: {e}");
    }
    match run(cli, &stop) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("sf-rssm: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
