//! `sensor_msgs`: Image (the camera) and Joy (the raw action).
use serde::{Deserialize, Serialize};

use crate::std_msgs::Header;

/// `sensor_msgs/msg/Image`. `data` goes through serde_bytes so a frame is one copy, not one call per pixel.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/Joy`: `/sf_rssm/action` uses `axes = [steer, throttle_brake]`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Joy {
    pub header: Header,
    pub axes: Vec<f32>,
    pub buttons: Vec<i32>,
}

crate::ros_message!(Image => "sensor_msgs/msg/Image", Joy => "sensor_msgs/msg/Joy");
