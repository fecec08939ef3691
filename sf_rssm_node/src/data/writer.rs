//! Writing rosbag2-compatible MCAP: profile `ros2`, `ros2msg` schemas with their dependencies, `cdr`
//! payloads with the encapsulation header, `offered_qos_profiles` on every channel, zstd chunks.
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, anyhow};
use msgs::contract::TopicSpec;

use super::{END_RECORD, RECORDING_RECORD};

/// The QoS the contract's publishers offer, as rosbag2 (metadata version 9) writes it: a YAML list.
pub fn offered_qos_yaml(reliable: bool) -> String {
    let infinite = "\n    sec: 9223372036\n    nsec: 854775807";
    format!(
        "- history: keep_last\n  depth: 10\n  reliability: {}\n  durability: volatile\n  deadline:{infinite}\n  \
         lifespan:{infinite}\n  liveliness: automatic\n  liveliness_lease_duration:{infinite}\n  \
         avoid_ros_namespace_conventions: false",
        if reliable { "reliable" } else { "best_effort" }
    )
}

/// The writer settings of every bag this project writes.
pub fn write_options() -> mcap::WriteOptions {
    mcap::WriteOptions::new()
        .profile("ros2")
        .library(format!("sf-rssm {} ({})", env!("CARGO_PKG_VERSION"), mcap::LIBRARY_IDENTIFIER))
        .compression(Some(mcap::Compression::Zstd))
        // Compress on the recorder's thread only: worker threads would compete with the control loop.
        .compression_threads(0)
        .chunk_size(Some(1024 * 1024))
}

/// One open MCAP file with a channel per contract topic.
pub struct BagWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    /// Channel id by topic name.
    channels: BTreeMap<String, u16>,
    sequences: BTreeMap<u16, u32>,
    pub messages: u64,
    pub first_log_time: Option<u64>,
}

impl BagWriter {
    /// Creates `path` with a channel for each topic, and an `sf_rssm` metadata record.
    pub fn create(path: &Path, topics: &[TopicSpec], metadata: &BTreeMap<String, String>) -> Result<BagWriter> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut writer = write_options()
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|e| anyhow!("{}: cannot start MCAP: {e}", path.display()))?;
        let mut channels = BTreeMap::new();
        for topic in topics {
            let schema_text = msgs::schema_text(topic.type_name)?;
            let schema = writer
                .add_schema(topic.type_name, "ros2msg", schema_text.as_bytes())
                .map_err(|e| anyhow!("schema {}: {e}", topic.type_name))?;
            let qos = BTreeMap::from([("offered_qos_profiles".to_string(), offered_qos_yaml(topic.name != "/clock"))]);
            let id = writer
                .add_channel(schema, &topic.name, "cdr", &qos)
                .map_err(|e| anyhow!("channel {}: {e}", topic.name))?;
            channels.insert(topic.name.clone(), id);
        }
        writer
            .write_metadata(&mcap::records::Metadata { name: RECORDING_RECORD.into(), metadata: metadata.clone() })
            .map_err(|e| anyhow!("metadata: {e}"))?;
        Ok(BagWriter {
            path: path.to_path_buf(),
            writer,
            channels,
            sequences: BTreeMap::new(),
            messages: 0,
            first_log_time: None,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes the file's [`END_RECORD`]: what is known only as it closes.
    pub fn end_metadata(&mut self, metadata: BTreeMap<String, String>) -> Result<()> {
        self.writer
            .write_metadata(&mcap::records::Metadata { name: END_RECORD.into(), metadata })
            .map_err(|e| anyhow!("{}: metadata: {e}", self.path.display()))
    }

    /// Writes one CDR payload (header included) on `topic`.
    pub fn write(&mut self, topic: &str, log_time: u64, publish_time: u64, payload: &[u8]) -> Result<()> {
        let channel_id =
            *self.channels.get(topic).ok_or_else(|| anyhow!("topic {topic} has no channel in this bag"))?;
        let sequence = self.sequences.entry(channel_id).or_default();
        *sequence = sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader { channel_id, sequence: *sequence, log_time, publish_time };
        self.writer
            .write_to_known_channel(&header, payload)
            .map_err(|e| anyhow!("{}: write: {e}", self.path.display()))?;
        self.messages += 1;
        self.first_log_time.get_or_insert(log_time);
        Ok(())
    }

    /// Closes the current chunk and hands it to the OS: a killed process keeps everything written so far.
    pub fn flush(&mut self) -> Result<()> {
        self.writer.flush().map_err(|e| anyhow!("{}: flush: {e}", self.path.display()))
    }

    /// Bytes written so far (compressed chunks handed to the file).
    pub fn bytes_written(&self) -> u64 {
        std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0)
    }

    /// Writes the summary and footer.
    pub fn finish(mut self) -> Result<PathBuf> {
        self.writer.finish().map_err(|e| anyhow!("{}: finish: {e}", self.path.display()))?;
        self.writer
            .into_inner()
            .into_inner()
            .map_err(|e| anyhow!("{}: flushing the file: {}", self.path.display(), e.error()))?
            .sync_all()
            .with_context(|| format!("{}: sync", self.path.display()))?;
        Ok(self.path)
    }
}
