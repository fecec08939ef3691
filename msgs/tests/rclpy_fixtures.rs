//! Decodes bytes that rclpy's own serializer produced (`fixtures/generate.py`) and round-trips every type.
//!
//! rclpy leaves padding bytes uninitialised, so the check is value equality after decoding, both ways,
//! never byte equality with our encoder.
use msgs::builtin_interfaces::Time;
use msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use msgs::geometry_msgs::{Twist, TwistStamped, Vector3};
use msgs::nav_msgs::Odometry;
use msgs::rosgraph_msgs::Clock;
use msgs::sensor_msgs::{Image, Joy};
use msgs::std_msgs::{Float32, Header};
use msgs::{RosMessage, decode, encode};

fn fixture(name: &str) -> Vec<u8> {
    let path = format!("{}/tests/fixtures/{name}.cdr", env!("CARGO_MANIFEST_DIR"));
    std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}; run msgs/tests/fixtures/generate.py"))
}

fn header(sec: i32, nanosec: u32, frame: &str) -> Header {
    Header { stamp: Time { sec, nanosec }, frame_id: frame.into() }
}

/// Decodes the rclpy bytes, compares with `expected`, then checks our own encoding decodes to the same.
fn check<M: RosMessage + PartialEq + std::fmt::Debug>(name: &str, expected: M) {
    let from_rclpy: M = decode(&fixture(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(from_rclpy, expected, "{name} from rclpy");
    let ours = encode(&expected).unwrap();
    assert_eq!(&ours[..4], &[0, 1, 0, 0], "{name}: encapsulation header");
    assert_eq!(ours.len(), fixture(name).len(), "{name}: our encoding has rclpy's length");
    assert_eq!(decode::<M>(&ours).unwrap(), expected, "{name} round trip");
}

fn expected_odometry() -> Odometry {
    let mut odom =
        Odometry { header: header(7, 250_000_000, "map"), child_frame_id: "ego".into(), ..Default::default() };
    odom.pose.pose.position.x = 100.5;
    odom.pose.pose.position.y = -4.0;
    odom.pose.pose.orientation.z = 0.25;
    odom.pose.pose.orientation.w = 0.9682458365518543;
    odom.pose.covariance = std::array::from_fn(|i| i as f64);
    odom.twist.twist.linear.x = 24.5;
    odom.twist.twist.angular.z = -0.125;
    odom.twist.covariance = std::array::from_fn(|i| -(i as f64));
    odom
}

#[test]
fn builtin_and_std_types_decode() {
    check("time", Time { sec: -2, nanosec: 999_999_999 });
    check("header", header(1, 2, "map"));
    check("float32", Float32 { data: -1.5 });
    check("clock", Clock { clock: Time { sec: 42, nanosec: 100 } });
}

#[test]
fn image_decodes_with_its_pixels() {
    let image = Image {
        header: header(12, 345_000_000, "ego/camera"),
        height: 2,
        width: 3,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: 9,
        data: (0u8..18).collect(),
    };
    check("image", image);
}

#[test]
fn joy_decodes() {
    check("joy", Joy { header: header(3, 1, "ego"), axes: vec![0.25, -1.0], buttons: vec![1, 0, 7] });
}

#[test]
fn odometry_decodes_with_both_36_element_covariances() {
    let odom = expected_odometry();
    check("odometry", odom.clone());
    assert!((odom.pose.pose.orientation.yaw() - 0.5053605102841573).abs() < 1e-12);
}

#[test]
fn twist_stamped_decodes() {
    let twist =
        Twist { linear: Vector3 { x: 21.0, ..Default::default() }, angular: Vector3 { z: 0.5, ..Default::default() } };
    check("twist_stamped", TwistStamped { header: header(3, 1, "ego"), twist });
}

#[test]
fn diagnostic_array_decodes() {
    let kv = |k: &str, v: &str| KeyValue { key: k.into(), value: v.into() };
    let array = DiagnosticArray {
        header: header(5, 0, ""),
        status: vec![
            DiagnosticStatus {
                level: DiagnosticStatus::LEVEL_WARN,
                name: "sim".into(),
                message: "running".into(),
                hardware_id: "highway-env".into(),
                values: vec![kv("episode", "3"), kv("reward", "0.75")],
            },
            DiagnosticStatus { level: DiagnosticStatus::LEVEL_OK, name: "empty".into(), ..Default::default() },
        ],
    };
    check("diagnostic_array", array);
}

#[test]
fn truncated_and_foreign_payloads_are_errors_not_panics() {
    let image = fixture("image");
    for cut in [0, 3, 4, 10, image.len() - 1] {
        assert!(decode::<Image>(&image[..cut]).is_err(), "cut at {cut}");
    }
    let mut xcdr2 = image.clone();
    xcdr2[1] = 0x07;
    assert!(decode::<Image>(&xcdr2).unwrap_err().to_string().contains("representation"));
    // A length prefix claiming 4 GB must fail cleanly.
    let mut huge = fixture("joy");
    huge[20..24].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(decode::<Joy>(&huge).is_err());
}

#[test]
fn big_endian_payloads_decode_too() {
    let mut be = vec![0u8, 0, 0, 0];
    be.extend_from_slice(&42i32.to_be_bytes());
    be.extend_from_slice(&100u32.to_be_bytes());
    assert_eq!(decode::<Clock>(&be).unwrap(), Clock { clock: Time { sec: 42, nanosec: 100 } });
}

#[test]
fn type_names_split_into_package_and_type() {
    assert_eq!(Odometry::package(), "nav_msgs");
    assert_eq!(Odometry::type_base(), "Odometry");
    for name in [Image::TYPE_NAME, Odometry::TYPE_NAME, DiagnosticArray::TYPE_NAME, Clock::TYPE_NAME] {
        msgs::schema_text(name).unwrap();
    }
}
