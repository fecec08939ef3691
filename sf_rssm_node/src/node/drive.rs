//! `sf-rssm drive`: the lockstep control loop.
//!
//! One thread, one mio poll over the input subscriptions. Each wake drains every input, validates it
//! (`observation`), feeds the assembler, and answers each completed step at once: the policy acts, and
//! `/ego/cmd_vel` and `/sf_rssm/action` go out stamped like the observation. Diagnostics go out once a second
//! of wall time; the watchdog commands a stop when complete steps stop arriving.
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context as _, Result};
use msgs::RosMessage;
use msgs::builtin_interfaces::Time;
use msgs::diagnostic_msgs::DiagnosticArray;
use msgs::std_msgs::Float32;
use ros2_client::Publisher;
use ros2_client::dds::rustdds::mio1::{Events, Poll};
use serde::Serialize;

use super::assembler::{Assembled, Part, StepAssembler};
use super::diagnostics::{EpisodeSummary, LatencySummary, NodeStats};
use super::foxglove::Viewer;
use super::outgoing;
use super::recorder::{Recorder, RecorderOptions};
use super::ros;
use super::topics::Topics;
use super::watchdog::{Watchdog, WatchdogState};
use super::wiring::{Inputs, Outputs, take_all, wire};
use crate::data::{MAX_STEER_KEY, NAMESPACE_KEY};
use crate::observation::{Reject, validate_image, validate_odometry, validate_status};
use crate::policy::{LearnedPolicy, Policy, PolicyKind, make_policy};
use crate::realtime;
use crate::steps::EpisodeStarts;
use crate::vehicle::{Action, DriveCommand, VehicleLimits};

/// Used when the bridge's status carries no `dt`.
const DEFAULT_DT: f64 = 0.2;
/// How far ahead of the sim time the node knows (the latest `/clock`, or the newest step it answered where a
/// best-effort `/clock` message was lost) a part's stamp may be: a part can overtake its tick's `/clock` message
/// (another topic) by a tick or so, never by a second.
const AHEAD_OF_CLOCK_NS: i64 = 1_000_000_000;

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
    pub latency: LatencySummary,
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

/// Everything the loop mutates, apart from DDS handles.
struct Driver {
    options: DriveOptions,
    policy: Box<dyn Policy>,
    limits: VehicleLimits,
    assembler: StepAssembler,
    /// The dataset's episode rule, so the policy's state resets where training's episodes start.
    episode_starts: EpisodeStarts,
    watchdog: Watchdog,
    stats: NodeStats,
    /// The latest `/clock`, and whether one has come: a simulator without /clock is not held to it.
    clock: Time,
    clock_seen: bool,
    /// The stamp of the newest step answered.
    newest_step: Time,
    frame_id: String,
    /// The latest (curiosity, branch distance) of a learned policy, for diagnostics.
    insight: Option<(f32, f32)>,
    topics: Topics,
    recorder: Option<Recorder>,
    viewer: Option<Viewer>,
    realtime_priority: Option<i32>,
}

pub fn drive(mut options: DriveOptions, stop: &AtomicBool) -> Result<DriveSummary> {
    let topics = Topics::in_namespace(&options.namespace, &options.role);
    let policy: Box<dyn Policy> = match &options.checkpoint {
        Some(run) => {
            let learned = LearnedPolicy::load(run, options.greedy)?;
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
    let mut driver = Driver {
        policy,
        topics: topics.clone(),
        recorder,
        viewer,
        limits: VehicleLimits::with_max_steer(options.max_steer),
        assembler: StepAssembler::default(),
        episode_starts: EpisodeStarts::default(),
        watchdog: Watchdog::new(options.stale_after),
        stats: NodeStats::default(),
        clock: Time::default(),
        clock_seen: false,
        newest_step: Time::default(),
        frame_id: options.role.clone(),
        insight: None,
        realtime_priority,
        options,
    };
    eprintln!(
        "[sf-rssm] driving with policy {} on ROS_DOMAIN_ID {}: {} -> {}",
        driver.policy.name(),
        ros::domain_id()?,
        topics.camera,
        topics.cmd_vel
    );
    driver.run(&mut poll, &inputs, &outputs, stop)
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

impl Driver {
    fn run(&mut self, poll: &mut Poll, inputs: &Inputs, outputs: &Outputs, stop: &AtomicBool) -> Result<DriveSummary> {
        let started = Instant::now();
        let mut events = Events::with_capacity(16);
        let mut next_diagnostics = Instant::now();
        let mut next_progress = Instant::now() + self.options.progress_every;
        let mut rejected_at_last_diagnostics = 0;
        while !stop.load(Ordering::Relaxed) && !self.done() {
            let now = Instant::now();
            let timeout = next_diagnostics.saturating_duration_since(now).min(Duration::from_millis(50));
            ros::poll_events(poll, &mut events, timeout).context("polling the subscriptions")?;
            let steps_before = self.stats.steps;
            self.drain_inputs(inputs, outputs);
            let now = Instant::now();
            if self.watchdog.check(now) {
                eprintln!(
                    "[sf-rssm] watchdog: no complete step for {:.1} s, commanding stop",
                    self.options.stale_after.as_secs_f64()
                );
                self.publish_stop(outputs);
            }
            if now >= next_diagnostics {
                if self.watchdog.state() == WatchdogState::Stale {
                    self.publish_stop(outputs);
                }
                let rejected = self.stats.rejected_total();
                let msg = self.diagnostics_message(rejected > rejected_at_last_diagnostics);
                rejected_at_last_diagnostics = rejected;
                let topic = self.topics.diagnostics.clone();
                self.emit(&outputs.diagnostics, &topic, self.clock, msg);
                next_diagnostics = now + Duration::from_secs(1);
            }
            if now >= next_progress {
                self.print_progress();
                next_progress = now + self.options.progress_every;
            }
            let step_answered = self.stats.steps > steps_before;
            if let Some(recorder) = &self.recorder {
                recorder.hand_over(step_answered);
            }
            if let Some(viewer) = &self.viewer {
                viewer.hand_over(step_answered);
            }
        }
        let mut summary = self.summary(started.elapsed());
        if let Some(recorder) = self.recorder.take() {
            let stats = recorder.stats.clone();
            summary.bags = recorder.finish()?;
            summary.recorded_messages = stats.written.load(Ordering::Relaxed);
            summary.record_dropped = stats.dropped.load(Ordering::Relaxed);
            summary.record_errors = stats.errors.load(Ordering::Relaxed);
        }
        if let Some(viewer) = self.viewer.take() {
            let stats = viewer.stats.clone();
            drop(viewer); // hands over what it holds and drains the queue
            summary.viewer_sent = stats.sent.load(Ordering::Relaxed);
            summary.viewer_dropped = stats.dropped.load(Ordering::Relaxed);
        }
        if let Some(path) = &self.options.summary {
            std::fs::write(path, serde_json::to_string_pretty(&summary)?)
                .with_context(|| format!("writing the summary to {}", path.display()))?;
        }
        Ok(summary)
    }

    /// The once-a-second `/sf_rssm/diagnostics`, with the learned policy's and the recorder's figures.
    fn diagnostics_message(&self, rejected_recently: bool) -> DiagnosticArray {
        let mut extra = Vec::new();
        if let Some((curiosity, distance)) = self.insight {
            extra.push(("curiosity".to_string(), format!("{curiosity:.6}")));
            extra.push(("branch_distance".to_string(), format!("{distance:.6}")));
        }
        if let Some(recorder) = &self.recorder {
            let s = &recorder.stats;
            for (key, counter) in [
                ("record_written", &s.written),
                ("record_dropped", &*s.dropped),
                ("record_errors", &s.errors),
                ("record_files", &s.files),
            ] {
                extra.push((key.to_string(), counter.load(Ordering::Relaxed).to_string()));
            }
        }
        let watchdog = self.watchdog.state().as_str();
        self.stats.to_message(
            self.clock,
            self.policy.name(),
            &self.policy.model_id(),
            watchdog,
            rejected_recently,
            extra,
        )
    }

    fn done(&self) -> bool {
        self.options.max_steps > 0 && self.stats.steps >= self.options.max_steps
    }

    fn drain_inputs(&mut self, inputs: &Inputs, outputs: &Outputs) {
        for (clock, received) in take_all(&inputs.clock, &mut self.stats) {
            self.record(&self.topics.clock, received, clock.clock, &clock);
            // Sim time never runs back in one simulator's life: it went back, so the simulator restarted, and the
            // steps stamped from its new clock are new ones, not late parts of the old.
            if clock.clock.nanos() < self.clock.nanos() {
                eprintln!("[sf-rssm] /clock went back from {:?} to {:?}: simulator restarted", self.clock, clock.clock);
                self.assembler.clear();
                self.episode_starts.interrupt();
                self.stats.sim_restarts += 1;
                self.newest_step = Time::default();
            }
            self.clock = clock.clock;
            self.clock_seen = true;
        }
        let (w, h) = (self.options.image_width, self.options.image_height);
        let mut parts = Vec::new();
        for (image, received) in take_all(&inputs.camera, &mut self.stats) {
            let stamp = image.header.stamp;
            self.record(&self.topics.camera, received, stamp, &image);
            parts.push((stamp, validate_image(image, w, h).map(Part::Camera), received));
        }
        for (odom, received) in take_all(&inputs.odometry, &mut self.stats) {
            self.record(&self.topics.odometry, received, odom.header.stamp, &odom);
            parts.push((odom.header.stamp, validate_odometry(&odom).map(Part::Odometry), received));
        }
        for (status, received) in take_all(&inputs.status, &mut self.stats) {
            self.record(&self.topics.sim_status, received, status.header.stamp, &status);
            parts.push((status.header.stamp, validate_status(&status).map(Part::Status), received));
        }
        for (stamp, part, received) in parts {
            let known = self.clock.nanos().max(self.newest_step.nanos());
            let part = part.and_then(|p| {
                if self.clock_seen && stamp.nanos() > known + AHEAD_OF_CLOCK_NS {
                    Err(Reject::StampAheadOfClock)
                } else {
                    Ok(p)
                }
            });
            match part {
                Err(reason) => self.reject(reason, stamp),
                Ok(part) => {
                    if let Some(assembled) = self.assembler.add(stamp, part, received) {
                        self.answer(assembled, outputs);
                    }
                }
            }
        }
        self.stats.partial_steps_dropped = self.assembler.partial_steps_dropped();
        self.stats.late_parts = self.assembler.late_parts();
    }

    fn reject(&mut self, reason: Reject, stamp: Time) {
        self.stats.reject(reason);
        let count = self.stats.rejected[&reason];
        if count.is_power_of_two() {
            eprintln!(
                "[sf-rssm] rejected input stamped {}.{:09}: {} (seen {count} times)",
                stamp.sec,
                stamp.nanosec,
                reason.as_key()
            );
        }
    }

    /// Acts on one complete step and publishes its command.
    fn answer(&mut self, assembled: Assembled, outputs: &Outputs) {
        let step = &assembled.step;
        let status = &step.status;
        if self.episode_starts.starts(status) {
            self.policy.reset();
            self.stats.begin_episode(status);
        }
        let action = self.policy.act(step);
        let command = self.limits.command(action, step.odometry.speed, status.dt.unwrap_or(DEFAULT_DT));
        self.publish_command(outputs, step.stamp, command, Some(action));
        if let Some(viewer) = &self.viewer {
            viewer.scene(&step.odometry, status.radar.map(|(gap, _)| gap));
        }
        let latency = SystemTime::now().duration_since(assembled.last_part_received).unwrap_or_default();
        self.stats.record_latency(latency.as_secs_f64() * 1e3);
        // Off the control path: the slow branch, curiosity and the model's prediction.
        if let Some(insight) = self.policy.after_act() {
            self.insight = Some((insight.curiosity, insight.branch_distance));
            let topic = self.topics.curiosity.clone();
            self.emit(&outputs.curiosity, &topic, step.stamp, Float32 { data: insight.curiosity });
            if let Some(frame) = insight.prediction {
                let camera_frame_id = format!("{}/camera", self.frame_id);
                if let Some(viewer) = &self.viewer {
                    viewer.compare(step.stamp, &camera_frame_id, &step.camera, &frame);
                }
                let image = outgoing::prediction(step.stamp, camera_frame_id, frame);
                let topic = self.topics.prediction.clone();
                self.emit(&outputs.prediction, &topic, step.stamp, image);
            }
        }
        self.stats.count_step(status);
        self.newest_step = step.stamp;
        self.watchdog.step_arrived(Instant::now());
    }

    fn publish_command(&mut self, outputs: &Outputs, stamp: Time, command: DriveCommand, action: Option<Action>) {
        let topic = self.topics.cmd_vel.clone();
        if self.emit(&outputs.cmd_vel, &topic, stamp, outgoing::command(stamp, &self.frame_id, command)) {
            self.stats.commands += 1;
        }
        if let Some(action) = action {
            let topic = self.topics.action.clone();
            self.emit(&outputs.action, &topic, stamp, outgoing::action(stamp, &self.frame_id, action));
        }
    }

    fn publish_stop(&mut self, outputs: &Outputs) {
        self.publish_command(outputs, self.clock, DriveCommand::STOP, None);
        self.stats.stop_commands += 1;
    }

    /// Hands a received or published message to the recorder and the Foxglove viewers, where they run.
    fn record<M: RosMessage + Clone + Send + 'static>(&self, topic: &str, received: SystemTime, stamp: Time, msg: &M) {
        if let Some(recorder) = &self.recorder {
            recorder.record(topic, received, stamp.nanos(), msg.clone());
        }
        if let Some(viewer) = &self.viewer {
            viewer.publish(topic, received, msg.clone());
        }
    }

    /// Records and publishes, counting a failure instead of giving up: a stalled subscriber must not stop the node.
    fn emit<M: RosMessage + Clone + Send + 'static>(
        &mut self,
        publisher: &Publisher<M>,
        topic: &str,
        stamp: Time,
        msg: M,
    ) -> bool {
        self.record(topic, SystemTime::now(), stamp, &msg);
        match publisher.publish(msg) {
            Ok(()) => true,
            Err(e) => {
                self.stats.publish_errors += 1;
                if self.stats.publish_errors.is_power_of_two() {
                    eprintln!("[sf-rssm] publish failed ({} so far): {e}", self.stats.publish_errors);
                }
                false
            }
        }
    }

    fn print_progress(&self) {
        let latency = self.stats.latency();
        eprintln!(
            "[sf-rssm] {} steps, {} episodes, latency p50 {:.2} ms p99 {:.2} ms, rejected {}, watchdog {}",
            self.stats.steps,
            self.stats.episodes.len(),
            latency.p50_ms,
            latency.p99_ms,
            self.stats.rejected_total(),
            self.watchdog.state().as_str()
        );
    }

    fn summary(&self, wall: Duration) -> DriveSummary {
        DriveSummary {
            policy: self.policy.name().to_string(),
            steps: self.stats.steps,
            commands: self.stats.commands,
            stop_commands: self.stats.stop_commands,
            watchdog_trips: self.watchdog.trips,
            rejected: Reject::ALL
                .iter()
                .map(|r| (r.as_key(), self.stats.rejected.get(r).copied().unwrap_or(0)))
                .collect(),
            partial_steps_dropped: self.stats.partial_steps_dropped,
            late_parts: self.stats.late_parts,
            publish_errors: self.stats.publish_errors,
            sim_restarts: self.stats.sim_restarts,
            latency: self.stats.latency(),
            episodes: self.stats.episodes.clone(),
            wall_s: wall.as_secs_f64(),
            recorded_messages: 0,
            record_dropped: 0,
            record_errors: 0,
            bags: Vec::new(),
            viewer_sent: 0,
            viewer_dropped: 0,
            realtime_priority: self.realtime_priority,
        }
    }
}
