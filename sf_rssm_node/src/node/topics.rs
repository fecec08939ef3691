//! The contract's topic names and QoS, in one place (the README's contract page mirrors this file).
use std::time::Duration;

use ros2_client::{
    qos::{Durability, History, WhenFull},
    QosProfile,
};

/// Topic names for one ego role (`ego` by default).
#[derive(Debug, Clone)]
pub struct Topics {
    pub clock: String,
    pub camera: String,
    pub odometry: String,
    pub sim_status: String,
    pub cmd_vel: String,
    pub action: String,
    pub curiosity: String,
    pub diagnostics: String,
}

impl Topics {
    pub fn for_role(role: &str) -> Self {
        Topics {
            clock: "/clock".into(),
            camera: format!("/{role}/camera/image_raw"),
            odometry: format!("/{role}/odom"),
            sim_status: "/sim/status".into(),
            cmd_vel: format!("/{role}/cmd_vel"),
            action: "/sf_rssm/action".into(),
            curiosity: "/sf_rssm/curiosity".into(),
            diagnostics: "/sf_rssm/diagnostics".into(),
        }
    }

    /// Every contract topic with its ROS type, for `echo` and its error message.
    pub fn all(&self) -> Vec<(&str, &'static str)> {
        vec![
            (&self.clock, "rosgraph_msgs/msg/Clock"),
            (&self.camera, "sensor_msgs/msg/Image"),
            (&self.odometry, "nav_msgs/msg/Odometry"),
            (&self.sim_status, "diagnostic_msgs/msg/DiagnosticArray"),
            (&self.cmd_vel, "geometry_msgs/msg/TwistStamped"),
            (&self.action, "sensor_msgs/msg/Joy"),
            (&self.curiosity, "std_msgs/msg/Float32"),
            (&self.diagnostics, "diagnostic_msgs/msg/DiagnosticArray"),
        ]
    }
}

/// Inputs and outputs of the lockstep loop: reliable, so no step is lost on loopback, keep-last 10 and
/// volatile like rclpy's default. A full writer queue fails after 20 ms instead of stalling the control loop.
pub const CONTRACT_QOS: QosProfile = QosProfile::publisher_default()
    .reliability_reliable(WhenFull::Wait(Duration::from_millis(20)))
    .durability(Durability::Volatile)
    .history(History::KeepLast { depth: 10 });

/// Best-effort readers match both reliable and best-effort writers: used for `/clock` (simulators usually
/// publish it best-effort) and for `echo`, which must see any publisher.
pub const LISTEN_ANY_QOS: QosProfile = QosProfile::subscription_default().history(History::KeepLast { depth: 10 });
