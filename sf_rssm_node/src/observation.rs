//! One step of the world as the node sees it, and the validation that turns raw messages into it.
//!
//! Everything a user or the network controls is checked here: image size, encoding and byte count, finite
//! odometry, a complete `/sim/status`. A message that fails is rejected with a [`Reject`] reason, which the
//! node counts and reports; it never reaches a policy.
use msgs::builtin_interfaces::Time;
use msgs::diagnostic_msgs::DiagnosticArray;
use msgs::nav_msgs::Odometry;
use msgs::sensor_msgs::Image;

/// Why an input message was not used. `as_key` names the diagnostics counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Reject {
    ImageWrongSize,
    ImageWrongEncoding,
    ImageBadLength,
    OdometryNonFinite,
    StatusMalformed,
    /// Bytes that do not decode as the topic's type at all.
    Undecodable,
    /// A camera, odometry or status stamped further ahead of the latest `/clock` than a tick can be: the bridge
    /// stamps each part with the sim time it publishes on `/clock`. Kept open, such stamps would crowd the real
    /// steps out of the assembler's bounded window.
    StampAheadOfClock,
}

impl Reject {
    pub const ALL: [Reject; 7] = [
        Reject::ImageWrongSize,
        Reject::ImageWrongEncoding,
        Reject::ImageBadLength,
        Reject::OdometryNonFinite,
        Reject::StatusMalformed,
        Reject::Undecodable,
        Reject::StampAheadOfClock,
    ];

    pub fn as_key(self) -> &'static str {
        match self {
            Reject::ImageWrongSize => "rejected_image_wrong_size",
            Reject::ImageWrongEncoding => "rejected_image_wrong_encoding",
            Reject::ImageBadLength => "rejected_image_bad_length",
            Reject::OdometryNonFinite => "rejected_odometry_non_finite",
            Reject::StatusMalformed => "rejected_status_malformed",
            Reject::Undecodable => "rejected_undecodable",
            Reject::StampAheadOfClock => "rejected_stamp_ahead_of_clock",
        }
    }
}

/// A camera frame, `rgb8`, rows of `width * 3` bytes without padding.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrame {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// The ego's planar state from `/ego/odom` (REP-103: x forward, y left, yaw counter-clockwise).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EgoOdometry {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    /// Forward speed in the ego frame [m/s].
    pub speed: f64,
    pub yaw_rate: f64,
}

/// The bridge's `/sim/status` key/values, parsed.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SimStatus {
    pub episode: u64,
    pub step: u64,
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
    pub collision_impulse: f64,
    /// Distance from the lane centre, +left [m].
    pub lane_offset: f64,
    /// Heading relative to the lane, +counter-clockwise [rad].
    pub heading_error: f64,
    pub progress: f64,
    pub backend: String,
    pub condition: String,
    /// Seconds per tick, when the bridge says it.
    pub dt: Option<f64>,
    /// The bridge's privileged expert action (acceleration [m/s^2], steering angle [rad, +left]), when it has one.
    pub expert: Option<(f64, f64)>,
    /// The front radar (gap to the leader [m], closing speed [m/s]); absent in bags recorded before it.
    pub radar: Option<(f64, f64)>,
}

/// All inputs that share one stamp: what a policy acts on.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub stamp: Time,
    pub camera: CameraFrame,
    pub odometry: EgoOdometry,
    pub status: SimStatus,
}

impl Step {
    /// A black frame of `width` x `height` at rest, stamped 0: what a policy warms up on.
    pub fn blank(width: u32, height: u32) -> Step {
        let rgb = vec![0; width as usize * height as usize * 3];
        let camera = CameraFrame { width, height, rgb };
        Step { stamp: Time::default(), camera, odometry: EgoOdometry::default(), status: SimStatus::default() }
    }
}

pub fn validate_image(image: Image, expected_width: u32, expected_height: u32) -> Result<CameraFrame, Reject> {
    if image.encoding != "rgb8" {
        return Err(Reject::ImageWrongEncoding);
    }
    if image.width != expected_width || image.height != expected_height {
        return Err(Reject::ImageWrongSize);
    }
    let row = image.width as usize * 3;
    if image.step as usize != row || image.data.len() != row * image.height as usize {
        return Err(Reject::ImageBadLength);
    }
    Ok(CameraFrame { width: image.width, height: image.height, rgb: image.data })
}

pub fn validate_odometry(odometry: &Odometry) -> Result<EgoOdometry, Reject> {
    if !odometry.is_finite() {
        return Err(Reject::OdometryNonFinite);
    }
    let pose = &odometry.pose.pose;
    let twist = &odometry.twist.twist;
    Ok(EgoOdometry {
        x: pose.position.x,
        y: pose.position.y,
        yaw: pose.orientation.yaw(),
        speed: twist.linear.x,
        yaw_rate: twist.angular.z,
    })
}

/// Parses the status named `sim`; every contract key must be present and every number finite.
pub fn validate_status(array: &DiagnosticArray) -> Result<SimStatus, Reject> {
    let sim = array.status.iter().find(|s| s.name == "sim").ok_or(Reject::StatusMalformed)?;
    let text = |key: &str| sim.get(key).ok_or(Reject::StatusMalformed);
    let number = |key: &str| -> Result<f64, Reject> {
        text(key)?.trim().parse::<f64>().ok().filter(|v| v.is_finite()).ok_or(Reject::StatusMalformed)
    };
    let count = |key: &str| text(key)?.trim().parse::<u64>().map_err(|_| Reject::StatusMalformed);
    let flag = |key: &str| match text(key)?.trim() {
        "true" | "True" | "1" => Ok(true),
        "false" | "False" | "0" => Ok(false),
        _ => Err(Reject::StatusMalformed),
    };
    Ok(SimStatus {
        episode: count("episode")?,
        step: count("step")?,
        reward: number("reward")?,
        terminated: flag("terminated")?,
        truncated: flag("truncated")?,
        collision_impulse: number("collision_impulse")?,
        lane_offset: number("lane_offset")?,
        heading_error: number("heading_error")?,
        progress: number("progress")?,
        backend: text("backend")?.to_string(),
        condition: text("condition")?.to_string(),
        dt: sim.get("dt").and_then(|v| v.trim().parse::<f64>().ok()).filter(|v| v.is_finite() && *v > 0.0),
        expert: number("expert_accel").ok().zip(number("expert_steer").ok()),
        radar: number("lead_gap").ok().zip(number("lead_closing").ok()),
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use msgs::diagnostic_msgs::{DiagnosticStatus, KeyValue};

    pub fn status_array(pairs: &[(&str, &str)]) -> DiagnosticArray {
        let values = pairs.iter().map(|(k, v)| KeyValue { key: (*k).into(), value: (*v).into() }).collect();
        DiagnosticArray {
            status: vec![DiagnosticStatus { name: "sim".into(), values, ..Default::default() }],
            ..Default::default()
        }
    }

    pub const GOOD_STATUS: &[(&str, &str)] = &[
        ("episode", "2"),
        ("step", "17"),
        ("reward", "0.5"),
        ("terminated", "false"),
        ("truncated", "true"),
        ("collision_impulse", "0.0"),
        ("lane_offset", "-0.25"),
        ("heading_error", "0.01"),
        ("progress", "4.9"),
        ("backend", "highway-env"),
        ("condition", "default"),
        ("dt", "0.2"),
        ("lead_gap", "31.5"),
        ("lead_closing", "-1.25"),
    ];

    fn image(width: u32, height: u32, encoding: &str, len: usize) -> Image {
        Image { width, height, encoding: encoding.into(), step: width * 3, data: vec![7; len], ..Default::default() }
    }

    #[test]
    fn a_good_image_passes_and_each_fault_has_its_reason() {
        assert!(validate_image(image(64, 64, "rgb8", 64 * 64 * 3), 64, 64).is_ok());
        assert_eq!(validate_image(image(32, 32, "rgb8", 32 * 32 * 3), 64, 64), Err(Reject::ImageWrongSize));
        assert_eq!(validate_image(image(64, 64, "bgr8", 64 * 64 * 3), 64, 64), Err(Reject::ImageWrongEncoding));
        assert_eq!(validate_image(image(64, 64, "rgb8", 100), 64, 64), Err(Reject::ImageBadLength));
        let mut padded = image(64, 64, "rgb8", 64 * 64 * 3);
        padded.step = 64 * 3 + 4;
        assert_eq!(validate_image(padded, 64, 64), Err(Reject::ImageBadLength));
    }

    #[test]
    fn status_parses_and_rejects_missing_or_nan_fields() {
        let status = validate_status(&status_array(GOOD_STATUS)).unwrap();
        assert_eq!((status.episode, status.step, status.truncated, status.dt), (2, 17, true, Some(0.2)));
        assert_eq!(status.radar, Some((31.5, -1.25)));
        let mut nan = GOOD_STATUS.to_vec();
        nan[2] = ("reward", "nan");
        assert_eq!(validate_status(&status_array(&nan)), Err(Reject::StatusMalformed));
        assert_eq!(validate_status(&status_array(&GOOD_STATUS[1..])), Err(Reject::StatusMalformed));
        assert_eq!(validate_status(&DiagnosticArray::default()), Err(Reject::StatusMalformed));
    }

    #[test]
    fn odometry_with_nan_is_rejected() {
        let mut odom = Odometry::default();
        odom.twist.twist.linear.x = 12.0;
        assert_eq!(validate_odometry(&odom).unwrap().speed, 12.0);
        odom.pose.covariance[35] = f64::NAN;
        assert_eq!(validate_odometry(&odom), Err(Reject::OdometryNonFinite));
    }
}
