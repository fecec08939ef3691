//! Bags -> episodes of aligned steps in memory -> uniformly sampled training sequences.
//!
//! All steps of all episodes sit back to back in flat arrays, images as uint8 (`[n, h, w, 3]`), so memory stays
//! near the raw pixel bytes. Episodes start where the node's rule says ([`EpisodeStarts`]: after an end, a new
//! episode number, a step counter that does not advance, the sim clock going back) or a new recording begins; a
//! split recording's files are one stream, as rosbag2 reads a split bag ([`Stream`]). `is_first` marks each start,
//! and also where steps of two recordings meet in the arrays (a following learner takes in collectors' files as
//! they close, interleaved), since a sequence must not run from one recording into another.
//! `is_last` is set on a step whose status says terminated or truncated; `is_terminal` only on terminated (a time
//! limit is not terminal).
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use msgs::contract::Topics;
use rand::Rng;

use super::align::{AlignStats, AlignedStep, Aligner};
use super::bag::{Bag, BagError, Decoded, bag_files, decode_any};
pub use super::batch::Batch;
use crate::model::world_model::{Measurements, measurements_of};
use crate::steps::EpisodeStarts;

/// The status fields kept per step beside the training tensors.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct StepInfo {
    pub stamp_ns: i64,
    pub episode: u64,
    pub step: u64,
    pub speed: f32,
    pub lane_offset: f32,
    pub heading_error: f32,
    pub progress: f32,
    pub collision_impulse: f32,
}

#[derive(Debug, Default, Clone, Copy, serde::Serialize)]
pub struct LoadStats {
    pub files: usize,
    pub messages: u64,
    pub undecodable: u64,
    pub episodes: usize,
    /// Episodes whose first step in the bags is not the bridge's step 0 (the recording began mid-episode).
    pub partial_episodes: usize,
    #[serde(flatten)]
    pub align: AlignStats,
}

/// Steps in flat arrays, one entry per step; images are `[n, height, width, 3]` uint8.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Steps {
    pub images: Vec<u8>,
    pub actions: Vec<[f32; 2]>,
    pub rewards: Vec<f32>,
    pub is_first: Vec<bool>,
    pub is_last: Vec<bool>,
    pub is_terminal: Vec<bool>,
    /// The bridge's privileged expert action at this step (acceleration [m/s^2], steering [rad]); NaN where the
    /// status had none.
    pub expert: Vec<[f32; 2]>,
    /// The world model's measurements (`measurements_of`: speed, lane offset, heading error, the radar's gap and
    /// closing speed).
    pub measurements: Vec<Measurements>,
    /// Recorded by a demonstrator (the lane keeper or the expert, per the bag's `policy` metadata): the
    /// actions behaviour cloning may learn from.
    pub is_demo: Vec<bool>,
}

impl Steps {
    fn with_capacity(steps: usize, frame_bytes: usize) -> Self {
        Steps {
            images: Vec::with_capacity(steps * frame_bytes),
            actions: Vec::with_capacity(steps),
            rewards: Vec::with_capacity(steps),
            is_first: Vec::with_capacity(steps),
            is_last: Vec::with_capacity(steps),
            is_terminal: Vec::with_capacity(steps),
            is_demo: Vec::with_capacity(steps),
            measurements: Vec::with_capacity(steps),
            expert: Vec::with_capacity(steps),
        }
    }

    /// Appends `other[range]`.
    fn extend_from(&mut self, other: &Steps, range: std::ops::Range<usize>, frame_bytes: usize) {
        self.images.extend_from_slice(&other.images[range.start * frame_bytes..range.end * frame_bytes]);
        self.actions.extend_from_slice(&other.actions[range.clone()]);
        self.rewards.extend_from_slice(&other.rewards[range.clone()]);
        self.is_first.extend_from_slice(&other.is_first[range.clone()]);
        self.is_last.extend_from_slice(&other.is_last[range.clone()]);
        self.is_terminal.extend_from_slice(&other.is_terminal[range.clone()]);
        self.is_demo.extend_from_slice(&other.is_demo[range.clone()]);
        self.measurements.extend_from_slice(&other.measurements[range.clone()]);
        self.expert.extend_from_slice(&other.expert[range]);
    }
}

/// One recording read across its files, in order.
struct Stream {
    aligner: Aligner,
    episode_starts: EpisodeStarts,
    /// The `file_index` the next file of the recording must have to continue it.
    next_file: u64,
    /// Whether the recording was made by a demonstrator.
    demo: bool,
}

impl std::fmt::Debug for Stream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stream").field("next_file", &self.next_file).field("demo", &self.demo).finish()
    }
}

#[derive(Debug, Default)]
pub struct Dataset {
    pub height: u32,
    pub width: u32,
    pub steps: Steps,
    pub info: Vec<StepInfo>,
    pub stats: LoadStats,
    /// Each file's steering range from its recording metadata (highway-env's pi/4 for a file recorded before
    /// the range was a setting; None for a cut-off file, whose metadata cannot be found).
    pub max_steer: Vec<(PathBuf, Option<f64>)>,
    /// The recordings whose next file may still come, by recording id: their steps still open and where their
    /// episodes start carry over to that file.
    streams: HashMap<String, Stream>,
    /// The recording of the last step appended.
    last_stream: Option<String>,
    /// The frame size every file must have: the one asked for, else the first file's.
    image_size: Option<(u32, u32)>,
}

/// The topics a bag was recorded under, from the role and namespace in its `sf_rssm` metadata; `default_role`
/// and no namespace for a bag without them.
pub fn recorded_topics(recording: &BTreeMap<String, String>, default_role: &str) -> Topics {
    let role = recording.get("role").map_or(default_role, String::as_str);
    let namespace = recording.get(super::NAMESPACE_KEY).map_or("", String::as_str);
    Topics::in_namespace(namespace, role)
}

/// The recording policies whose actions are demonstrations of driving.
pub const DEMONSTRATORS: &[&str] = &["scripted", "expert"];

/// Camera messages in the summaries of the complete files among `files` (cut-off files count zero).
fn camera_messages(files: &[PathBuf], default_role: &str) -> usize {
    files
        .iter()
        .filter_map(|f| {
            let bag = Bag::open(f).ok()?;
            Some((bag.summary().ok()?, bag.recording_metadata()))
        })
        .map(|(summary, recording)| {
            let camera_topic = recorded_topics(&recording, default_role).camera;
            let stats = summary.stats.unwrap_or_default();
            summary
                .channels
                .values()
                .filter(|c| c.topic == camera_topic)
                .map(|c| stats.channel_message_counts.get(&c.id).copied().unwrap_or(0) as usize)
                .sum::<usize>()
        })
        .sum()
}

/// The pixel bytes of the first camera frame of a bag, 0 if it has none.
fn first_frame_bytes(bag: &Bag, default_role: &str) -> usize {
    let camera_topic = recorded_topics(&bag.recording_metadata(), default_role).camera;
    let Ok(messages) = bag.messages() else { return 0 };
    messages
        .filter_map(Result::ok)
        .find(|m| m.topic() == camera_topic)
        .and_then(|m| msgs::decode::<msgs::sensor_msgs::Image>(&m.data).ok())
        .map(|image| (image.width as usize).saturating_mul(image.height as usize).saturating_mul(3))
        .unwrap_or(0)
}

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error(transparent)]
    Bag(#[from] BagError),
    #[error("no .mcap files in {0}")]
    NoFiles(String),
    #[error("{have} steps in the bags, fewer than one sequence of {length}")]
    TooShort { have: usize, length: usize },
    #[error("{}: recorded with a steering range of {recorded} rad, the run uses {wanted} (action.max_steer); record \
             with `sf-rssm drive --max-steer {wanted}` or train with --set action.max_steer={recorded}", file.display())]
    SteeringRange { file: PathBuf, recorded: f64, wanted: f64 },
}

impl Dataset {
    pub fn len(&self) -> usize {
        self.steps.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.steps.rewards.is_empty()
    }

    pub fn frame_bytes(&self) -> usize {
        self.height as usize * self.width as usize * 3
    }

    pub fn image(&self, i: usize) -> &[u8] {
        let n = self.frame_bytes();
        &self.steps.images[i * n..(i + 1) * n]
    }

    /// No steps yet; files added later must have frames of `image_size` (or of the first file's size).
    pub fn empty(image_size: Option<(u32, u32)>) -> Dataset {
        Dataset { image_size, ..Dataset::default() }
    }

    /// Loads every bag in `paths` (files or directories), in file-name order. Each file's topics are those it
    /// was recorded under (the role and namespace in its `sf_rssm` metadata; `role` for a file without them), so
    /// the bags of collectors under different namespaces load together.
    pub fn load(paths: &[PathBuf], role: &str, image_size: Option<(u32, u32)>) -> Result<Dataset, DatasetError> {
        let files = bag_files(paths)?;
        if files.is_empty() {
            let shown: Vec<String> = paths.iter().map(|p| p.display().to_string()).collect();
            return Err(DatasetError::NoFiles(shown.join(", ")));
        }
        let mut dataset = Dataset::empty(image_size);
        dataset.add_files(&files, role)?;
        dataset.finish_recordings();
        Ok(dataset)
    }

    /// Appends the steps of `files`, in order, to those loaded so far. A file that continues a recording already
    /// read (its next `file_index`) continues its stream; the steps still open at the end of a file wait for the
    /// recording's next one, or for [`Dataset::finish_recordings`].
    pub fn add_files(&mut self, files: &[PathBuf], role: &str) -> Result<(), DatasetError> {
        let total: u64 = files.iter().map(|f| std::fs::metadata(f).map(|m| m.len()).unwrap_or(0)).sum();
        let progress = ProgressBar::new(total).with_style(
            ProgressStyle::with_template("loading bags {bar:30} {bytes}/{total_bytes} {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        if total < 64 << 20 {
            progress.set_draw_target(indicatif::ProgressDrawTarget::hidden());
        }
        // Reserve the images once from the summaries' camera counts: growing by doubling would briefly hold up
        // to three times the pixels. The counts are the files' word, so a reservation beyond what they could hold
        // (at 64 times compression) is skipped, and a failed one is not fatal (tests/fuzz.rs: a corrupt statistics
        // record claimed 1e17 bytes of frames).
        let frames = camera_messages(files, role);
        let frame_bytes = match self.image_size {
            Some((w, h)) => w as usize * h as usize * 3,
            None => files.first().and_then(|f| Bag::open(f).ok()).map_or(0, |bag| first_frame_bytes(&bag, role)),
        };
        let pixels = frames.saturating_mul(frame_bytes);
        if pixels as u64 <= total.saturating_mul(64) {
            let _ = self.steps.images.try_reserve_exact(pixels);
        }
        for file in files {
            self.add_file(file, role, &progress)?;
        }
        progress.finish_and_clear();
        Ok(())
    }

    /// Settles the steps the recordings still hold open (the end of the input): the last steps of every
    /// recording's last file. Returns how many steps that added.
    pub fn finish_recordings(&mut self) -> usize {
        let before = self.len();
        for id in self.streams.keys().cloned().collect::<Vec<_>>() {
            self.end_stream(&id);
        }
        self.len() - before
    }

    fn end_stream(&mut self, id: &str) {
        let Some(mut stream) = self.streams.remove(id) else { return };
        let mut steps = Vec::new();
        stream.aligner.finish(&mut steps);
        self.append(&mut steps, id, &mut stream);
        let a = stream.aligner.stats();
        let s = &mut self.stats.align;
        s.steps += a.steps;
        s.dropped_steps += a.dropped_steps;
        s.rejected_parts += a.rejected_parts;
        s.late_parts += a.late_parts;
    }

    /// The stream `file` continues, or a new one (after settling what an earlier stream of its recording held,
    /// where a file of it is missing). A file without a recording id (recorded before the key existed, or by
    /// another tool) is a recording of its own.
    fn stream_for(&mut self, file: &Path, recording: &BTreeMap<String, String>) -> (String, Stream) {
        let id = recording.get(super::RECORDING_KEY).cloned().unwrap_or_else(|| file.display().to_string());
        let index = recording.get(super::FILE_INDEX_KEY).and_then(|i| i.parse::<u64>().ok()).unwrap_or(0);
        if self.streams.get(&id).is_some_and(|s| s.next_file != index) {
            self.end_stream(&id);
        }
        let stream = self.streams.remove(&id).unwrap_or_else(|| Stream {
            aligner: Aligner::new(self.image_size),
            episode_starts: EpisodeStarts::default(),
            next_file: 0,
            demo: recording.get("policy").is_some_and(|p| DEMONSTRATORS.contains(&p.as_str())),
        });
        (id, Stream { next_file: index + 1, ..stream })
    }

    fn add_file(&mut self, file: &Path, role: &str, progress: &ProgressBar) -> Result<(), DatasetError> {
        let bag = Bag::open(file)?;
        let recording = bag.recording_metadata();
        let max_steer = match recording.get(super::MAX_STEER_KEY) {
            Some(v) => v.parse::<f64>().ok(),
            None => bag.is_complete().then_some(crate::vehicle::LEGACY_MAX_STEER),
        };
        self.max_steer.push((file.to_path_buf(), max_steer));
        let topics = recorded_topics(&recording, role);
        let (id, mut stream) = self.stream_for(file, &recording);
        let mut steps = Vec::new();
        let mut since_update = 0u64;
        for message in bag.messages()? {
            let message = message?;
            self.stats.messages += 1;
            let topic = message.topic();
            let wanted = topic == topics.camera
                || topic == topics.odometry
                || topic == topics.sim_status
                || topic == topics.action
                || topic == topics.clock;
            if !wanted {
                continue;
            }
            match decode_any(message.type_name(), &message.data) {
                Ok(Decoded::Clock(clock)) if topic == topics.clock => {
                    if stream.aligner.clock(&clock) {
                        // The steps before the restart are the old simulator's; the next one starts an episode.
                        self.append(&mut steps, &id, &mut stream);
                        stream.episode_starts.interrupt();
                    }
                }
                Ok(Decoded::Image(image)) if topic == topics.camera => stream.aligner.camera(image, &mut steps),
                Ok(Decoded::Odometry(odom)) if topic == topics.odometry => stream.aligner.odometry(&odom, &mut steps),
                Ok(Decoded::Diagnostics(status)) if topic == topics.sim_status => {
                    stream.aligner.status(&status, &mut steps)
                }
                Ok(Decoded::Joy(joy)) if topic == topics.action => stream.aligner.action(&joy, &mut steps),
                _ => self.stats.undecodable += 1,
            }
            since_update += message.data.len() as u64;
            if since_update > 4 << 20 {
                progress.inc(since_update);
                since_update = 0;
                progress.set_message(format!("{} steps", self.len() + steps.len()));
            }
            if steps.len() >= 256 {
                self.append(&mut steps, &id, &mut stream);
            }
        }
        self.append(&mut steps, &id, &mut stream);
        self.image_size = self.image_size.or(stream.aligner.image_size());
        self.streams.insert(id.clone(), stream);
        if recording.get(super::LAST_FILE_KEY).is_some_and(|v| v == "true") {
            self.end_stream(&id);
        }
        self.stats.files += 1;
        progress.inc(since_update);
        Ok(())
    }

    /// Checks that every bag's actions were normalised by `max_steer` [rad]: actions of another range mean
    /// other steering angles, and training on them would teach the wrong car.
    pub fn check_max_steer(&self, max_steer: f64) -> Result<(), DatasetError> {
        // A cut-off file's metadata cannot be found: trust the folder.
        for (file, recorded) in self.max_steer.iter().filter_map(|(f, r)| Some((f, (*r)?))) {
            if (recorded - max_steer).abs() > 1e-9 {
                return Err(DatasetError::SteeringRange { file: file.clone(), recorded, wanted: max_steer });
            }
        }
        Ok(())
    }

    /// Appends aligned steps of the recording `id`, starting a new episode where the status says so.
    fn append(&mut self, steps: &mut Vec<AlignedStep>, id: &str, stream: &mut Stream) {
        for step in steps.drain(..) {
            if self.width == 0 {
                (self.width, self.height) = (step.camera.width, step.camera.height);
            }
            let status = &step.status;
            let new_episode = stream.episode_starts.starts(status);
            let recordings_meet = self.last_stream.as_deref() != Some(id);
            if recordings_meet {
                self.last_stream = Some(id.to_string());
            }
            if new_episode {
                self.stats.episodes += 1;
                if status.step != 0 {
                    self.stats.partial_episodes += 1;
                }
            }
            let steps = &mut self.steps;
            steps.images.extend_from_slice(&step.camera.rgb);
            steps.actions.push(step.action);
            steps.rewards.push(status.reward as f32);
            steps.is_first.push(new_episode || recordings_meet);
            steps.is_last.push(status.terminated || status.truncated);
            steps.is_terminal.push(status.terminated);
            steps.is_demo.push(stream.demo);
            steps.expert.push(status.expert.map_or([f32::NAN; 2], |(accel, steer)| [accel as f32, steer as f32]));
            steps.measurements.push(measurements_of(&step.odometry, status));
            self.info.push(StepInfo {
                stamp_ns: step.stamp_ns,
                episode: status.episode,
                step: status.step,
                speed: step.odometry.speed as f32,
                lane_offset: status.lane_offset as f32,
                heading_error: status.heading_error as f32,
                progress: status.progress as f32,
                collision_impulse: status.collision_impulse as f32,
            });
        }
    }

    /// Index of the first step of each episode.
    pub fn episode_starts(&self) -> Vec<usize> {
        self.steps.is_first.iter().enumerate().filter(|(_, first)| **first).map(|(i, _)| i).collect()
    }

    /// `batch` windows of `length` steps with uniformly random starts over all steps. A window may cross an
    /// episode boundary (`is_first` marks it there, as in DreamerV3); its first step is always `is_first`, since
    /// the model starts every window from its initial state. `ending_fraction` of the windows (rounded) instead
    /// each hold a termination (a step with `is_terminal`) at a uniformly random place, where the bags have one.
    pub fn sample(
        &self,
        batch: usize,
        length: usize,
        ending_fraction: f64,
        rng: &mut impl Rng,
    ) -> Result<Batch, DatasetError> {
        if self.len() < length || length == 0 {
            return Err(DatasetError::TooShort { have: self.len(), length });
        }
        let last_start = self.len() - length;
        let terminations: Vec<usize> = if ending_fraction > 0.0 {
            self.steps.is_terminal.iter().enumerate().filter(|(_, end)| **end).map(|(i, _)| i).collect()
        } else {
            Vec::new()
        };
        let around_endings =
            if terminations.is_empty() { 0 } else { (ending_fraction * batch as f64).round() as usize };
        let starts: Vec<usize> = (0..batch)
            .map(|i| {
                if i >= around_endings {
                    return rng.random_range(0..=last_start);
                }
                // Any start that puts the termination inside the window; the last start still holds it.
                let end = terminations[rng.random_range(0..terminations.len())];
                rng.random_range((end + 1).saturating_sub(length)..=end).min(last_start)
            })
            .collect();
        Ok(self.windows(&starts, length))
    }

    /// The windows starting at `starts`.
    pub fn windows(&self, starts: &[usize], length: usize) -> Batch {
        let frame_bytes = self.frame_bytes();
        let mut steps = Steps::with_capacity(starts.len() * length, frame_bytes);
        for &start in starts {
            let first = steps.is_first.len();
            steps.extend_from(&self.steps, start..start + length, frame_bytes);
            steps.is_first[first] = true;
        }
        Batch { batch: starts.len(), length, steps }
    }
}
