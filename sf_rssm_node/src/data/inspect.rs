//! `sf-rssm bag info` and `bag check`: what a bag holds, and whether it obeys the contract.
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::bag::{Bag, BagError, bag_files_of, decode_any};
use super::bag_folder::{self, BagMetadata, METADATA_FILE, RecordedFile};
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
    let checked = check_file(path, role);
    let mut problems = checked.problems.clone();
    problems.extend(missing_training_topics(&path.display().to_string(), &[checked]));
    problems
}

/// What checking one file found: its problems but a training topic without messages, which is a recording's
/// (a split recording's first file may close before the simulator's first tick), and what that needs.
#[derive(Debug, Clone, Default)]
struct FileCheck {
    problems: Vec<String>,
    /// The topics with messages in the file.
    carried: BTreeSet<String>,
    /// The training topics of the file's recording (its role and namespace), with their types.
    training: Vec<(String, &'static str)>,
}

/// The training topics none of `checks` (one recording's files) carries, one line each, about `what`.
fn missing_training_topics(what: &str, checks: &[FileCheck]) -> Vec<String> {
    let Some(first) = checks.iter().find(|c| !c.training.is_empty()) else { return Vec::new() };
    first
        .training
        .iter()
        .filter(|(topic, _)| !checks.iter().any(|c| c.carried.contains(topic)))
        .map(|(topic, type_name)| format!("{what}: no messages on {topic} ({type_name}), which training needs"))
        .collect()
}

fn check_file(path: &Path, role: &str) -> FileCheck {
    let failed = |e: BagError| FileCheck { problems: vec![e.to_string()], ..FileCheck::default() };
    let bag = match Bag::open(path) {
        Ok(bag) => bag,
        Err(e) => return failed(e),
    };
    let mut problems = Vec::new();
    let p = path.display();
    let messages = match bag.messages() {
        Ok(m) => m,
        Err(e) => return failed(e),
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
    let mut training = Vec::new();
    for required in [&topics.camera, &topics.odometry, &topics.sim_status, &topics.action] {
        let spec = topics.find(required).expect("contract topic");
        training.push((required.clone(), spec.type_name));
        match channels.values().find(|(topic, ..)| topic == required) {
            Some((_, type_name, ..)) if type_name != spec.type_name => {
                problems.push(format!("{p}: {required} has type {type_name}, the contract says {}", spec.type_name))
            }
            _ => {}
        }
    }
    let carried = channels.into_values().map(|(topic, ..)| topic).collect();
    FileCheck { problems, carried, training }
}

/// `bag check` of one path, a file or a bag folder: each `.mcap` file's problems (see [`check`]), then each folder's
/// at or under it that holds a `metadata.yaml` (see [`check_folder`]). The files such a folder lists are one
/// recording: the training topics must have messages in one of them, not in each. A path that is no bag is one
/// problem.
pub fn check_path(path: &Path, role: &str) -> Vec<(PathBuf, Vec<String>)> {
    let files = match bag_files_of(path) {
        Ok(files) => files,
        Err(e) => return vec![(path.to_path_buf(), vec![e.to_string()])],
    };
    let folders = match bag_folder::folders(path) {
        Ok(folders) => folders,
        Err(e) => return vec![(path.to_path_buf(), vec![e.to_string()])],
    };
    let listed: Vec<(PathBuf, BTreeSet<PathBuf>)> = folders
        .iter()
        .map(|dir| {
            let names = BagMetadata::read(dir).map(|m| m.relative_file_paths).unwrap_or_default();
            (dir.clone(), names.iter().map(|name| dir.join(name)).collect())
        })
        .collect();
    let mut recordings: BTreeMap<&Path, Vec<FileCheck>> = BTreeMap::new();
    let mut checked = Vec::new();
    for file in &files {
        let file_check = check_file(file, role);
        let mut problems = file_check.problems.clone();
        match listed.iter().find(|(_, names)| names.contains(file)) {
            Some((dir, _)) => recordings.entry(dir).or_default().push(file_check),
            None => problems.extend(missing_training_topics(&file.display().to_string(), &[file_check])),
        }
        checked.push((file.clone(), problems));
    }
    for dir in &folders {
        let mut problems = check_folder(dir);
        let recording = recordings.get(dir.as_path()).map_or(&[][..], Vec::as_slice);
        problems.extend(missing_training_topics(&dir.display().to_string(), recording));
        checked.push((dir.clone(), problems));
    }
    checked
}

/// Whether a bag folder's `metadata.yaml` describes the `.mcap` files beside it: every file it lists is there,
/// every whole file there is listed, and its counts, spans and topics are the files' own. A file that cannot be
/// read is left to that file's own check.
pub fn check_folder(dir: &Path) -> Vec<String> {
    let yaml = dir.join(METADATA_FILE);
    let y = yaml.display();
    let metadata = match BagMetadata::read(dir) {
        Ok(metadata) => metadata,
        Err(e) => return vec![e.to_string()],
    };
    let mut problems = Vec::new();
    if metadata.storage_identifier != "mcap" {
        problems.push(format!("{y}: storage_identifier {:?}, not mcap", metadata.storage_identifier));
    }
    let mut listed = Vec::new();
    for name in &metadata.relative_file_paths {
        let file = dir.join(name);
        if !file.is_file() {
            problems.push(format!("{y}: lists {name}, which is not in the folder"));
        } else if let Ok(recorded) = RecordedFile::read(&file) {
            listed.push(recorded);
        }
    }
    let beside = std::fs::read_dir(dir).into_iter().flatten().filter_map(|e| e.ok().map(|e| e.path()));
    for file in beside.filter(|f| f.is_file() && f.extension().is_some_and(|x| x == "mcap")) {
        let name = file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if !metadata.relative_file_paths.contains(&name) && RecordedFile::read(&file).is_ok() {
            problems.push(format!("{y}: leaves out {name}, a whole bag file of the folder"));
        }
    }
    if listed.len() < metadata.relative_file_paths.len() {
        return problems;
    }
    let files = BagMetadata::of(&listed);
    if metadata.message_count != files.message_count {
        problems.push(format!("{y}: message_count {}, its files hold {}", metadata.message_count, files.message_count));
    }
    if (&metadata.starting_time, &metadata.duration) != (&files.starting_time, &files.duration) {
        problems.push(format!(
            "{y}: starting_time {} and duration {} ns, its files span {} + {} ns",
            metadata.starting_time.nanoseconds_since_epoch,
            metadata.duration.nanoseconds,
            files.starting_time.nanoseconds_since_epoch,
            files.duration.nanoseconds
        ));
    }
    for (said, held) in metadata.files.iter().zip(&files.files) {
        if said != held {
            problems
                .push(format!("{y}: its entry for {} differs from the file: {said:?}, the file {held:?}", said.path));
        }
    }
    if metadata.files.len() != files.files.len() {
        problems.push(format!("{y}: {} files entries for {} files", metadata.files.len(), files.files.len()));
    }
    let counts = |m: &BagMetadata| -> BTreeMap<(String, String), u64> {
        let mut counts = BTreeMap::new();
        for t in &m.topics_with_message_count {
            *counts.entry((t.topic_metadata.name.clone(), t.topic_metadata.type_name.clone())).or_default() +=
                t.message_count;
        }
        counts
    };
    let (said, held) = (counts(&metadata), counts(&files));
    for key in said.keys().chain(held.keys()).collect::<BTreeSet<_>>() {
        let (a, b) = (said.get(key), held.get(key));
        if a != b {
            let show = |n: Option<&u64>| n.map_or("no entry".to_string(), |n| format!("{n} messages"));
            problems.push(format!("{y}: {} ({}): {}, its files {}", key.0, key.1, show(a), show(b)));
        }
    }
    problems
}
