//! The SF-RSSM world model in pure tch: no files, no ROS.
pub mod dists;
