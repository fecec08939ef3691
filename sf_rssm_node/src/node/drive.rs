//! `sf-rssm drive`: its options, its summary, and the start of the lockstep control loop (`control_loop`).
//!
//! `drive` loads the policy, starts the recorder and the Foxglove viewer where asked, raises the control thread
//! to SCHED_FIFO where asked, wires the DDS topics, and hands them all to the loop.
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::Result;
use serde::Serialize;

use super::control_loop::Driver;
use super::diagnostics::{EpisodeSummary, LatencySummary};
use super::foxglove::Viewer;
use super::recorder::{Recorder, RecorderOptions};
use super::ros;
use super::topics::Topics;
use super::wiring::wire;
use crate::data::{MAX_STEER_KEY, NAMESPACE_KEY};
use crate::policy::{LearnedPolicy, Policy, PolicyKind, make_policy};
use crate::realtime;
use crate::vehicle::VehicleLimits;

#[derive(Debug, Clone)]
pub struct DriveOptions {
    pub role: String,
    /// ROS namespace of every topic; empty: the contract's names.
    pub namespace: String,
    pub policy: PolicyKind,
    pub seed: u64,
    pub image_width: u32,
    pub image_height: u32,
    /// Stop after this many steps; 0 runs until interrupted.
    pub max_steps: u64,
    pub stale_after: Duration,
    pub summary: Option<PathBuf>,
    pub progress_every: Duration,
    /// Record every topic to MCAP files in this folder.
    pub record: Option<RecordSettings>,
    /// Serve every topic over the Foxglove WebSocket protocol on this host and port.
    pub foxglove: Option<(String, u16)>,
    /// Drive with the world model and actor of this training run (overrides `policy`).
    pub checkpoint: Option<PathBuf>,
    /// With a checkpoint: the actor's mode instead of a sample.
    pub greedy: bool,
    /// The steering angle [rad] of a normalised steer of 1; a checkpoint brings its run's own.
    pub max_steer: f64,
    /// The scripted lane keeper's largest per-episode action noise (0: none).
    pub action_noise: f64,
    /// SCHED_FIFO priority of the control loop and the DDS threads (`realtime`); None: the ordinary policy.
    pub realtime_priority: Option<i32>,
}

#[derive(Debug, Clone)]
pub struct RecordSettings {
    pub dir: PathBuf,
    pub split_bytes: u64,
    pub split_duration: Duration,
    pub flush_interval: Duration,
}

#[derive(Debug, Serialize)]
pub struct DriveSummary {
    pub policy: String,
    pub steps: u64,
    pub commands: u64,
    pub stop_commands: u64,
    pub watchdog_trips: u64,
    pub rejected: BTreeMap<&'static str, u64>,
    pub partial_steps_dropped: u64,
    pub late_parts: u64,
    pub publish_errors: u64,
    pub sim_restarts: u64,
    /// Complete steps skipped for a newer one (the node fell behind a free-running bridge).
    pub stale_steps_skipped: u64,
    /// Over the steps after the first (steady state); the first step's is `first_step_latency_ms` (start-up).
    pub latency: LatencySummary,
    pub first_step_latency_ms: Option<f64>,
    pub episodes: Vec<EpisodeSummary>,
    pub wall_s: f64,
    pub recorded_messages: u64,
    pub record_dropped: u64,
    pub record_errors: u64,
    pub bags: Vec<PathBuf>,
    /// Messages sent to Foxglove viewers, and those the viewer queue dropped.
    pub viewer_sent: u64,
    pub viewer_dropped: u64,
    /// The SCHED_FIFO priority the control loop ran at (None: the ordinary policy, asked for or not).
    pub realtime_priority: Option<i32>,
}

impl DriveSummary {
    /// One line for the terminal: steps, episodes and how they ended, latency, what was rejected or dropped.
    pub fn one_line(&self) -> String {
        let ended: Vec<_> = self.episodes.iter().filter(|e| e.terminated || e.truncated).collect();
        let crashes = ended.iter().filter(|e| e.terminated).count();
        let mean_length = match ended.len() {
            0 => "-".to_string(),
            n => format!("{:.1}", ended.iter().map(|e| e.steps as f64).sum::<f64>() / n as f64),
        };
        format!(
            "{} steps, {} commands, {} episodes ended ({crashes} terminated, mean length {mean_length}), control \
             latency p50 {:.3} ms p99 {:.3} ms, {} inputs rejected, {} partial steps dropped",
            self.steps,
            self.commands,
            ended.len(),
            self.latency.p50_ms,
            self.latency.p99_ms,
            self.rejected.values().sum::<u64>(),
            self.partial_steps_dropped
        )
    }
}

pub fn drive(mut options: DriveOptions, stop: &AtomicBool) -> Result<DriveSummary> {
    let topics = Topics::in_namespace(&options.namespace, &options.role);
    let policy: Box<dyn Policy> = match &options.checkpoint {
        Some(run) => {
            let learned =
                LearnedPolicy::load(run, options.greedy)?.with_action_noise(options.action_noise, options.seed);
            // The camera size and the steering range come from the model's config, never from a flag that
            // could disagree.
            (options.image_width, options.image_height) = (learned.image_size(), learned.image_size());
            options.max_steer = learned.max_steer();
            Box::new(learned)
        }
        None => make_policy(
            options.policy,
            options.seed,
            VehicleLimits::with_max_steer(options.max_steer),
            options.action_noise,
        ),
    };
    // The recorder's and the viewer's threads start before the control thread is raised, so they stay ordinary.
    let recorder = match &options.record {
        None => None,
        Some(settings) => Some(start_recorder(settings, &topics, &options, policy.as_ref())?),
    };
    let viewer = match &options.foxglove {
        None => None,
        Some((host, port)) => {
            let viewer = Viewer::start(host, *port, &topics.all())?;
            eprintln!("[sf-rssm] serving Foxglove on ws://{host}:{} (open it in Foxglove or Lichtblick)", viewer.port);
            Some(viewer)
        }
    };
    let realtime_priority = options.realtime_priority.filter(|&priority| match realtime::enter_fifo(priority) {
        Ok(()) => {
            eprintln!("[sf-rssm] control loop and DDS under SCHED_FIFO at priority {priority}");
            true
        }
        Err(e) => {
            eprintln!("[sf-rssm] warning: cannot run under SCHED_FIFO at priority {priority} ({e}); driving without");
            false
        }
    });
    // The node must outlive its subscriptions and publishers: it is held until the loop ends. Its DDS threads
    // start here, with the control thread's policy.
    let (_node, inputs, outputs, mut poll) = wire(&topics)?;
    eprintln!(
        "[sf-rssm] driving with policy {} on ROS_DOMAIN_ID {}: {} -> {}",
        policy.name(),
        ros::domain_id()?,
        topics.camera,
        topics.cmd_vel
    );
    Driver::new(options, policy, topics, recorder, viewer, realtime_priority).run(&mut poll, &inputs, &outputs, stop)
}

/// Starts recording every contract topic, with what a trainer needs to know about the run in the metadata.
fn start_recorder(
    settings: &RecordSettings,
    topics: &Topics,
    options: &DriveOptions,
    policy: &dyn Policy,
) -> Result<Recorder> {
    let metadata = BTreeMap::from([
        ("sf_rssm_version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
        ("policy".to_string(), policy.name().to_string()),
        ("checkpoint".to_string(), policy.model_id()),
        ("role".to_string(), options.role.clone()),
        (NAMESPACE_KEY.to_string(), options.namespace.clone()),
        ("ros_domain_id".to_string(), ros::domain_id()?.to_string()),
        (MAX_STEER_KEY.to_string(), options.max_steer.to_string()),
        ("action_noise".to_string(), options.action_noise.to_string()),
    ]);
    let recorder = Recorder::start(RecorderOptions {
        dir: settings.dir.clone(),
        topics: topics.all(),
        split_bytes: settings.split_bytes,
        split_duration: settings.split_duration,
        flush_interval: settings.flush_interval,
        metadata,
    })?;
    eprintln!("[sf-rssm] recording every topic to {}", settings.dir.display());
    Ok(recorder)
}
