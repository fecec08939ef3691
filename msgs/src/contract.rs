//! The contract's topics and their types, for one ego role, read from `msgs/contract.json`: the bridge
//! (`sim_bridge.contract`) reads the same file, so both sides name every topic from one place. The README's
//! topic table mirrors it; the node, the recorder and the bag tools all take their names from here.
use std::collections::BTreeMap;
use std::sync::OnceLock;

const CONTRACT_JSON: &str = include_str!("../contract.json");

/// Who publishes a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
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

#[derive(serde::Deserialize)]
struct Entry {
    /// The topic's name, with `{role}` for the ego's role.
    name: String,
    #[serde(rename = "type")]
    type_name: String,
    origin: Origin,
}

#[derive(serde::Deserialize)]
struct Contract {
    topics: BTreeMap<String, Entry>,
}

fn contract() -> &'static Contract {
    static CONTRACT: OnceLock<Contract> = OnceLock::new();
    CONTRACT.get_or_init(|| serde_json::from_str(CONTRACT_JSON).expect("msgs/contract.json parses"))
}

fn entry(key: &str) -> &'static Entry {
    contract().topics.get(key).unwrap_or_else(|| panic!("msgs/contract.json names no topic {key:?}"))
}

/// A ROS namespace for [`Topics::in_namespace`]: empty, or `/` followed by name segments of letters, digits
/// and `_` (not starting with a digit) separated by `/`.
pub fn check_namespace(namespace: &str) -> Result<(), String> {
    let segment_ok = |s: &str| {
        s.chars().next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
            && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
    };
    match namespace.strip_prefix('/') {
        _ if namespace.is_empty() => Ok(()),
        Some(rest) if rest.split('/').all(segment_ok) => Ok(()),
        _ => Err(format!("namespace {namespace:?} must be empty or like /c0 or /fleet/car_1 (no trailing /)")),
    }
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

/// The contract file's keys, in the order [`Topics::all`] lists them.
const KEYS: [&str; 9] =
    ["clock", "camera", "odometry", "sim_status", "cmd_vel", "action", "curiosity", "prediction", "diagnostics"];

impl Topics {
    pub fn for_role(role: &str) -> Self {
        Topics::in_namespace("", role)
    }

    /// Every topic under the ROS namespace `namespace` (`/c0`: `/c0/clock`, `/c0/ego/odom`, ...; empty: the
    /// contract's names), as a launch file's namespace or `__ns` would put them: several cars share a ROS domain
    /// without seeing each other's clock, status or commands. Check it first with [`check_namespace`].
    pub fn in_namespace(namespace: &str, role: &str) -> Self {
        let name = |key| format!("{namespace}{}", entry(key).name.replace("{role}", role));
        Topics {
            clock: name("clock"),
            camera: name("camera"),
            odometry: name("odometry"),
            sim_status: name("sim_status"),
            cmd_vel: name("cmd_vel"),
            action: name("action"),
            curiosity: name("curiosity"),
            prediction: name("prediction"),
            diagnostics: name("diagnostics"),
        }
    }

    fn names(&self) -> [&String; 9] {
        [
            &self.clock,
            &self.camera,
            &self.odometry,
            &self.sim_status,
            &self.cmd_vel,
            &self.action,
            &self.curiosity,
            &self.prediction,
            &self.diagnostics,
        ]
    }

    /// Every contract topic with its ROS type and publisher.
    pub fn all(&self) -> Vec<TopicSpec> {
        KEYS.iter()
            .zip(self.names())
            .map(|(key, name)| {
                let entry = entry(key);
                TopicSpec { name: name.clone(), type_name: entry.type_name.as_str(), origin: entry.origin }
            })
            .collect()
    }

    /// The spec of a topic name, if it is part of the contract.
    pub fn find(&self, name: &str) -> Option<TopicSpec> {
        self.all().into_iter().find(|t| t.name == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RosMessage;
    use crate::diagnostic_msgs::DiagnosticArray;
    use crate::geometry_msgs::TwistStamped;
    use crate::nav_msgs::Odometry;
    use crate::rosgraph_msgs::Clock;
    use crate::sensor_msgs::{Image, Joy};
    use crate::std_msgs::Float32;

    #[test]
    fn the_contract_files_types_are_the_message_structs_types() {
        let topics = Topics::for_role("car7");
        let type_of = |name: &String| topics.find(name).expect("in the contract").type_name;
        let expected = [
            (&topics.clock, Clock::TYPE_NAME, Origin::Bridge),
            (&topics.camera, Image::TYPE_NAME, Origin::Bridge),
            (&topics.odometry, Odometry::TYPE_NAME, Origin::Bridge),
            (&topics.sim_status, DiagnosticArray::TYPE_NAME, Origin::Bridge),
            (&topics.cmd_vel, TwistStamped::TYPE_NAME, Origin::Node),
            (&topics.action, Joy::TYPE_NAME, Origin::Node),
            (&topics.curiosity, Float32::TYPE_NAME, Origin::Node),
            (&topics.prediction, Image::TYPE_NAME, Origin::Node),
            (&topics.diagnostics, DiagnosticArray::TYPE_NAME, Origin::Node),
        ];
        for (name, type_name, origin) in expected {
            assert_eq!(type_of(name), type_name, "{name}");
            assert_eq!(topics.find(name).map(|t| t.origin), Some(origin), "{name}");
        }
        assert_eq!(contract().topics.len(), KEYS.len(), "every topic in the file is a field of Topics");
        assert_eq!(topics.camera, "/car7/camera/image_raw");
        assert_eq!(topics.sim_status, "/sim/status", "shared by every role");
    }

    #[test]
    fn a_namespace_prefixes_every_topic() {
        let topics = Topics::in_namespace("/c1", "ego");
        let plain = Topics::for_role("ego");
        for (spaced, plain) in topics.all().iter().zip(plain.all()) {
            assert_eq!(spaced.name, format!("/c1{}", plain.name));
        }
        assert_eq!(topics.sim_status, "/c1/sim/status");
        for good in ["", "/c0", "/fleet/car_1", "/_x"] {
            assert_eq!(check_namespace(good), Ok(()), "{good}");
        }
        for bad in ["c0", "/", "/c0/", "/0c", "/a b", "//a", "/a-b"] {
            assert!(check_namespace(bad).is_err(), "{bad}");
        }
    }
}
