//! Bags: rosbag2-compatible MCAP writing and reading, the bag tools, and bags -> aligned training steps.
//!
//! File reading lives in `bag` and `writer`; `align` and `dataset` turn decoded messages into episodes and
//! sequences without touching files.
pub mod align;
pub mod bag;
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
