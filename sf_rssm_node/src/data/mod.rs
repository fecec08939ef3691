//! Bags: rosbag2-compatible MCAP writing and reading, the bag tools, and bags -> aligned training steps.
//!
//! File reading lives in `bag` and `writer`, a bag folder's rosbag2 `metadata.yaml` in `bag_folder`; `align`
//! and `dataset` turn decoded messages into episodes and sequences without touching files.
pub mod align;
pub mod bag;
pub mod bag_folder;
pub mod batch;
pub mod dataset;
pub mod inspect;
pub mod npy;
pub mod recover;
pub mod writer;

/// The recording metadata key of the steering range [rad] the bag's normalised actions were scaled by.
pub const MAX_STEER_KEY: &str = "max_steer";
/// The recording's ROS namespace in the `sf_rssm` metadata (absent or empty: none); its role is under `role`.
pub const NAMESPACE_KEY: &str = "namespace";
/// The recording a file belongs to (one recorder's run), and its place in it from 0: a split recording's files are
/// read as one stream, so that a step straddling a split, and its episode, come out whole.
pub const RECORDING_KEY: &str = "recording";
pub const FILE_INDEX_KEY: &str = "file_index";
/// Set (to "true") in the [`END_RECORD`] of the file a recording ended with, written at a clean stop: a following
/// learner settles the recording's last steps there instead of waiting for a next file.
pub const LAST_FILE_KEY: &str = "last_file";
/// The MCAP metadata records of a recording: `sf_rssm` (written as a file opens: version, policy, recording, ...)
/// and `sf_rssm_end` (written as it closes cleanly); readers of this crate merge the two, and other readers that
/// look a record up by name keep finding one `sf_rssm`.
pub const RECORDING_RECORD: &str = "sf_rssm";
pub const END_RECORD: &str = "sf_rssm_end";
