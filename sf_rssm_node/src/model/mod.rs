//! The SF-RSSM world model in pure tch: no files, no ROS.
pub mod behavior;
pub mod dists;
pub mod nets;
pub mod returns;
pub mod rssm;
pub mod world_model;
