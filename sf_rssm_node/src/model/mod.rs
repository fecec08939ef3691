//! The SF-RSSM world model in pure tch: no files, no ROS.
pub mod dists;
pub mod nets;
pub mod rssm;
pub mod world_model;
