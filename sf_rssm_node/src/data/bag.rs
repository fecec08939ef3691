//! Opening and reading one MCAP bag, with one clear error per way a file can be wrong.
use std::borrow::Cow;
use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::Record;
use memmap2::Mmap;
use msgs::diagnostic_msgs::DiagnosticArray;
use msgs::geometry_msgs::TwistStamped;
use msgs::nav_msgs::Odometry;
use msgs::rosgraph_msgs::Clock;
use msgs::sensor_msgs::{Image, Joy};
use msgs::std_msgs::Float32;
use msgs::{CdrError, RosMessage};

use super::{END_RECORD, RECORDING_RECORD};

#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("{path}: no such file or folder")]
    Missing { path: PathBuf },
    #[error("{path}: cannot read: {}", io_reason(source))]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: a folder, not an MCAP file")]
    Folder { path: PathBuf },
    #[error("{path}: a folder without .mcap files, not a bag")]
    NoBagFiles { path: PathBuf },
    #[error("{path}: not rosbag2 bag metadata: {detail}")]
    Metadata { path: PathBuf, detail: String },
    #[error("{path}: already holds {what}; a bag folder holds one recording, so give a new folder")]
    HoldsBag { path: PathBuf, what: String },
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
    #[error("{path}: corrupt MCAP: {detail}")]
    Malformed { path: PathBuf, detail: String },
}

impl BagError {
    /// An I/O error on `path`, a missing path told apart.
    pub fn io(path: &Path, source: std::io::Error) -> BagError {
        match source.kind() {
            std::io::ErrorKind::NotFound => BagError::Missing { path: path.to_path_buf() },
            _ => BagError::Io { path: path.to_path_buf(), source },
        }
    }
}

/// What went wrong, without the OS's error number (`Permission denied`, not `Permission denied (os error 13)`).
fn io_reason(e: &std::io::Error) -> String {
    let text = e.to_string();
    match (e.raw_os_error(), text.rfind(" (os error ")) {
        (Some(_), Some(at)) => text[..at].to_string(),
        _ => text,
    }
}

/// Runs a call into the `mcap` crate, turning a panic into an error: a bad file must not take down the trainer
/// or `bag check`. Its streaming reader panicked on corrupt files in tests/fuzz.rs (mcap 0.26: a record longer than
/// its uncompressed chunk underflows a subtraction), so chunks are read here instead (see [`Records`]); the guard
/// stays on the calls that remain (record framing, footer, summary, metadata).
fn guarded<T>(path: &Path, read: impl FnOnce() -> Result<T, BagError>) -> Result<T, BagError> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(read)).unwrap_or_else(|panic| {
        let detail = panic
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| panic.downcast_ref::<&str>().copied())
            .unwrap_or("a panic")
            .to_string();
        Err(BagError::Malformed {
            path: path.to_path_buf(),
            detail: format!("the MCAP reader failed on it ({detail})"),
        })
    })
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

/// Every record of a bag in file order, each chunk replaced by the records it holds (what mcap's ChunkFlattener
/// does), each chunk read whole: mcap 0.26's streaming reader trusts the record lengths inside a chunk and reserves
/// them before reading, so one corrupt length aborts the process (found by tests/fuzz.rs). Here a chunk inflates
/// into at most its declared size, itself bounded by [`chunk_size_limit`], its CRC is checked when it has one, and
/// its records are parsed with every length bounded by that buffer. A chunk cut off by the end of the file is
/// not read: a cut-off file yields its complete chunks, then a `Truncated` error.
pub struct Records<'a> {
    bag: &'a Bag,
    file: mcap::read::LinearReader<'a>,
    chunk: std::vec::IntoIter<Record<'static>>,
    done: bool,
}

impl<'a> Iterator for Records<'a> {
    type Item = Result<Record<'a>, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(record) = self.chunk.next() {
                return Some(Ok(record));
            }
            if self.done {
                return None;
            }
            let next = match guarded(&self.bag.path, || Ok(self.file.next())) {
                Ok(next) => next.map(Ok),
                Err(e) => Some(Err(e)),
            };
            let outcome = match next {
                Some(Ok(Ok(Record::Chunk { header, data }))) => match inflate(&header, &data) {
                    Ok(records) => {
                        self.chunk = records.into_iter();
                        continue;
                    }
                    Err(detail) => {
                        Err(BagError::Malformed { path: self.bag.path.clone(), detail: format!("a chunk: {detail}") })
                    }
                },
                Some(Ok(Ok(Record::DataEnd(_)))) | None => {
                    self.done = true;
                    return (!self.bag.is_complete()).then(|| Err(self.bag.truncated("no footer or end magic")));
                }
                Some(Ok(Ok(record))) => return Some(Ok(record)),
                Some(Ok(Err(
                    mcap::McapError::UnexpectedEof
                    | mcap::McapError::UnexpectedEoc
                    | mcap::McapError::RecordTooLarge { .. },
                ))) => Err(self.bag.truncated("ends in the middle of a record")),
                Some(Ok(Err(e))) => Err(self.bag.corrupt(e)),
                Some(Err(e)) => Err(e),
            };
            self.done = true;
            return Some(outcome);
        }
    }
}

/// The most a chunk may inflate: 1024 times its compressed size, 64 MiB whatever its size and 1 GiB at most (a
/// recorder's chunk is 1 MiB, a single large image in its own chunk some megabytes; the decompressor reserves it).
fn chunk_size_limit(compressed: usize) -> u64 {
    (compressed as u64).saturating_mul(1024).clamp(64 << 20, 1 << 30)
}

/// The records of one chunk, or why it cannot be read.
fn inflate(header: &mcap::records::ChunkHeader, data: &[u8]) -> Result<Vec<Record<'static>>, String> {
    let size = header.uncompressed_size;
    if size > chunk_size_limit(data.len()) {
        return Err(format!("it claims {size} uncompressed bytes from {} compressed ones", data.len()));
    }
    let inflated: Cow<[u8]> = match header.compression.as_str() {
        "" => Cow::Borrowed(data),
        "zstd" => Cow::Owned(zstd::bulk::decompress(data, size as usize).map_err(|e| format!("zstd: {e}"))?),
        "lz4" => {
            let mut out = Vec::new();
            let decoder = lz4::Decoder::new(data).map_err(|e| format!("lz4: {e}"))?;
            std::io::Read::read_to_end(&mut std::io::Read::take(decoder, size), &mut out)
                .map_err(|e| format!("lz4: {e}"))?;
            Cow::Owned(out)
        }
        other => return Err(format!("unsupported compression {other:?}")),
    };
    if inflated.len() as u64 != size {
        return Err(format!("it inflates to {} bytes, its header says {size}", inflated.len()));
    }
    let crc = crc32fast::hash(&inflated);
    if header.uncompressed_crc != 0 && crc != header.uncompressed_crc {
        return Err(format!("CRC {crc:08x}, its header says {:08x}", header.uncompressed_crc));
    }
    mcap::read::LinearReader::sans_magic(&inflated)
        .map(|record| record.map(Record::into_owned).map_err(|e| e.to_string()))
        .collect()
}

/// Messages in file order, with their channels; see [`Bag::messages`].
pub struct Messages<'a> {
    records: Records<'a>,
    schemas: HashMap<u16, Arc<mcap::Schema<'a>>>,
    channels: HashMap<u16, Arc<mcap::Channel<'a>>>,
    done: bool,
}

impl<'a> Messages<'a> {
    /// Keeps a schema or channel for the messages that follow; a channel must name a known schema (or none, 0).
    fn learn(&mut self, record: Record<'a>) -> Result<(), String> {
        match record {
            Record::Schema { header, data } => {
                let schema = mcap::Schema { id: header.id, name: header.name, encoding: header.encoding, data };
                self.schemas.insert(header.id, Arc::new(schema));
            }
            Record::Channel(channel) => {
                let schema = match channel.schema_id {
                    0 => None,
                    id => Some(
                        self.schemas
                            .get(&id)
                            .cloned()
                            .ok_or(format!("channel {} names schema {id}, which no record defined", channel.topic))?,
                    ),
                };
                let channel = mcap::Channel {
                    id: channel.id,
                    topic: channel.topic,
                    schema,
                    message_encoding: channel.message_encoding,
                    metadata: channel.metadata,
                };
                self.channels.insert(channel.id, Arc::new(channel));
            }
            _ => {}
        }
        Ok(())
    }
}

impl<'a> Iterator for Messages<'a> {
    type Item = Result<BagMessage<'a>, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        while !self.done {
            let error = match self.records.next()? {
                Ok(Record::Message { header, data }) => match self.channels.get(&header.channel_id) {
                    Some(channel) => {
                        return Some(Ok(BagMessage {
                            channel: channel.clone(),
                            log_time: header.log_time,
                            publish_time: header.publish_time,
                            data,
                        }));
                    }
                    None => format!("a message on channel {}, which no record defined", header.channel_id),
                },
                Ok(record) => match self.learn(record) {
                    Ok(()) => continue,
                    Err(detail) => detail,
                },
                Err(e) => {
                    self.done = true;
                    return Some(Err(e));
                }
            };
            self.done = true;
            return Some(Err(BagError::Malformed { path: self.records.bag.path.clone(), detail: error }));
        }
        None
    }
}

impl Bag {
    pub fn open(path: &Path) -> Result<Bag, BagError> {
        let io = |source| BagError::io(path, source);
        if path.is_dir() {
            return Err(BagError::Folder { path: path.to_path_buf() });
        }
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
        guarded(&self.path, || {
            let mut records =
                mcap::read::LinearReader::new_with_options(&self.map, mcap::read::Options::IgnoreEndMagic.into())
                    .map_err(|e| self.corrupt(e))?;
            match records.next() {
                Some(Ok(mcap::records::Record::Header(h))) => Ok((h.profile, h.library)),
                Some(Err(e)) => Err(self.corrupt(e)),
                _ => Err(BagError::NotMcap { path: self.path.clone() }),
            }
        })
    }

    /// Whether the file ends with its footer and magic (a clean close).
    pub fn is_complete(&self) -> bool {
        guarded(&self.path, || Ok(mcap::read::footer(&self.map).is_ok())).unwrap_or(false)
    }

    /// The summary of a complete file.
    pub fn summary(&self) -> Result<mcap::Summary, BagError> {
        if !self.is_complete() {
            return Err(self.truncated("no footer or end magic"));
        }
        guarded(&self.path, || match mcap::Summary::read(&self.map) {
            Ok(Some(summary)) => Ok(summary),
            Ok(None) => Err(self.truncated("no summary section")),
            Err(e) => Err(self.corrupt(e)),
        })
    }

    /// The recorder's `sf_rssm` metadata record (version, policy, checkpoint, max_steer, ...) merged with its
    /// `sf_rssm_end` (`last_file`); empty when the file has no summary to find them by (cut off) or no such record
    /// (another recorder).
    pub fn recording_metadata(&self) -> std::collections::BTreeMap<String, String> {
        let mut recording = std::collections::BTreeMap::new();
        let Ok(summary) = self.summary() else { return recording };
        for index in
            summary.metadata_indexes.iter().filter(|i| [RECORDING_RECORD, END_RECORD].contains(&i.name.as_str()))
        {
            if let Ok(m) =
                guarded(&self.path, || mcap::read::metadata(self.bytes(), index).map_err(|e| self.corrupt(e)))
            {
                recording.extend(m.metadata);
            }
        }
        recording
    }

    /// Every record in file order, the chunks' records in place of the chunks (see [`Records`]).
    pub fn records(&self) -> Result<Records<'_>, BagError> {
        let options = mcap::read::Options::IgnoreEndMagic.into();
        let file = mcap::read::LinearReader::new_with_options(&self.map, options).map_err(|e| self.corrupt(e))?;
        Ok(Records { bag: self, file, chunk: Vec::new().into_iter(), done: false })
    }

    /// Every message in file order. A cut-off file yields its complete chunks, then a `Truncated` error.
    pub fn messages(&self) -> Result<Messages<'_>, BagError> {
        Ok(Messages { records: self.records()?, schemas: HashMap::new(), channels: HashMap::new(), done: false })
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

/// The `.mcap` files among `paths`: files as given, folders searched with their subfolders, sorted.
pub fn bag_files(paths: &[PathBuf]) -> Result<Vec<PathBuf>, BagError> {
    let mut files = Vec::new();
    for path in paths {
        if path.is_dir() {
            files.extend(files_under(path)?.into_iter().filter(|f| f.extension().is_some_and(|x| x == "mcap")));
        } else {
            files.push(path.clone());
        }
    }
    Ok(files)
}

/// The `.mcap` files of one path a bag tool was given (a file, or a bag folder with its subfolders); a folder
/// without any is an error.
pub fn bag_files_of(path: &Path) -> Result<Vec<PathBuf>, BagError> {
    let files = bag_files(&[path.to_path_buf()])?;
    if files.is_empty() {
        return Err(BagError::NoBagFiles { path: path.to_path_buf() });
    }
    Ok(files)
}

/// Every file in `dir` and its subfolders (a campaign round's collectors record into one each), sorted.
pub fn files_under(dir: &Path) -> Result<Vec<PathBuf>, BagError> {
    fn walk(dir: &Path, found: &mut Vec<PathBuf>) -> Result<(), BagError> {
        let entries = std::fs::read_dir(dir).map_err(|source| BagError::io(dir, source))?;
        for path in entries.filter_map(|e| e.ok().map(|e| e.path())) {
            if path.is_dir() {
                walk(&path, found)?;
            } else {
                found.push(path);
            }
        }
        Ok(())
    }
    let mut found = Vec::new();
    walk(dir, &mut found)?;
    found.sort();
    Ok(found)
}
