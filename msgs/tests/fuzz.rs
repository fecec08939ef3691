//! The CDR decoder of every contract type, fuzzed: the rclpy fixtures, mutated (see `mutation`), must decode or
//! fail with an error, never panic; whatever decodes must encode again.
mod mutation;

use msgs::diagnostic_msgs::DiagnosticArray;
use msgs::geometry_msgs::TwistStamped;
use msgs::nav_msgs::Odometry;
use msgs::rosgraph_msgs::Clock;
use msgs::sensor_msgs::{Image, Joy};
use msgs::std_msgs::Float32;
use msgs::{RosMessage, decode, encode};

/// Mutations of fixture `name` fed to the decoder of `M`; whatever decodes must encode again.
fn fuzz<M: RosMessage>(name: &str) {
    let path = format!("{}/tests/fixtures/{name}.cdr", env!("CARGO_MANIFEST_DIR"));
    let fixture = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    mutation::fuzz(M::TYPE_NAME, &fixture, 4, 20_000, |input| match decode::<M>(input) {
        Ok(message) => encode(&message).map(|_| true).map_err(|e| format!("a decoded message did not encode: {e}")),
        Err(_) => Ok(false),
    });
}

#[test]
fn clock() {
    fuzz::<Clock>("clock");
}

#[test]
fn image() {
    fuzz::<Image>("image");
}

#[test]
fn odometry() {
    fuzz::<Odometry>("odometry");
}

#[test]
fn diagnostic_array() {
    fuzz::<DiagnosticArray>("diagnostic_array");
}

#[test]
fn twist_stamped() {
    fuzz::<TwistStamped>("twist_stamped");
}

#[test]
fn joy() {
    fuzz::<Joy>("joy");
}

#[test]
fn float32() {
    fuzz::<Float32>("float32");
}
