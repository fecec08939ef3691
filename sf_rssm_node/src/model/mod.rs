//! The SF-RSSM world model in pure tch (and its camera encoder at batch one in plain Rust): no files, no ROS.
pub mod behavior;
pub mod dists;
pub mod fused;
pub mod nets;
pub mod plain;
pub mod precision;
pub mod returns;
pub mod rssm;
pub mod world_model;
