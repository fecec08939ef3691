//! The lockstep control loop of `sf-rssm drive`.
//!
//! One thread, one mio poll over the input subscriptions. Each wake drains every input, validates it
//! (`observation`), feeds the assembler, and answers each completed step at once: the policy acts, and
//! `/ego/cmd_vel` and `/sf_rssm/action` go out stamped like the observation. Diagnostics go out once a second
//! of wall time; the watchdog commands a stop when complete steps stop arriving.
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context as _, Result};
use msgs::RosMessage;
use msgs::builtin_interfaces::Time;
use msgs::diagnostic_msgs::DiagnosticArray;
use msgs::std_msgs::Float32;
use ros2_client::Publisher;
use ros2_client::dds::rustdds::mio1::{Events, Poll};

use super::assembler::{Assembled, Part, StepAssembler};
use super::diagnostics::NodeStats;
use super::drive::{DriveOptions, DriveSummary};
use super::foxglove::Viewer;
use super::outgoing;
use super::recorder::Recorder;
use super::ros;
use super::topics::Topics;
use super::watchdog::{Watchdog, WatchdogState};
use super::wiring::{Inputs, Outputs, take_all};
use crate::observation::{Reject, validate_image, validate_odometry, validate_status};
use crate::policy::Policy;
use crate::steps::{EpisodeStarts, SimClock};
use crate::vehicle::{Action, DriveCommand, VehicleLimits};

/// Used when the bridge's status carries no `dt`.
const DEFAULT_DT: f64 = 0.2;

/// Everything the loop mutates, apart from DDS handles.
pub(super) struct Driver {
    options: DriveOptions,
    policy: Box<dyn Policy>,
    limits: VehicleLimits,
    assembler: StepAssembler,
    /// The dataset's episode rule, so the policy's state resets where training's episodes start.
    episode_starts: EpisodeStarts,
    watchdog: Watchdog,
    stats: NodeStats,
    /// The latest `/clock` and the newest step answered: the clock rules the dataset applies too.
    clock: SimClock,
    frame_id: String,
    /// The latest (curiosity, branch distance) of a learned policy, for diagnostics.
    insight: Option<(f32, f32)>,
    topics: Topics,
    recorder: Option<Recorder>,
    viewer: Option<Viewer>,
    realtime_priority: Option<i32>,
}

impl Driver {
    /// A loop that has seen nothing yet, driving with `policy` and handing every message to `recorder` and
    /// `viewer` where they run.
    pub(super) fn new(
        options: DriveOptions,
        policy: Box<dyn Policy>,
        topics: Topics,
        recorder: Option<Recorder>,
        viewer: Option<Viewer>,
        realtime_priority: Option<i32>,
    ) -> Driver {
        Driver {
            policy,
            topics,
            recorder,
            viewer,
            limits: VehicleLimits::with_max_steer(options.max_steer),
            assembler: StepAssembler::default(),
            episode_starts: EpisodeStarts::default(),
            watchdog: Watchdog::new(options.stale_after),
            stats: NodeStats::default(),
            clock: SimClock::default(),
            frame_id: options.role.clone(),
            insight: None,
            realtime_priority,
            options,
        }
    }

    pub(super) fn run(
        &mut self,
        poll: &mut Poll,
        inputs: &Inputs,
        outputs: &Outputs,
        stop: &AtomicBool,
    ) -> Result<DriveSummary> {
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
                self.emit(&outputs.diagnostics, &topic, self.sim_time(), msg);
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
            self.sim_time(),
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

    /// The latest `/clock` (zero before the first).
    fn sim_time(&self) -> Time {
        Time::from_nanos(self.clock.now_ns())
    }

    fn drain_inputs(&mut self, inputs: &Inputs, outputs: &Outputs) {
        for (clock, received) in take_all(&inputs.clock, &mut self.stats) {
            self.record(&self.topics.clock, received, clock.clock, &clock);
            // Sim time never runs back in one simulator's life: it went back, so the simulator restarted, and the
            // steps stamped from its new clock are new ones, not late parts of the old.
            let before = self.sim_time();
            if self.clock.tick(clock.clock.nanos()) {
                eprintln!("[sf-rssm] /clock went back from {before:?} to {:?}: simulator restarted", clock.clock);
                self.assembler.clear();
                self.episode_starts.interrupt();
                self.stats.sim_restarts += 1;
            }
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
        // A live controller acts on the newest step: where several completed since the last drain (the node fell
        // behind a free-running simulator), the older ones are skipped, not answered late. In lockstep one at most.
        let mut newest = None;
        for (stamp, part, received) in parts {
            let part = part
                .and_then(|p| if self.clock.admits(stamp.nanos()) { Ok(p) } else { Err(Reject::StampAheadOfClock) });
            match part {
                Err(reason) => self.reject(reason, stamp),
                Ok(part) => {
                    if let Some(assembled) = self.assembler.add(stamp, part, received) {
                        self.stats.stale_steps_skipped += u64::from(newest.replace(assembled).is_some());
                    }
                }
            }
        }
        if let Some(assembled) = newest {
            self.answer(assembled, outputs);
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
        self.clock.answered(step.stamp.nanos());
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
        self.publish_command(outputs, self.sim_time(), DriveCommand::STOP, None);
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
            stale_steps_skipped: self.stats.stale_steps_skipped,
            latency: self.stats.latency(),
            first_step_latency_ms: self.stats.first_step_latency_ms,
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
