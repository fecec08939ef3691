//! The `.msg` texts of the contract's types and the `ros2msg` schema text that MCAP and rosbag2 store.
//!
//! A schema is the root `.msg` text, then for every type it depends on (depth first, each once, in sorted
//! order at each level, as rosbag2 writes it) a line of exactly 80 `=`, a line `MSG: pkg/Type`, and that
//! type's text. rosbags insists on exactly 80 `=`.
use std::collections::BTreeSet;

/// Every `.msg` file of the contract, by its `pkg/msg/Type` name.
const MSG_FILES: &[(&str, &str)] = &[
    ("builtin_interfaces/msg/Time", include_str!("../msg/builtin_interfaces/Time.msg")),
    ("std_msgs/msg/Header", include_str!("../msg/std_msgs/Header.msg")),
    ("std_msgs/msg/Float32", include_str!("../msg/std_msgs/Float32.msg")),
    ("rosgraph_msgs/msg/Clock", include_str!("../msg/rosgraph_msgs/Clock.msg")),
    ("sensor_msgs/msg/Image", include_str!("../msg/sensor_msgs/Image.msg")),
    ("sensor_msgs/msg/Joy", include_str!("../msg/sensor_msgs/Joy.msg")),
    ("nav_msgs/msg/Odometry", include_str!("../msg/nav_msgs/Odometry.msg")),
    ("geometry_msgs/msg/Point", include_str!("../msg/geometry_msgs/Point.msg")),
    ("geometry_msgs/msg/Quaternion", include_str!("../msg/geometry_msgs/Quaternion.msg")),
    ("geometry_msgs/msg/Pose", include_str!("../msg/geometry_msgs/Pose.msg")),
    ("geometry_msgs/msg/PoseWithCovariance", include_str!("../msg/geometry_msgs/PoseWithCovariance.msg")),
    ("geometry_msgs/msg/Vector3", include_str!("../msg/geometry_msgs/Vector3.msg")),
    ("geometry_msgs/msg/Twist", include_str!("../msg/geometry_msgs/Twist.msg")),
    ("geometry_msgs/msg/TwistWithCovariance", include_str!("../msg/geometry_msgs/TwistWithCovariance.msg")),
    ("geometry_msgs/msg/TwistStamped", include_str!("../msg/geometry_msgs/TwistStamped.msg")),
    ("diagnostic_msgs/msg/DiagnosticArray", include_str!("../msg/diagnostic_msgs/DiagnosticArray.msg")),
    ("diagnostic_msgs/msg/DiagnosticStatus", include_str!("../msg/diagnostic_msgs/DiagnosticStatus.msg")),
    ("diagnostic_msgs/msg/KeyValue", include_str!("../msg/diagnostic_msgs/KeyValue.msg")),
];

const PRIMITIVES: &[&str] = &[
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64",
    "uint64", "string", "wstring",
];

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SchemaError {
    #[error("no .msg text for {0}; the contract's types are: {1}")]
    Unknown(String, String),
}

/// The `.msg` text of one type, given as `pkg/msg/Type` or `pkg/Type`.
pub fn msg_text(type_name: &str) -> Result<&'static str, SchemaError> {
    let full = qualify(type_name);
    MSG_FILES.iter().find(|(name, _)| *name == full).map(|(_, text)| *text).ok_or_else(|| {
        let known: Vec<&str> = MSG_FILES.iter().map(|(n, _)| *n).collect();
        SchemaError::Unknown(type_name.to_string(), known.join(", "))
    })
}

/// The full `ros2msg` schema of a type: its text and the texts of everything it uses.
pub fn schema_text(type_name: &str) -> Result<String, SchemaError> {
    let root = qualify(type_name);
    let mut out = msg_text(&root)?.to_string();
    let mut seen = BTreeSet::from([root.clone()]);
    append_dependencies(&root, &mut seen, &mut out)?;
    Ok(out)
}

fn append_dependencies(type_name: &str, seen: &mut BTreeSet<String>, out: &mut String) -> Result<(), SchemaError> {
    for dep in direct_dependencies(type_name)? {
        if !seen.insert(dep.clone()) {
            continue;
        }
        if !out.ends_with('\n') {
            out.push('\n');
        }
        out.push_str(&"=".repeat(80));
        out.push('\n');
        out.push_str(&format!("MSG: {}\n", dep.replace("/msg/", "/")));
        out.push_str(msg_text(&dep)?);
        append_dependencies(&dep, seen, out)?;
    }
    Ok(())
}

/// The non-primitive field types of a type, qualified and sorted.
pub fn direct_dependencies(type_name: &str) -> Result<BTreeSet<String>, SchemaError> {
    let full = qualify(type_name);
    let package = full.split('/').next().unwrap_or_default().to_string();
    let mut deps = BTreeSet::new();
    for line in msg_text(&full)?.lines() {
        let line = line.split('#').next().unwrap_or_default().trim();
        let Some(field_type) = line.split_whitespace().next() else { continue };
        let is_constant = line.split_whitespace().nth(1).is_some_and(|name| name.contains('='));
        let base = field_type.split(['[', '<']).next().unwrap_or_default();
        if is_constant || PRIMITIVES.contains(&base) {
            continue;
        }
        let dep = if base.contains('/') { qualify(base) } else { format!("{package}/msg/{base}") };
        deps.insert(dep);
    }
    Ok(deps)
}

/// `pkg/Type` -> `pkg/msg/Type`; already-qualified names pass through.
fn qualify(type_name: &str) -> String {
    let parts: Vec<&str> = type_name.split('/').collect();
    match parts.as_slice() {
        [pkg, ty] => format!("{pkg}/msg/{ty}"),
        _ => type_name.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_schema_lists_header_then_time() {
        let text = schema_text("sensor_msgs/msg/Image").unwrap();
        let sep = "=".repeat(80);
        let expected = format!(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n{sep}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n{sep}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
        );
        assert_eq!(text, expected);
    }

    #[test]
    fn odometry_closure_holds_each_dependency_once() {
        let text = schema_text("nav_msgs/Odometry").unwrap();
        for dep in [
            "std_msgs/Header",
            "builtin_interfaces/Time",
            "geometry_msgs/PoseWithCovariance",
            "geometry_msgs/Pose",
            "geometry_msgs/Point",
            "geometry_msgs/Quaternion",
            "geometry_msgs/TwistWithCovariance",
            "geometry_msgs/Twist",
            "geometry_msgs/Vector3",
        ] {
            assert_eq!(text.matches(&format!("MSG: {dep}\n")).count(), 1, "{dep} in\n{text}");
        }
    }

    #[test]
    fn constants_are_not_dependencies() {
        let deps = direct_dependencies("diagnostic_msgs/msg/DiagnosticStatus").unwrap();
        assert_eq!(deps, BTreeSet::from(["diagnostic_msgs/msg/KeyValue".to_string()]));
    }

    #[test]
    fn unknown_type_is_a_clear_error() {
        let err = schema_text("ackermann_msgs/msg/AckermannDriveStamped").unwrap_err();
        assert!(err.to_string().contains("no .msg text for ackermann_msgs"), "{err}");
    }
}
