//! Recording every subscribed and published topic to rosbag2-compatible MCAP, off the control path.
//!
//! The control loop hands each message to the writer thread through an [`OffPath`] and never waits: the messages
//! of a step go once its command is out, and a full queue counts them as dropped. The writer thread encodes, writes, closes a chunk at least every
//! `flush_interval` (so a killed node loses at most about that much), and splits files by size or duration.
//! A failed write (a full disk) leaves the MCAP writer unusable: recording stops there, the file is kept as written
//! so far (`sf-rssm bag recover` makes it whole), and every message after it is counted as a record error, while
//! the control loop drives on.
//!
//! The folder is a rosbag2 bag: its `metadata.yaml` describes the files closed whole so far, rewritten at every
//! split and at a clean stop. A folder that already holds a bag is refused, so the metadata describes exactly the
//! files of this recording.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context as _, Result};
use msgs::contract::TopicSpec;
use msgs::{CdrError, RosMessage};

use super::offpath::OffPath;
use crate::data::bag_folder::{self, BagMetadata, RecordedFile};
use crate::data::writer::BagWriter;
use crate::data::{FILE_INDEX_KEY, LAST_FILE_KEY, RECORDING_KEY};

/// Messages the queue holds before it drops (at 4 inputs + 2 outputs per step: about 170 steps).
const QUEUE_CAPACITY: usize = 1024;

#[derive(Debug, Clone)]
pub struct RecorderOptions {
    pub dir: PathBuf,
    pub topics: Vec<TopicSpec>,
    /// Start a new file past this many bytes; 0 never splits by size.
    pub split_bytes: u64,
    /// Start a new file after this long; zero never splits by time.
    pub split_duration: Duration,
    pub flush_interval: Duration,
    /// Written into every file's `sf_rssm` metadata record.
    pub metadata: BTreeMap<String, String>,
}

#[derive(Debug, Default)]
pub struct RecorderStats {
    pub written: AtomicU64,
    pub dropped: Arc<AtomicU64>,
    pub errors: AtomicU64,
    pub files: AtomicU64,
}

/// A message on its way to the writer (or the Foxglove viewer); encoding happens on that thread.
pub trait Encode: Send {
    fn encode(&self) -> Result<Vec<u8>, CdrError>;
}

impl<M: RosMessage + Send> Encode for M {
    fn encode(&self) -> Result<Vec<u8>, CdrError> {
        msgs::encode(self)
    }
}

struct Entry {
    topic: String,
    log_time: u64,
    publish_time: u64,
    message: Box<dyn Encode>,
}

pub struct Recorder {
    queue: OffPath<Entry, Vec<PathBuf>>,
    pub stats: Arc<RecorderStats>,
}

pub fn unix_nanos(t: SystemTime) -> u64 {
    t.duration_since(SystemTime::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

impl Recorder {
    /// Starts recording into `options.dir`, created if needed; a folder that already holds a bag is refused.
    pub fn start(options: RecorderOptions) -> Result<Recorder> {
        bag_folder::ensure_fresh(&options.dir)?;
        std::fs::create_dir_all(&options.dir).with_context(|| format!("creating {}", options.dir.display()))?;
        let stats = Arc::new(RecorderStats::default());
        let mut writer = FileSeries::new(options, stats.clone());
        writer.open_next()?;
        let queue = OffPath::spawn("sf-rssm-recorder", QUEUE_CAPACITY, stats.dropped.clone(), move |entries| {
            writer.run(entries)
        })?;
        Ok(Recorder { queue, stats })
    }

    /// Holds one message for the writer until [`Recorder::hand_over`]; never blocks.
    pub fn record<M: RosMessage + Send + 'static>(
        &self,
        topic: &str,
        received: SystemTime,
        publish_time_ns: i64,
        message: M,
    ) {
        self.queue.push(Entry {
            topic: topic.to_string(),
            log_time: unix_nanos(received),
            publish_time: publish_time_ns.max(0) as u64,
            message: Box::new(message),
        });
    }

    /// Queues the held messages: see [`OffPath::hand_over`].
    pub fn hand_over(&self, step_answered: bool) {
        self.queue.hand_over(step_answered);
    }

    /// Drains the queue, closes the current file, and returns the files written.
    pub fn finish(self) -> Result<Vec<PathBuf>> {
        self.queue.finish().ok_or_else(|| anyhow::anyhow!("the recorder thread panicked"))
    }
}

/// Names one recorder's run: its first file's start, the process and a random tag, so that two recorders started
/// in the same second differ.
fn recording_id(started: chrono::DateTime<chrono::Utc>) -> String {
    format!("{}-{}-{:08x}", started.format("%Y%m%dT%H%M%S%.6fZ"), std::process::id(), rand::random::<u32>())
}

/// The writer thread's side: the current file and when to flush or split it.
struct FileSeries {
    options: RecorderOptions,
    stats: Arc<RecorderStats>,
    current: Option<BagWriter>,
    opened_at: Instant,
    last_flush: Instant,
    dirty: bool,
    finished: Vec<PathBuf>,
    /// The files closed whole, as the folder's metadata describes them.
    whole: Vec<RecordedFile>,
    index: u32,
}

impl FileSeries {
    fn new(mut options: RecorderOptions, stats: Arc<RecorderStats>) -> Self {
        options.metadata.entry(RECORDING_KEY.into()).or_insert_with(|| recording_id(chrono::Utc::now()));
        FileSeries {
            options,
            stats,
            current: None,
            opened_at: Instant::now(),
            last_flush: Instant::now(),
            dirty: false,
            finished: Vec::new(),
            whole: Vec::new(),
            index: 0,
        }
    }

    fn open_next(&mut self) -> Result<()> {
        self.close_current()?;
        let started = chrono::Utc::now();
        let name = format!("sf_rssm_{}_{:03}.mcap", started.format("%Y%m%dT%H%M%SZ"), self.index);
        let path = self.options.dir.join(name);
        let mut metadata = self.options.metadata.clone();
        metadata.insert(FILE_INDEX_KEY.into(), self.index.to_string());
        metadata.insert("file_started".into(), started.to_rfc3339());
        self.current = Some(BagWriter::create(&path, &self.options.topics, &metadata)?);
        self.stats.files.fetch_add(1, Ordering::Relaxed);
        self.index += 1;
        self.opened_at = Instant::now();
        Ok(())
    }

    fn close_current(&mut self) -> Result<()> {
        if let Some(writer) = self.current.take() {
            self.finished.push(writer.path().to_path_buf());
            let path = writer.finish()?;
            self.describe(&path);
        }
        Ok(())
    }

    /// Adds a file closed whole to the folder's `metadata.yaml`. A failure is counted and logged; the recording
    /// goes on, and `sf-rssm bag recover DIR OUT` writes the metadata afresh.
    fn describe(&mut self, path: &Path) {
        match RecordedFile::read(path) {
            Ok(file) => self.whole.push(file),
            Err(e) => return self.error(e.into()),
        }
        if let Err(e) = BagMetadata::of(&self.whole).write(&self.options.dir) {
            self.error(e.into());
        }
    }

    fn run(mut self, receiver: mpsc::Receiver<Entry>) -> Vec<PathBuf> {
        let tick = self.options.flush_interval / 2;
        loop {
            match receiver.recv_timeout(tick) {
                Ok(entry) => self.write(entry),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            if self.dirty && self.last_flush.elapsed() >= self.options.flush_interval {
                self.flush();
            }
        }
        // A clean stop: the file open now is the recording's last.
        let last = BTreeMap::from([(LAST_FILE_KEY.to_string(), "true".to_string())]);
        if let Some(Err(e)) = self.current.as_mut().map(|writer| writer.end_metadata(last)) {
            self.error(e);
        }
        if let Err(e) = self.close_current() {
            self.error(e);
        }
        self.finished
    }

    fn write(&mut self, entry: Entry) {
        let Some(writer) = self.current.as_mut() else {
            // Recording stopped at an earlier failure: this message is lost, and counted.
            self.stats.errors.fetch_add(1, Ordering::Relaxed);
            return;
        };
        let payload = match entry.message.encode() {
            Ok(payload) => payload,
            Err(e) => return self.error(e.into()),
        };
        match writer.write(&entry.topic, entry.log_time, entry.publish_time, &payload) {
            Ok(()) => {
                self.stats.written.fetch_add(1, Ordering::Relaxed);
                self.dirty = true;
            }
            Err(e) => self.stop_recording(e),
        }
    }

    fn flush(&mut self) {
        let Some(writer) = self.current.as_mut() else { return };
        let flushed = writer.flush();
        let bytes = writer.bytes_written();
        if let Err(e) = flushed {
            return self.stop_recording(e);
        }
        self.dirty = false;
        self.last_flush = Instant::now();
        let too_big = self.options.split_bytes > 0 && bytes >= self.options.split_bytes;
        let too_old = !self.options.split_duration.is_zero() && self.opened_at.elapsed() >= self.options.split_duration;
        if (too_big || too_old)
            && let Err(e) = self.open_next()
        {
            self.stop_recording(e);
        }
    }

    /// After a failed write or a file that could not be opened: counts and logs it, keeps the file as written so
    /// far (its complete chunks), and records nothing more.
    fn stop_recording(&mut self, e: anyhow::Error) {
        self.error(e);
        self.dirty = false;
        if let Some(writer) = self.current.take() {
            let path = writer.path().to_path_buf();
            eprintln!(
                "[sf-rssm recorder] recording stopped: {} keeps what was written so far (`sf-rssm bag recover` \
                 makes it whole); later messages are counted as record errors",
                path.display()
            );
            self.finished.push(path);
        }
    }

    fn error(&self, e: anyhow::Error) {
        let n = self.stats.errors.fetch_add(1, Ordering::Relaxed) + 1;
        if n.is_power_of_two() {
            eprintln!("[sf-rssm recorder] {e:#} ({n} errors so far)");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::builtin_interfaces::Time;
    use msgs::contract::Topics;
    use msgs::rosgraph_msgs::Clock;

    fn options(dir: &Path, split_duration: Duration) -> RecorderOptions {
        RecorderOptions {
            dir: dir.to_path_buf(),
            topics: Topics::for_role("ego").all(),
            split_bytes: 0,
            split_duration,
            flush_interval: Duration::from_millis(20),
            metadata: BTreeMap::from([("policy".to_string(), "scripted".to_string())]),
        }
    }

    #[test]
    fn a_split_recording_is_described_by_its_folders_metadata_and_a_second_one_there_is_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let bags = dir.path().join("bags");
        let recorder = Recorder::start(options(&bags, Duration::from_millis(30))).expect("starts");
        // Record until the writer has split twice (it splits after a flush past 30 ms), however slow the machine.
        let deadline = Instant::now() + Duration::from_secs(60);
        let mut tick = 0;
        while recorder.stats.files.load(Ordering::Relaxed) < 3 {
            assert!(Instant::now() < deadline, "the recorder never split");
            let clock = Clock { clock: Time::from_nanos(tick * 1_000_000) };
            recorder.record("/clock", SystemTime::now(), tick * 1_000_000, clock);
            recorder.hand_over(true);
            tick += 1;
            std::thread::sleep(Duration::from_millis(1));
        }
        let stats = recorder.stats.clone();
        let files = recorder.finish().expect("finishes");
        assert!(files.len() >= 3, "{files:?}");

        let metadata = BagMetadata::read(&bags).expect("metadata.yaml");
        let names: Vec<String> = files.iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect();
        assert_eq!(metadata.relative_file_paths, names, "every file of the recording, in order");
        let written = stats.written.load(Ordering::Relaxed);
        assert_eq!(written + stats.dropped.load(Ordering::Relaxed), tick as u64);
        assert_eq!(metadata.message_count, written);
        let clock = metadata.topics_with_message_count.iter().find(|t| t.topic_metadata.name == "/clock").unwrap();
        assert_eq!(clock.message_count, written);
        assert_eq!(metadata.files.iter().map(|f| f.message_count).sum::<u64>(), written);
        assert_eq!(metadata.custom_data.unwrap().get("policy").map(String::as_str), Some("scripted"));

        let again = Recorder::start(options(&bags, Duration::ZERO)).err().expect("refused").to_string();
        assert!(again.contains("already holds metadata.yaml and"), "{again}");
        assert_eq!(std::fs::read_dir(&bags).unwrap().count(), files.len() + 1, "nothing was added");
    }
}
