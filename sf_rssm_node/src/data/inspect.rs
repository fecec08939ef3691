//! `sf-rssm bag info` and `bag check`: what a bag holds, and whether it obeys the contract.
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use super::bag::{Bag, BagError, decode_any};
use super::dataset::{Dataset, recorded_topics};

#[derive(Debug, Clone, serde::Serialize)]
pub struct TopicInfo {
    pub topic: String,
    pub type_name: String,
    pub messages: u64,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct BagInfo {
    pub path: String,
    pub bytes: u64,
    pub library: String,
    pub messages: u64,
    /// Receive-time span of the file.
    pub duration_s: f64,
    pub start_time_ns: u64,
    pub topics: Vec<TopicInfo>,
    /// The recorder's `sf_rssm` metadata record (version, policy, checkpoint, ...).
    pub recording: BTreeMap<String, String>,
    pub episodes: usize,
    pub partial_episodes: usize,
    pub steps: u64,
    pub dropped_steps: u64,
    pub rejected_parts: u64,
}

/// Reads a complete bag's summary, metadata and steps.
pub fn info(path: &Path, role: &str) -> Result<BagInfo, BagError> {
    let bag = Bag::open(path)?;
    let summary = bag.summary()?;
    let stats = summary.stats.clone().unwrap_or_default();
    let mut topics: Vec<TopicInfo> = summary
        .channels
        .values()
        .map(|ch| TopicInfo {
            topic: ch.topic.clone(),
            type_name: ch.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
            messages: stats.channel_message_counts.get(&ch.id).copied().unwrap_or(0),
        })
        .collect();
    topics.sort_by(|a, b| a.topic.cmp(&b.topic));
    let recording = bag.recording_metadata();
    let dataset = Dataset::load(&[path.to_path_buf()], role, None).map_err(|e| match e {
        super::dataset::DatasetError::Bag(b) => b,
        other => BagError::Io { path: path.to_path_buf(), source: std::io::Error::other(other.to_string()) },
    })?;
    Ok(BagInfo {
        path: path.display().to_string(),
        bytes: bag.size(),
        library: bag.library.clone(),
        messages: stats.message_count,
        duration_s: stats.message_end_time.saturating_sub(stats.message_start_time) as f64 * 1e-9,
        start_time_ns: stats.message_start_time,
        topics,
        recording,
        episodes: dataset.stats.episodes,
        partial_episodes: dataset.stats.partial_episodes,
        steps: dataset.stats.align.steps,
        dropped_steps: dataset.stats.align.dropped_steps,
        rejected_parts: dataset.stats.align.rejected_parts,
    })
}

/// The human-readable form of [`info`].
pub fn format_info(info: &BagInfo) -> String {
    let mut out = String::new();
    let start = chrono::DateTime::from_timestamp_nanos(info.start_time_ns as i64).format("%Y-%m-%d %H:%M:%S%.3f UTC");
    let _ = writeln!(out, "file:       {} ({:.2} MB)", info.path, info.bytes as f64 / 1e6);
    let _ = writeln!(out, "written by: {}", info.library);
    let _ = writeln!(out, "start:      {start}");
    let _ = writeln!(out, "duration:   {:.3} s", info.duration_s);
    let _ = writeln!(out, "messages:   {}", info.messages);
    if !info.recording.is_empty() {
        let fields: Vec<String> = info.recording.iter().map(|(k, v)| format!("{k}={v}")).collect();
        let _ = writeln!(out, "recording:  {}", fields.join(" "));
    }
    let _ = writeln!(out, "topics:");
    let width = info.topics.iter().map(|t| t.topic.len()).max().unwrap_or(0);
    for t in &info.topics {
        let _ = writeln!(out, "  {:width$}  {:8} msgs  {}", t.topic, t.messages, t.type_name);
    }
    let _ = writeln!(
        out,
        "episodes:   {} ({} begin mid-episode)\nsteps:      {} aligned, {} dropped with missing parts, {} parts rejected",
        info.episodes, info.partial_episodes, info.steps, info.dropped_steps, info.rejected_parts
    );
    out
}

/// Every way a bag breaks the contract, one line each; empty when it is fine.
pub fn check(path: &Path, role: &str) -> Vec<String> {
    let bag = match Bag::open(path) {
        Ok(bag) => bag,
        Err(e) => return vec![e.to_string()],
    };
    let mut problems = Vec::new();
    let p = path.display();
    let messages = match bag.messages() {
        Ok(m) => m,
        Err(e) => return vec![e.to_string()],
    };
    let mut channels: BTreeMap<u16, (String, String, u64, u64)> = BTreeMap::new();
    for message in messages {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                problems.push(e.to_string());
                break;
            }
        };
        let ch = &message.channel;
        let entry = channels.entry(ch.id).or_insert_with(|| {
            let schema = ch.schema.as_ref();
            if ch.message_encoding != "cdr" {
                problems.push(format!("{p}: {}: message encoding {:?}, not cdr", ch.topic, ch.message_encoding));
            }
            match schema {
                None => problems.push(format!("{p}: {}: channel has no schema", ch.topic)),
                Some(s) if s.encoding != "ros2msg" => {
                    problems.push(format!("{p}: {}: schema encoding {:?}, not ros2msg", ch.topic, s.encoding))
                }
                Some(_) => {}
            }
            if !ch.metadata.contains_key("offered_qos_profiles") {
                problems.push(format!("{p}: {}: channel lacks offered_qos_profiles", ch.topic));
            }
            (ch.topic.clone(), message.type_name().to_string(), 0, 0)
        });
        entry.2 += 1;
        if let Err(e) = decode_any(message.type_name(), &message.data) {
            if entry.3 == 0 {
                problems.push(format!("{p}: {}: message {} does not decode: {e}", entry.0, entry.2));
            }
            entry.3 += 1;
        }
    }
    for (topic, _, count, bad) in channels.values() {
        if *bad > 1 {
            problems.push(format!("{p}: {topic}: {bad} of {count} messages do not decode"));
        }
    }
    let topics = recorded_topics(&bag.recording_metadata(), role);
    for required in [&topics.camera, &topics.odometry, &topics.sim_status, &topics.action] {
        let spec = topics.find(required).expect("contract topic");
        match channels.values().find(|(topic, ..)| topic == required) {
            None => problems.push(format!("{p}: no messages on {required} ({}), which training needs", spec.type_name)),
            Some((_, type_name, ..)) if type_name != spec.type_name => {
                problems.push(format!("{p}: {required} has type {type_name}, the contract says {}", spec.type_name))
            }
            Some(_) => {}
        }
    }
    problems
}
