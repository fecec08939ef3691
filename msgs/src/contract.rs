//! The contract's topics and their types, for one ego role. The README's contract page mirrors this file;
//! the node, the recorder and the bag tools all read it from here.
use crate::RosMessage;
use crate::diagnostic_msgs::DiagnosticArray;
use crate::geometry_msgs::TwistStamped;
use crate::nav_msgs::Odometry;
use crate::rosgraph_msgs::Clock;
use crate::sensor_msgs::{Image, Joy};
use crate::std_msgs::Float32;

/// Who publishes a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    Bridge,
    Node,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicSpec {
    pub name: String,
    pub type_name: &'static str,
    pub origin: Origin,
}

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
    pub prediction: String,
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
            prediction: "/sf_rssm/prediction".into(),
            diagnostics: "/sf_rssm/diagnostics".into(),
        }
    }

    /// Every contract topic with its ROS type and publisher.
    pub fn all(&self) -> Vec<TopicSpec> {
        let spec = |name: &String, type_name, origin| TopicSpec { name: name.clone(), type_name, origin };
        vec![
            spec(&self.clock, Clock::TYPE_NAME, Origin::Bridge),
            spec(&self.camera, Image::TYPE_NAME, Origin::Bridge),
            spec(&self.odometry, Odometry::TYPE_NAME, Origin::Bridge),
            spec(&self.sim_status, DiagnosticArray::TYPE_NAME, Origin::Bridge),
            spec(&self.cmd_vel, TwistStamped::TYPE_NAME, Origin::Node),
            spec(&self.action, Joy::TYPE_NAME, Origin::Node),
            spec(&self.curiosity, Float32::TYPE_NAME, Origin::Node),
            spec(&self.prediction, Image::TYPE_NAME, Origin::Node),
            spec(&self.diagnostics, DiagnosticArray::TYPE_NAME, Origin::Node),
        ]
    }

    /// The spec of a topic name, if it is part of the contract.
    pub fn find(&self, name: &str) -> Option<TopicSpec> {
        self.all().into_iter().find(|t| t.name == name)
    }
}
