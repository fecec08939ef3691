//! `builtin_interfaces`: [Time](../../msg/builtin_interfaces/Time.msg).
use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds since the epoch of the clock in use.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// A time from whole nanoseconds; negative input clamps to zero, far future saturates at i32 seconds.
    pub fn from_nanos(ns: i64) -> Self {
        let ns = ns.max(0);
        let sec = (ns / 1_000_000_000).min(i32::MAX as i64) as i32;
        Time { sec, nanosec: (ns % 1_000_000_000) as u32 }
    }

    pub fn from_secs_f64(s: f64) -> Self {
        Self::from_nanos((s * 1e9).round() as i64)
    }

    pub fn nanos(self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }
}

crate::ros_message!(Time => "builtin_interfaces/msg/Time");
