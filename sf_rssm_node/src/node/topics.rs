//! The QoS of the contract's topics on ros2-client; the names and types live in `msgs::contract`.
use std::time::Duration;

pub use msgs::contract::{Origin, TopicSpec, Topics};

use ros2_client::{
    QosProfile,
    qos::{Durability, History, WhenFull},
};

/// Inputs and outputs of the lockstep loop: reliable, so no step is lost on loopback, keep-last 10 and
/// volatile like rclpy's default. A full writer queue fails after 20 ms instead of stalling the control loop.
pub const CONTRACT_QOS: QosProfile = QosProfile::publisher_default()
    .reliability_reliable(WhenFull::Wait(Duration::from_millis(20)))
    .durability(Durability::Volatile)
    .history(History::KeepLast { depth: 10 });

/// Best-effort readers match both reliable and best-effort writers: used for `/clock` (simulators usually
/// publish it best-effort) and for `echo`, which must see any publisher.
pub const LISTEN_ANY_QOS: QosProfile = QosProfile::subscription_default().history(History::KeepLast { depth: 10 });
