//! The command line of `sf-rssm`: one `clap::Args` struct per subcommand (the campaign's lives beside it in
//! `campaign`), with value parsers that turn sizes, durations and devices into checked values, and the
//! conversion of each into the library's options.
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, bail};

use crate::node::drive::{DriveOptions, RecordSettings};
use crate::node::echo::EchoOptions;
use crate::node::record::RecordOptions;
use crate::policy::PolicyKind;
use crate::train::evaluate::EvalOptions;
use crate::train::trainer::TrainOptions;
use crate::vehicle::DEFAULT_MAX_STEER;

/// `WIDTHxHEIGHT`, each 1 to 4096 pixels.
pub fn parse_size(text: &str) -> Result<(u32, u32), String> {
    let parsed = text.split_once(['x', 'X']).and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)));
    match parsed {
        Some((w, h)) if (1..=4096).contains(&w) && (1..=4096).contains(&h) => Ok((w, h)),
        _ => Err(format!("{text:?} must look like 64x64 (1 to 4096 pixels each)")),
    }
}

/// A positive, finite number of seconds.
pub fn parse_seconds(text: &str) -> Result<Duration, String> {
    match text.parse::<f64>() {
        Ok(value) if value.is_finite() && value > 0.0 => Ok(Duration::from_secs_f64(value)),
        _ => Err(format!("{text:?} is not a positive number of seconds")),
    }
}

/// `cpu`, `cuda` or `cuda:N`, checked against the devices this machine has.
pub fn parse_device(text: &str) -> Result<tch::Device> {
    let device = match text {
        "cpu" => tch::Device::Cpu,
        "cuda" => tch::Device::Cuda(0),
        other => match other.strip_prefix("cuda:").and_then(|n| n.parse().ok()) {
            Some(n) => tch::Device::Cuda(n),
            None => bail!("--device {text:?}: use cpu, cuda or cuda:N"),
        },
    };
    if let tch::Device::Cuda(n) = device
        && (!tch::Cuda::is_available() || n >= tch::Cuda::device_count() as usize)
    {
        bail!("--device {text}: no such CUDA device (this machine has {})", tch::Cuda::device_count());
    }
    Ok(device)
}

fn check_max_steer(max_steer: f64) -> Result<()> {
    if !(max_steer > 0.0 && max_steer <= std::f64::consts::FRAC_PI_4) {
        bail!("--max-steer must be in (0, pi/4] rad (the car's physical limit), got {max_steer}");
    }
    Ok(())
}

fn check_split_minutes(minutes: f64) -> Result<()> {
    if !(minutes.is_finite() && minutes >= 0.0) {
        bail!("--split-minutes must be a non-negative number of minutes, got {minutes}");
    }
    Ok(())
}

fn parse_namespace(text: &str) -> Result<String, String> {
    msgs::contract::check_namespace(text).map(|()| text.to_string())
}

/// Drive the ego: answer every step of the bridge with a command, in lockstep.
#[derive(Debug, clap::Args)]
pub struct DriveArgs {
    #[arg(long, value_enum, default_value = "scripted")]
    policy: PolicyKind,
    /// The ego's name in its topics (/ROLE/odom, ...).
    #[arg(long, default_value = "ego")]
    role: String,
    /// ROS namespace of every topic (e.g. /c0), so several bridge + node pairs share a ROS domain.
    #[arg(long, default_value = "", value_parser = parse_namespace)]
    namespace: String,
    /// Seed of the random policy.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Expected camera size; frames of another size are rejected.
    #[arg(long, default_value = "64x64", value_parser = parse_size)]
    image_size: (u32, u32),
    /// Stop after this many steps (0: run until Ctrl-C).
    #[arg(long, default_value_t = 0)]
    max_steps: u64,
    /// Seconds without a complete step before the watchdog commands a stop.
    #[arg(long, default_value = "2", value_parser = parse_seconds)]
    stale_after: Duration,
    /// Seconds between progress lines.
    #[arg(long, default_value = "5", value_parser = parse_seconds)]
    progress_every: Duration,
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
    #[arg(long, default_value = "1", value_parser = parse_seconds)]
    flush_interval: Duration,
    /// Serve every topic live over the Foxglove WebSocket protocol (Foxglove, Lichtblick) on [ADDR:]PORT; a port
    /// alone binds 127.0.0.1, 0 picks a free port.
    #[arg(long, value_name = "[ADDR:]PORT", value_parser = crate::node::foxglove::parse_address)]
    foxglove: Option<(String, u16)>,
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
    /// speed), and every action gets Gaussian noise of that level (the executed action is recorded); with
    /// --checkpoint, the learned actor's.
    #[arg(long, value_name = "SIGMA", default_value_t = 0.0)]
    action_noise: f64,
    /// Run the control loop and DDS under SCHED_FIFO at this priority (1-99; needs root, CAP_SYS_NICE or
    /// `ulimit -r`), so a busy machine cannot delay a step's command; refused: a warning, and it drives on.
    #[arg(long, value_name = "PRIORITY", value_parser = clap::value_parser!(i32).range(1..=99))]
    realtime_priority: Option<i32>,
}

impl TryFrom<DriveArgs> for DriveOptions {
    type Error = anyhow::Error;

    fn try_from(a: DriveArgs) -> Result<DriveOptions> {
        check_max_steer(a.max_steer)?;
        if !(a.action_noise.is_finite() && a.action_noise >= 0.0) {
            bail!("--action-noise must be a non-negative number, got {}", a.action_noise);
        }
        check_split_minutes(a.split_minutes)?;
        let record = a.record.map(|dir| RecordSettings {
            dir,
            split_bytes: a.split_size_mb.saturating_mul(1 << 20),
            split_duration: Duration::from_secs_f64(a.split_minutes * 60.0),
            flush_interval: a.flush_interval,
        });
        Ok(DriveOptions {
            role: a.role,
            namespace: a.namespace,
            policy: a.policy,
            seed: a.seed,
            image_width: a.image_size.0,
            image_height: a.image_size.1,
            max_steps: a.max_steps,
            stale_after: a.stale_after,
            summary: a.summary,
            progress_every: a.progress_every,
            record,
            foxglove: a.foxglove,
            checkpoint: a.checkpoint,
            greedy: a.greedy,
            max_steer: a.max_steer,
            action_noise: a.action_noise,
            realtime_priority: a.realtime_priority,
        })
    }
}

/// Train the world model offline from bags.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Bag files or folders.
    #[arg(long, required = true, num_args = 1..)]
    bags: Vec<PathBuf>,
    /// Presets (debug, cpu, small, full, no_slow, no_residual, no_cross, no_curiosity, single_scale, fast_fast,
    /// curiosity_l2, dynamics, wide_steer, camera, reward_only, cloning_only, pessimism, per_frame, end_to_end,
    /// no_privileged_targets, replay_value) or YAML files, applied in order over configs/model/defaults.yaml.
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
    #[arg(long, default_value = "cpu", value_parser = parse_device)]
    device: tch::Device,
    #[arg(long, default_value = "ego")]
    role: String,
    /// Replayed steps per step in the bags (DreamerV3's train ratio): train to
    /// ceil(ratio x steps / (batch x length)) updates instead of train.steps.
    #[arg(long)]
    train_ratio: Option<f64>,
    /// Intra-op threads (default: one per core this process may use; README "Threads").
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..))]
    threads: Option<u16>,
    /// What the batched products compute in: auto (bf16 on CUDA and on CPUs with AMX-BF16 or AVX512-BF16, else
    /// fp32), fp32 or bf16 (README "Precision").
    #[arg(long, value_enum, default_value = "auto")]
    precision: crate::model::precision::Precision,
    /// Keep training as collectors write new bag files into the --bags folders (complete files only), at
    /// --train-ratio, until interrupted: the learner of collectors on other processes or machines.
    #[arg(long)]
    follow: bool,
}

impl TryFrom<TrainArgs> for TrainOptions {
    type Error = anyhow::Error;

    fn try_from(a: TrainArgs) -> Result<TrainOptions> {
        if a.train_ratio.is_some_and(|r| !(r.is_finite() && r > 0.0)) {
            bail!("--train-ratio must be a positive number");
        }
        let (out, resume) = match (a.resume, a.out) {
            (Some(run), _) => (run, true),
            (None, Some(out)) => (out, false),
            (None, None) => bail!("give --out RUN for a new run or --resume RUN"),
        };
        Ok(TrainOptions {
            bags: a.bags,
            configs: a.configs,
            overrides: a.overrides,
            resume,
            out,
            device: a.device,
            role: a.role,
            quiet: false,
            train_ratio: a.train_ratio,
            threads: a.threads.map(usize::from),
            follow: a.follow,
            precision: a.precision,
        })
    }
}

/// Evaluate a trained world model open loop on held-out bags (image error by horizon, reward error, KL).
#[derive(Debug, clap::Args)]
pub struct EvalWmArgs {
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
    #[arg(long, default_value = "cpu", value_parser = parse_device)]
    device: tch::Device,
    #[arg(long, default_value = "ego")]
    role: String,
}

impl TryFrom<EvalWmArgs> for EvalOptions {
    type Error = anyhow::Error;

    fn try_from(a: EvalWmArgs) -> Result<EvalOptions> {
        let out = match a.out {
            Some(out) => out,
            None if a.checkpoint.is_dir() => a.checkpoint.join("eval"),
            // A snapshot is RUN/checkpoints/model_N.safetensors: its run is two folders up.
            None => match a.checkpoint.parent().and_then(|p| p.parent()).filter(|run| !run.as_os_str().is_empty()) {
                Some(run) => run.join("eval"),
                None => bail!("{}: not a run folder or a snapshot inside one; give --out", a.checkpoint.display()),
            },
        };
        Ok(EvalOptions {
            checkpoint: a.checkpoint,
            bags: a.bags,
            context: a.context,
            horizon: a.horizon,
            windows: a.windows,
            out,
            device: a.device,
            role: a.role,
        })
    }
}

/// Record one role's topics from the ROS graph into bags, like `ros2 bag record`: a learner's data from
/// collectors on other machines of the same ROS domain.
#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    /// The collector's role (its topics' /ROLE/odom, ...).
    #[arg(long, default_value = "ego")]
    role: String,
    /// ROS namespace of every topic (e.g. /c0), so several bridge + node pairs share a ROS domain.
    #[arg(long, default_value = "", value_parser = parse_namespace)]
    namespace: String,
    /// The folder the bag files go into (created).
    #[arg(long)]
    out: PathBuf,
    /// The collectors' steering range [rad]: their run's action.max_steer.
    #[arg(long, default_value_t = DEFAULT_MAX_STEER)]
    max_steer: f64,
    /// Start a new bag file after this many minutes, so that a following trainer reads what came so far.
    #[arg(long, default_value_t = 0.5)]
    split_minutes: f64,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long, value_parser = parse_seconds)]
    duration: Option<Duration>,
}

impl TryFrom<RecordArgs> for RecordOptions {
    type Error = anyhow::Error;

    fn try_from(a: RecordArgs) -> Result<RecordOptions> {
        check_max_steer(a.max_steer)?;
        check_split_minutes(a.split_minutes)?;
        Ok(RecordOptions {
            role: a.role,
            namespace: a.namespace,
            dir: a.out,
            max_steer: a.max_steer,
            split_duration: Duration::from_secs_f64(a.split_minutes * 60.0),
            duration: a.duration.unwrap_or_default(),
        })
    }
}

/// Print each message of a contract topic, like `ros2 topic echo`.
#[derive(Debug, clap::Args)]
pub struct EchoArgs {
    topic: String,
    #[arg(long, default_value = "ego")]
    role: String,
    /// ROS namespace of every topic (e.g. /c0), so several bridge + node pairs share a ROS domain.
    #[arg(long, default_value = "", value_parser = parse_namespace)]
    namespace: String,
    /// Stop after N messages (0: until Ctrl-C).
    #[arg(long, default_value_t = 0)]
    count: u64,
    /// Arrays longer than this are cut.
    #[arg(long, default_value_t = 16)]
    array_limit: usize,
    /// Fail when nothing arrives for this many seconds.
    #[arg(long, value_parser = parse_seconds)]
    timeout: Option<Duration>,
}

impl From<EchoArgs> for EchoOptions {
    fn from(a: EchoArgs) -> EchoOptions {
        EchoOptions {
            topic: a.topic,
            role: a.role,
            namespace: a.namespace,
            count: a.count,
            array_limit: a.array_limit,
            timeout: a.timeout,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_and_seconds_are_checked_where_they_are_parsed() {
        assert_eq!(parse_size("96x64"), Ok((96, 64)));
        assert!(parse_size("64").is_err() && parse_size("0x64").is_err() && parse_size("64x9999").is_err());
        assert_eq!(parse_seconds("0.5"), Ok(Duration::from_millis(500)));
        assert!(parse_seconds("0").is_err() && parse_seconds("nan").is_err() && parse_seconds("-1").is_err());
    }

    /// `train --help` lists the presets by hand; this keeps the list whole as presets are added.
    #[test]
    fn the_train_help_names_every_preset() {
        let command = <TrainArgs as clap::Args>::augment_args(clap::Command::new("train"));
        let configs = command.get_arguments().find(|a| a.get_id() == "configs").expect("a --configs argument");
        let help = configs.get_help().expect("its help").to_string();
        for (name, _) in crate::config::PRESETS.iter().filter(|(name, _)| *name != "defaults") {
            assert!(help.contains(name), "--configs' help lacks the {name} preset: {help}");
        }
    }
}
