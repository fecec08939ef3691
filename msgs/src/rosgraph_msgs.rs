//! `rosgraph_msgs`: Clock, the sim time published on `/clock`.
use serde::{Deserialize, Serialize};

use crate::builtin_interfaces::Time;

/// `rosgraph_msgs/msg/Clock`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Clock {
    pub clock: Time,
}

crate::ros_message!(Clock => "rosgraph_msgs/msg/Clock");
