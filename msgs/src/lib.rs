//! ROS 2 message types of the sf-rssm wire contract.
//!
//! Each struct mirrors its `.msg` file (kept under `msgs/msg/`, field order identical) so that serde's
//! field order is the CDR wire order. The crate also carries the `.msg` texts, for MCAP `ros2msg`
//! schemas, and the CDR framing with its 4-byte encapsulation header. No DDS and no tensors here.

pub mod builtin_interfaces;
pub mod cdr;
pub mod contract;
pub mod diagnostic_msgs;
pub mod geometry_msgs;
pub mod nav_msgs;
pub mod rosgraph_msgs;
pub mod schema;
pub mod sensor_msgs;
pub mod std_msgs;

pub use cdr::{CdrError, decode, encode};
pub use schema::{SchemaError, msg_text, schema_text};

/// A message type of the contract: serde for CDR plus its ROS name.
pub trait RosMessage: serde::Serialize + serde::de::DeserializeOwned {
    /// Fully qualified ROS name, `pkg/msg/Type`, as MCAP and rosbag2 spell it.
    const TYPE_NAME: &'static str;

    /// The package part of [`Self::TYPE_NAME`], as DDS type names need it.
    fn package() -> &'static str {
        Self::TYPE_NAME.split('/').next().unwrap_or_default()
    }

    /// The type part of [`Self::TYPE_NAME`].
    fn type_base() -> &'static str {
        Self::TYPE_NAME.rsplit('/').next().unwrap_or_default()
    }
}

/// Implements [`RosMessage`] for a list of `Type => "pkg/msg/Type"` pairs.
macro_rules! ros_message {
    ($($ty:ty => $name:literal),* $(,)?) => {
        $(impl $crate::RosMessage for $ty { const TYPE_NAME: &'static str = $name; })*
    };
}
pub(crate) use ros_message;
