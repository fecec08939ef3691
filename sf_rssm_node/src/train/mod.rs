//! Offline training of the world model from bags: the loop, its optimiser, checkpoints, metrics and plots.
pub mod adam;
pub mod checkpoint;
pub mod metrics;
pub mod trainer;
