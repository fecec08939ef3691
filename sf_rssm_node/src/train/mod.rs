//! Offline training of the world model from bags: the loop, its optimiser, checkpoints, metrics and plots.
pub mod adam;
pub mod allocator;
mod bag_watch;
pub mod evaluate;
pub mod metrics;
pub mod trainer;
