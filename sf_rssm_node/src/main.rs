//! `sf-rssm`: a thin dispatcher over the node's subcommands.
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Result};
use clap::{Parser, Subcommand};
use sf_rssm_node::node::drive::{drive, DriveOptions};
use sf_rssm_node::node::echo::{echo, EchoOptions};
use sf_rssm_node::policy::PolicyKind;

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
    },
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

fn run(cli: Cli, stop: &AtomicBool) -> Result<()> {
    match cli.command {
        Command::Drive { policy, role, seed, image_size, max_steps, stale_after, progress_every, summary } => {
            let (image_width, image_height) = parse_size(&image_size)?;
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
        Command::Echo { topic, role, count, array_limit, timeout } => {
            let timeout = timeout.map(|t| seconds(t, "--timeout")).transpose()?;
            let options = EchoOptions { topic, role, count, array_limit, timeout };
            echo(&options, stop, &mut std::io::stdout().lock())?;
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        eprintln!("sf-rssm: cannot install the Ctrl-C handler: {e}");
    }
    match run(cli, &stop) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("sf-rssm: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
