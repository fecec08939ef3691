//! Opening and reading one MCAP bag, with one clear error per way a file can be wrong.
use std::borrow::Cow;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use memmap2::Mmap;
use msgs::diagnostic_msgs::DiagnosticArray;
use msgs::geometry_msgs::TwistStamped;
use msgs::nav_msgs::Odometry;
use msgs::rosgraph_msgs::Clock;
use msgs::sensor_msgs::{Image, Joy};
use msgs::std_msgs::Float32;
use msgs::{CdrError, RosMessage};

#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("{path}: cannot read: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: empty file, not an MCAP bag")]
    Empty { path: PathBuf },
    #[error("{path}: not an MCAP file (bad magic bytes)")]
    NotMcap { path: PathBuf },
    #[error("{path}: MCAP profile is {profile:?}, not \"ros2\": not a rosbag2 bag")]
    Profile { path: PathBuf, profile: String },
    #[error(
        "{path}: cut off while recording ({detail}); `sf-rssm bag recover {path} OUT` rewrites its complete chunks"
    )]
    Truncated { path: PathBuf, detail: String },
    #[error("{path}: corrupt MCAP: {source}")]
    Corrupt { path: PathBuf, source: mcap::McapError },
}

/// A memory-mapped bag whose header says profile `ros2`.
pub struct Bag {
    pub path: PathBuf,
    map: Mmap,
    pub library: String,
}

/// One message of a bag with its channel.
pub struct BagMessage<'a> {
    pub channel: Arc<mcap::Channel<'a>>,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Cow<'a, [u8]>,
}

impl BagMessage<'_> {
    pub fn topic(&self) -> &str {
        &self.channel.topic
    }

    /// The schema name, `pkg/msg/Type`; empty for a channel without schema.
    pub fn type_name(&self) -> &str {
        self.channel.schema.as_ref().map(|s| s.name.as_str()).unwrap_or("")
    }
}

/// Messages in file order; see [`Bag::messages`].
pub struct Messages<'a> {
    bag: &'a Bag,
    stream: mcap::MessageStream<'a>,
    done: bool,
}

impl<'a> Iterator for Messages<'a> {
    type Item = Result<BagMessage<'a>, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        match self.stream.next() {
            Some(Ok(m)) => Some(Ok(BagMessage {
                channel: m.channel,
                log_time: m.log_time,
                publish_time: m.publish_time,
                data: m.data,
            })),
            Some(Err(mcap::McapError::UnexpectedEof | mcap::McapError::UnexpectedEoc)) => {
                self.done = true;
                Some(Err(self.bag.truncated("ends in the middle of a record")))
            }
            Some(Err(e)) => {
                self.done = true;
                Some(Err(self.bag.corrupt(e)))
            }
            None => {
                self.done = true;
                (!self.bag.is_complete()).then(|| Err(self.bag.truncated("no footer or end magic")))
            }
        }
    }
}

impl Bag {
    pub fn open(path: &Path) -> Result<Bag, BagError> {
        let io = |source| BagError::Io { path: path.to_path_buf(), source };
        let file = File::open(path).map_err(io)?;
        if file.metadata().map_err(io)?.len() == 0 {
            return Err(BagError::Empty { path: path.to_path_buf() });
        }
        // Safety: the map is read-only and bags are only ever appended to; a file shrunk under us by
        // another process would fault, which is the one hazard of mapping instead of reading it whole.
        let map = unsafe { Mmap::map(&file) }.map_err(io)?;
        let mut bag = Bag { path: path.to_path_buf(), map, library: String::new() };
        let (profile, library) = bag.header()?;
        if profile != "ros2" {
            return Err(BagError::Profile { path: bag.path, profile });
        }
        bag.library = library;
        Ok(bag)
    }

    pub fn bytes(&self) -> &[u8] {
        &self.map
    }

    pub fn size(&self) -> u64 {
        self.map.len() as u64
    }

    fn header(&self) -> Result<(String, String), BagError> {
        if self.map.len() < mcap::MAGIC.len() || !self.map.starts_with(mcap::MAGIC) {
            return Err(BagError::NotMcap { path: self.path.clone() });
        }
        let mut records =
            mcap::read::LinearReader::new_with_options(&self.map, mcap::read::Options::IgnoreEndMagic.into())
                .map_err(|e| self.corrupt(e))?;
        match records.next() {
            Some(Ok(mcap::records::Record::Header(h))) => Ok((h.profile, h.library)),
            Some(Err(e)) => Err(self.corrupt(e)),
            _ => Err(BagError::NotMcap { path: self.path.clone() }),
        }
    }

    /// Whether the file ends with its footer and magic (a clean close).
    pub fn is_complete(&self) -> bool {
        mcap::read::footer(&self.map).is_ok()
    }

    /// The summary of a complete file.
    pub fn summary(&self) -> Result<mcap::Summary, BagError> {
        if !self.is_complete() {
            return Err(self.truncated("no footer or end magic"));
        }
        match mcap::Summary::read(&self.map) {
            Ok(Some(summary)) => Ok(summary),
            Ok(None) => Err(self.truncated("no summary section")),
            Err(e) => Err(self.corrupt(e)),
        }
    }

    /// The recorder's `sf_rssm` metadata record (version, policy, checkpoint, max_steer, ...); empty when the
    /// file has no summary to find it by (cut off) or no such record (another recorder).
    pub fn recording_metadata(&self) -> std::collections::BTreeMap<String, String> {
        let mut recording = std::collections::BTreeMap::new();
        let Ok(summary) = self.summary() else { return recording };
        for index in summary.metadata_indexes.iter().filter(|i| i.name == "sf_rssm") {
            if let Ok(m) = mcap::read::metadata(self.bytes(), index) {
                recording.extend(m.metadata);
            }
        }
        recording
    }

    /// Every message in file order. A cut-off file yields its complete chunks, then a `Truncated` error.
    pub fn messages(&self) -> Result<Messages<'_>, BagError> {
        let options = mcap::read::Options::IgnoreEndMagic.into();
        let stream = mcap::MessageStream::new_with_options(&self.map, options).map_err(|e| self.corrupt(e))?;
        Ok(Messages { bag: self, stream, done: false })
    }

    fn corrupt(&self, source: mcap::McapError) -> BagError {
        BagError::Corrupt { path: self.path.clone(), source }
    }

    fn truncated(&self, detail: &str) -> BagError {
        BagError::Truncated { path: self.path.clone(), detail: detail.into() }
    }
}

/// A decoded message of any contract type.
#[derive(Debug, Clone)]
#[expect(
    clippy::large_enum_variant,
    reason = "one message at a time, matched at once; a box would allocate per odometry"
)]
pub enum Decoded {
    Clock(Clock),
    Image(Image),
    Odometry(Odometry),
    Diagnostics(DiagnosticArray),
    Twist(TwistStamped),
    Joy(Joy),
    Float32(Float32),
}

#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    #[error("type {0:?} is not a contract type")]
    UnknownType(String),
    #[error(transparent)]
    Cdr(#[from] CdrError),
}

pub fn decode_any(type_name: &str, payload: &[u8]) -> Result<Decoded, DecodeError> {
    Ok(match type_name {
        Clock::TYPE_NAME => Decoded::Clock(msgs::decode(payload)?),
        Image::TYPE_NAME => Decoded::Image(msgs::decode(payload)?),
        Odometry::TYPE_NAME => Decoded::Odometry(msgs::decode(payload)?),
        DiagnosticArray::TYPE_NAME => Decoded::Diagnostics(msgs::decode(payload)?),
        TwistStamped::TYPE_NAME => Decoded::Twist(msgs::decode(payload)?),
        Joy::TYPE_NAME => Decoded::Joy(msgs::decode(payload)?),
        Float32::TYPE_NAME => Decoded::Float32(msgs::decode(payload)?),
        other => return Err(DecodeError::UnknownType(other.to_string())),
    })
}

/// The `.mcap` files among `paths`: files as given, directories searched with their subfolders, sorted.
pub fn bag_files(paths: &[PathBuf]) -> Result<Vec<PathBuf>, BagError> {
    let mut files = Vec::new();
    for path in paths {
        if path.is_dir() {
            let mut found = Vec::new();
            mcap_files_under(path, &mut found)?;
            found.sort();
            files.extend(found);
        } else {
            files.push(path.clone());
        }
    }
    Ok(files)
}

/// The `.mcap` files in `dir` and its subfolders (a campaign round's collectors record into one each).
fn mcap_files_under(dir: &Path, found: &mut Vec<PathBuf>) -> Result<(), BagError> {
    let entries = std::fs::read_dir(dir).map_err(|source| BagError::Io { path: dir.to_path_buf(), source })?;
    for path in entries.filter_map(|e| e.ok().map(|e| e.path())) {
        if path.is_dir() {
            mcap_files_under(&path, found)?;
        } else if path.extension().is_some_and(|x| x == "mcap") {
            found.push(path);
        }
    }
    Ok(())
}
