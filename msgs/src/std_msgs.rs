//! `std_msgs`: Header and Float32.
use serde::{Deserialize, Serialize};

use crate::builtin_interfaces::Time;

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `std_msgs/msg/Float32`: what `/sf_rssm/curiosity` carries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Float32 {
    pub data: f32,
}

crate::ros_message!(Header => "std_msgs/msg/Header", Float32 => "std_msgs/msg/Float32");
