//! `sf-rssm record --role R --out DIR`: records one role's contract topics from the ROS graph into bags the
//! trainer reads, like `ros2 bag record` (which the pip wheels do not ship). This is the learner's data path
//! from collectors on other machines of the same ROS domain: no shared file system, only DDS.
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};
use msgs::RosMessage;
use msgs::builtin_interfaces::Time;
use msgs::diagnostic_msgs::DiagnosticArray;
use msgs::geometry_msgs::TwistStamped;
use msgs::nav_msgs::Odometry;
use msgs::rosgraph_msgs::Clock;
use msgs::sensor_msgs::{Image, Joy};
use msgs::std_msgs::Float32;
use ros2_client::Subscription;
use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};

use super::recorder::{Recorder, RecorderOptions, unix_nanos};
use super::ros;
use super::topics::{CONTRACT_QOS, Topics};
use super::wiring::received_at;
use crate::data::{MAX_STEER_KEY, NAMESPACE_KEY};

#[derive(Debug, Clone)]
pub struct RecordOptions {
    pub role: String,
    pub namespace: String,
    pub dir: PathBuf,
    /// The collectors' steering range [rad], written into the metadata the trainer checks.
    pub max_steer: f64,
    pub split_duration: Duration,
    /// Stop after this long; zero records until interrupted.
    pub duration: Duration,
}

/// What a recording took in.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RecordSummary {
    pub messages: u64,
    pub undecodable: u64,
    pub dropped: u64,
    pub errors: u64,
    pub files: Vec<PathBuf>,
}

/// The stamp a message is recorded with (its header's; a message without one, its receive time).
trait Stamped {
    fn stamp(&self) -> Option<Time>;
}

macro_rules! header_stamp {
    ($($t:ty),*) => {$(impl Stamped for $t {
        fn stamp(&self) -> Option<Time> {
            Some(self.header.stamp)
        }
    })*};
}
header_stamp!(Image, Odometry, DiagnosticArray, TwistStamped, Joy);

impl Stamped for Clock {
    fn stamp(&self) -> Option<Time> {
        Some(self.clock)
    }
}

impl Stamped for Float32 {
    fn stamp(&self) -> Option<Time> {
        None
    }
}

/// One subscribed topic, drained into the recorder.
trait Tap {
    fn register(&mut self, poll: &Poll, token: Token) -> Result<()>;
    /// Records what has arrived; returns (recorded, undecodable).
    fn drain(&self, recorder: &Recorder) -> (u64, u64);
}

struct Typed<M: RosMessage> {
    topic: String,
    subscription: Subscription<M>,
}

impl<M: RosMessage + Stamped + Send + 'static> Tap for Typed<M> {
    fn register(&mut self, poll: &Poll, token: Token) -> Result<()> {
        poll.registry().register(&mut self.subscription, token, Interest::READABLE).context("registering a topic")
    }

    fn drain(&self, recorder: &Recorder) -> (u64, u64) {
        let (mut recorded, mut undecodable) = (0, 0);
        loop {
            match self.subscription.take() {
                Ok(Some((message, info))) => {
                    let received = received_at(&info);
                    let stamp = message.stamp().map_or(unix_nanos(received) as i64, Time::nanos);
                    recorder.record(&self.topic, received, stamp, message);
                    // No steps here to wait for: every message goes to the writer at once.
                    recorder.hand_over(true);
                    recorded += 1;
                }
                Ok(None) => break,
                Err(_) => undecodable += 1,
            }
        }
        (recorded, undecodable)
    }
}

/// A reliable reader, as the contract's writers are: training data is not sampled best effort.
fn tap<M: RosMessage + Stamped + Send + 'static>(node: &mut ros2_client::Node, topic: &str) -> Result<Box<dyn Tap>> {
    let subscription = ros::subscribe::<M>(node, topic, &CONTRACT_QOS)?;
    Ok(Box::new(Typed { topic: topic.to_string(), subscription }))
}

/// Records until `stop` or the duration; the last file is closed cleanly either way.
pub fn record(options: &RecordOptions, stop: &AtomicBool) -> Result<RecordSummary> {
    let topics = Topics::in_namespace(&options.namespace, &options.role);
    let mut node = ros::create_node("sf_rssm_record")?;
    let mut taps = vec![
        tap::<Clock>(&mut node, &topics.clock)?,
        tap::<Image>(&mut node, &topics.camera)?,
        tap::<Odometry>(&mut node, &topics.odometry)?,
        tap::<DiagnosticArray>(&mut node, &topics.sim_status)?,
        tap::<TwistStamped>(&mut node, &topics.cmd_vel)?,
        tap::<Joy>(&mut node, &topics.action)?,
        tap::<Float32>(&mut node, &topics.curiosity)?,
        tap::<Image>(&mut node, &topics.prediction)?,
        tap::<DiagnosticArray>(&mut node, &topics.diagnostics)?,
    ];
    let poll = Poll::new().context("creating the poll")?;
    for (i, tap) in taps.iter_mut().enumerate() {
        tap.register(&poll, Token(i))?;
    }
    let metadata = BTreeMap::from([
        ("sf_rssm_version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
        // Not a demonstrator: behaviour cloning never imitates what a remote collector did.
        ("policy".to_string(), "remote".to_string()),
        ("role".to_string(), options.role.clone()),
        (NAMESPACE_KEY.to_string(), options.namespace.clone()),
        ("ros_domain_id".to_string(), ros::domain_id()?.to_string()),
        (MAX_STEER_KEY.to_string(), options.max_steer.to_string()),
    ]);
    let recorder = Recorder::start(RecorderOptions {
        dir: options.dir.clone(),
        topics: topics.all(),
        split_bytes: 0,
        split_duration: options.split_duration,
        flush_interval: Duration::from_secs(1),
        metadata,
    })?;
    eprintln!(
        "[sf-rssm record] recording {} to {}",
        topics.camera.trim_end_matches("/camera/image_raw"),
        options.dir.display()
    );
    let (mut messages, mut undecodable) = (0, 0);
    let started = Instant::now();
    let mut last_report = Instant::now();
    let mut poll = poll;
    let mut events = Events::with_capacity(16);
    while !stop.load(Ordering::Relaxed) && (options.duration.is_zero() || started.elapsed() < options.duration) {
        ros::poll_events(&mut poll, &mut events, Duration::from_millis(100)).context("polling")?;
        for tap in &taps {
            let (recorded, bad) = tap.drain(&recorder);
            messages += recorded;
            undecodable += bad;
        }
        if last_report.elapsed() >= Duration::from_secs(10) {
            let files = recorder.stats.files.load(Ordering::Relaxed);
            eprintln!("[sf-rssm record] {messages} messages in {files} files so far");
            last_report = Instant::now();
        }
    }
    let stats = recorder.stats.clone();
    let files = recorder.finish()?;
    Ok(RecordSummary {
        messages,
        undecodable,
        dropped: stats.dropped.load(Ordering::Relaxed),
        errors: stats.errors.load(Ordering::Relaxed),
        files,
    })
}
