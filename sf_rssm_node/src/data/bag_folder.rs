//! rosbag2 bag folders: the `metadata.yaml` beside a recording's `.mcap` files, in the layout rosbag2 writes
//! (version 9, Jazzy and Kilted), so that `ros2 bag info|play DIR` and `rosbags.rosbag2.Reader(DIR)` open the folder.
//!
//! The metadata is built from the files' own MCAP summaries, one source for the recorder, `bag recover` and
//! `bag check`. It lists the files closed whole (the recorder rewrites it at every split and at a clean stop, so
//! the folder opens at any time, a crash's cut-off file aside), and it is replaced atomically: a temporary file in
//! the folder, synced, then renamed over the old one.
use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::bag::{Bag, BagError, files_under};
use super::{FILE_INDEX_KEY, LAST_FILE_KEY};

pub const METADATA_FILE: &str = "metadata.yaml";
/// rosbag2's metadata version of Jazzy and Kilted: QoS profiles as YAML lists with their enums as strings.
pub const VERSION: u32 = 9;
/// The distribution the node speaks (ros2-client's `kilted` feature, the pip wheels' rclpy).
const ROS_DISTRO: &str = "kilted";
/// Per-file keys of the recorder's `sf_rssm` record (its place, its start, the mark of a recording's last file),
/// left out of the folder's `custom_data`.
const PER_FILE_KEYS: [&str; 3] = [FILE_INDEX_KEY, "file_started", LAST_FILE_KEY];

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Duration {
    pub nanoseconds: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartingTime {
    pub nanoseconds_since_epoch: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TopicMetadata {
    pub name: String,
    #[serde(rename = "type")]
    pub type_name: String,
    pub serialization_format: String,
    /// The channel's `offered_qos_profiles`: the YAML list its string holds (readers match the two).
    #[serde(default)]
    pub offered_qos_profiles: serde_yaml::Value,
    #[serde(default)]
    pub type_description_hash: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TopicWithMessageCount {
    pub topic_metadata: TopicMetadata,
    pub message_count: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileInformation {
    /// The file's name in the folder.
    pub path: String,
    pub starting_time: StartingTime,
    pub duration: Duration,
    pub message_count: u64,
}

/// rosbag2's `BagMetadata` (rosbag2_storage/yaml.hpp), every key of version 9.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BagMetadata {
    pub version: u32,
    pub storage_identifier: String,
    pub duration: Duration,
    pub starting_time: StartingTime,
    pub message_count: u64,
    pub topics_with_message_count: Vec<TopicWithMessageCount>,
    /// Empty: rosbag2's "none". The chunks inside the MCAP files are zstd, which is the storage's own business.
    pub compression_format: String,
    pub compression_mode: String,
    pub relative_file_paths: Vec<String>,
    pub files: Vec<FileInformation>,
    #[serde(default)]
    pub custom_data: Option<BTreeMap<String, String>>,
    #[serde(default)]
    pub ros_distro: String,
}

#[derive(Serialize, Deserialize)]
struct MetadataFile {
    rosbag2_bagfile_information: BagMetadata,
}

/// One whole `.mcap` file as a folder's metadata describes it, read from the file's summary.
#[derive(Debug, Clone)]
pub struct RecordedFile {
    pub information: FileInformation,
    pub topics: Vec<TopicWithMessageCount>,
    /// The file's `sf_rssm` recording record (policy, role, ...).
    pub recording: BTreeMap<String, String>,
}

impl RecordedFile {
    /// Reads a complete file's summary; a file cut off has none, and is an error.
    pub fn read(path: &Path) -> Result<RecordedFile, BagError> {
        let bag = Bag::open(path)?;
        let summary = bag.summary()?;
        let stats = summary.stats.clone().unwrap_or_default();
        let mut channels: Vec<_> = summary.channels.values().collect();
        channels.sort_by_key(|ch| ch.id);
        let topics = channels
            .into_iter()
            .map(|ch| TopicWithMessageCount {
                topic_metadata: TopicMetadata {
                    name: ch.topic.clone(),
                    type_name: ch.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
                    serialization_format: ch.message_encoding.clone(),
                    offered_qos_profiles: qos_profiles(ch.metadata.get("offered_qos_profiles")),
                    type_description_hash: String::new(),
                },
                message_count: stats.channel_message_counts.get(&ch.id).copied().unwrap_or(0),
            })
            .collect();
        let start = stats.message_start_time;
        Ok(RecordedFile {
            information: FileInformation {
                path: path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
                starting_time: StartingTime { nanoseconds_since_epoch: start },
                duration: Duration { nanoseconds: stats.message_end_time.saturating_sub(start) },
                message_count: stats.message_count,
            },
            topics,
            recording: bag.recording_metadata(),
        })
    }
}

/// A channel's QoS string as the list it holds; a string that is no YAML list stays a string (rosbags reads both),
/// none is an empty list.
fn qos_profiles(text: Option<&String>) -> serde_yaml::Value {
    match text {
        None => serde_yaml::Value::Sequence(Vec::new()),
        Some(text) => match serde_yaml::from_str::<serde_yaml::Value>(text) {
            Ok(list @ serde_yaml::Value::Sequence(_)) => list,
            _ => serde_yaml::Value::String(text.clone()),
        },
    }
}

impl BagMetadata {
    /// The metadata of a folder holding `files`, in order: topics with their counts over all files (one entry
    /// per topic, type and QoS), the span of every message, and the recording metadata the files share.
    pub fn of(files: &[RecordedFile]) -> BagMetadata {
        let mut topics: Vec<TopicWithMessageCount> = Vec::new();
        for topic in files.iter().flat_map(|f| &f.topics) {
            match topics.iter_mut().find(|t| t.topic_metadata == topic.topic_metadata) {
                Some(known) => known.message_count += topic.message_count,
                None => topics.push(topic.clone()),
            }
        }
        let spans = files.iter().map(|f| &f.information).filter(|f| f.message_count > 0);
        let start = spans.clone().map(|f| f.starting_time.nanoseconds_since_epoch).min().unwrap_or(0);
        let end =
            spans.map(|f| f.starting_time.nanoseconds_since_epoch + f.duration.nanoseconds).max().unwrap_or(start);
        let mut shared = files.first().map(|f| f.recording.clone()).unwrap_or_default();
        shared
            .retain(|k, v| !PER_FILE_KEYS.contains(&k.as_str()) && files.iter().all(|f| f.recording.get(k) == Some(v)));
        BagMetadata {
            version: VERSION,
            storage_identifier: "mcap".into(),
            duration: Duration { nanoseconds: end - start },
            starting_time: StartingTime { nanoseconds_since_epoch: start },
            message_count: files.iter().map(|f| f.information.message_count).sum(),
            topics_with_message_count: topics,
            compression_format: String::new(),
            compression_mode: String::new(),
            relative_file_paths: files.iter().map(|f| f.information.path.clone()).collect(),
            files: files.iter().map(|f| f.information.clone()).collect(),
            custom_data: Some(shared),
            ros_distro: ROS_DISTRO.into(),
        }
    }

    /// The text of `metadata.yaml`.
    pub fn to_yaml(&self) -> String {
        serde_yaml::to_string(&MetadataFile { rosbag2_bagfile_information: self.clone() })
            .expect("the metadata is plain data")
    }

    /// Replaces `dir/metadata.yaml` atomically; returns its path.
    pub fn write(&self, dir: &Path) -> Result<PathBuf, BagError> {
        let path = dir.join(METADATA_FILE);
        let temporary = dir.join(format!(".{METADATA_FILE}.tmp"));
        let written = std::fs::File::create(&temporary)
            .and_then(|mut file| {
                file.write_all(self.to_yaml().as_bytes())?;
                file.sync_all()
            })
            .and_then(|()| std::fs::rename(&temporary, &path));
        if let Err(source) = written {
            let _ = std::fs::remove_file(&temporary);
            return Err(BagError::io(&path, source));
        }
        Ok(path)
    }

    /// Reads `dir/metadata.yaml`.
    pub fn read(dir: &Path) -> Result<BagMetadata, BagError> {
        let path = dir.join(METADATA_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| BagError::io(&path, source))?;
        let file: MetadataFile = serde_yaml::from_str(&text)
            .map_err(|e| BagError::Metadata { path: path.clone(), detail: e.to_string() })?;
        Ok(file.rosbag2_bagfile_information)
    }
}

/// Writes `dir/metadata.yaml` for `files` (whole `.mcap` files in `dir`, in order).
pub fn describe(dir: &Path, files: &[PathBuf]) -> Result<PathBuf, BagError> {
    let recorded = files.iter().map(|f| RecordedFile::read(f)).collect::<Result<Vec<_>, _>>()?;
    BagMetadata::of(&recorded).write(dir)
}

/// Refuses a folder that already holds a bag (a `metadata.yaml` or `.mcap` files directly in it): a folder's
/// metadata describes the files of one recording. A folder that does not exist yet, or holds other things, is fine.
pub fn ensure_fresh(dir: &Path) -> Result<(), BagError> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Ok(()) };
    let names: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.is_file()).collect();
    let bags = names.iter().filter(|p| p.extension().is_some_and(|x| x == "mcap")).count();
    let metadata = names.iter().any(|p| p.file_name().is_some_and(|n| n == METADATA_FILE));
    let files = match bags {
        1 => "a .mcap file".to_string(),
        n => format!("{n} .mcap files"),
    };
    let what = match (metadata, bags) {
        (false, 0) => return Ok(()),
        (true, 0) => METADATA_FILE.to_string(),
        (false, _) => files,
        (true, _) => format!("{METADATA_FILE} and {files}"),
    };
    Err(BagError::HoldsBag { path: dir.to_path_buf(), what })
}

/// The folders at or under `path` that hold a `metadata.yaml`, sorted.
pub fn folders(path: &Path) -> Result<Vec<PathBuf>, BagError> {
    if !path.is_dir() {
        return Ok(Vec::new());
    }
    let files = files_under(path)?;
    Ok(files
        .iter()
        .filter(|f| f.file_name().is_some_and(|n| n == METADATA_FILE))
        .filter_map(|f| f.parent())
        .map(Path::to_path_buf)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::writer::BagWriter;
    use msgs::contract::Topics;

    /// A whole file of `n` clock ticks (receive times `first_ns` + 100 ms apart) and one image, among every
    /// contract topic.
    fn write_file(path: &Path, first_ns: u64, n: u64, index: u32) {
        let topics = Topics::for_role("ego");
        let recording = BTreeMap::from([
            ("policy".to_string(), "scripted".to_string()),
            ("file_index".to_string(), index.to_string()),
        ]);
        let mut writer = BagWriter::create(path, &topics.all(), &recording).expect("create");
        for i in 0..n {
            let clock = msgs::rosgraph_msgs::Clock { clock: msgs::builtin_interfaces::Time::from_nanos(i as i64) };
            let t = first_ns + i * 100_000_000;
            writer.write(&topics.clock, t, t, &msgs::encode(&clock).expect("encode")).expect("write");
        }
        let image = msgs::sensor_msgs::Image::default();
        writer.write(&topics.camera, first_ns, first_ns, &msgs::encode(&image).expect("encode")).expect("write");
        writer.finish().expect("finish");
    }

    #[test]
    fn metadata_of_two_files_is_rosbag2s_layout_with_their_counts_and_spans() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (a, b) = (dir.path().join("a_000.mcap"), dir.path().join("a_001.mcap"));
        write_file(&a, 1_000_000_000, 3, 0);
        write_file(&b, 5_000_000_000, 2, 1);
        let path = describe(dir.path(), &[a, b]).expect("describe");
        assert_eq!(path, dir.path().join("metadata.yaml"));
        assert!(!dir.path().join(".metadata.yaml.tmp").exists(), "the temporary file is renamed");

        let yaml: serde_yaml::Value = serde_yaml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let info = &yaml["rosbag2_bagfile_information"];
        assert_eq!(info["version"], 9);
        assert_eq!(info["storage_identifier"], "mcap");
        assert_eq!(info["message_count"], 7);
        assert_eq!(info["starting_time"]["nanoseconds_since_epoch"], 1_000_000_000u64);
        assert_eq!(info["duration"]["nanoseconds"], 4_100_000_000u64, "from the first file's start to the last's end");
        assert_eq!(info["compression_format"], "");
        assert_eq!(info["compression_mode"], "");
        assert_eq!(info["ros_distro"], "kilted");
        assert_eq!(info["relative_file_paths"], serde_yaml::to_value(["a_000.mcap", "a_001.mcap"]).unwrap());
        let second = &info["files"][1];
        assert_eq!(second["path"], "a_001.mcap");
        assert_eq!(second["starting_time"]["nanoseconds_since_epoch"], 5_000_000_000u64);
        assert_eq!(second["duration"]["nanoseconds"], 100_000_000);
        assert_eq!(second["message_count"], 3);
        let custom = &info["custom_data"];
        assert_eq!(custom["policy"], "scripted");
        assert!(custom.get("file_index").is_none(), "per-file keys stay in the files");

        let topics = info["topics_with_message_count"].as_sequence().expect("a list");
        assert_eq!(topics.len(), Topics::for_role("ego").all().len(), "every channel, with or without messages");
        let topic = |name: &str| topics.iter().find(|t| t["topic_metadata"]["name"] == name).expect(name);
        let clock = topic("/clock");
        assert_eq!(clock["message_count"], 5);
        assert_eq!(clock["topic_metadata"]["type"], "rosgraph_msgs/msg/Clock");
        assert_eq!(clock["topic_metadata"]["serialization_format"], "cdr");
        assert_eq!(clock["topic_metadata"]["type_description_hash"], "");
        let qos = &clock["topic_metadata"]["offered_qos_profiles"][0];
        assert_eq!(qos["reliability"], "best_effort");
        assert_eq!(qos["history"], "keep_last");
        assert_eq!(qos["deadline"]["sec"], 9_223_372_036u64);
        assert_eq!(topic("/ego/camera/image_raw")["message_count"], 2);
        assert_eq!(
            topic("/ego/camera/image_raw")["topic_metadata"]["offered_qos_profiles"][0]["reliability"],
            "reliable"
        );
        assert_eq!(topic("/sf_rssm/curiosity")["message_count"], 0);

        let read = BagMetadata::read(dir.path()).expect("reads back");
        assert_eq!(read.files.len(), 2);
        assert_eq!(read.message_count, 7);
    }

    #[test]
    fn a_folder_that_holds_a_bag_is_not_fresh() {
        let dir = tempfile::tempdir().expect("tempdir");
        assert!(ensure_fresh(&dir.path().join("not yet")).is_ok());
        std::fs::write(dir.path().join("notes.txt"), "x").unwrap();
        std::fs::create_dir(dir.path().join("c0")).unwrap();
        std::fs::write(dir.path().join("c0").join("a.mcap"), "x").unwrap();
        assert!(ensure_fresh(dir.path()).is_ok(), "other files and subfolders' bags are not this folder's");
        std::fs::write(dir.path().join("a.mcap"), "x").unwrap();
        let e = ensure_fresh(dir.path()).unwrap_err().to_string();
        assert!(
            e.ends_with("already holds a .mcap file; a bag folder holds one recording, so give a new folder"),
            "{e}"
        );
        std::fs::write(dir.path().join(METADATA_FILE), "x").unwrap();
        let e = ensure_fresh(dir.path()).unwrap_err().to_string();
        assert!(e.contains("already holds metadata.yaml and a .mcap file"), "{e}");
    }
}
