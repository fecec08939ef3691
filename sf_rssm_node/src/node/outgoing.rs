//! The messages the node publishes for a step, built apart from the loop that sends them: the drive command,
//! the normalised action and the model's predicted camera.
use msgs::builtin_interfaces::Time;
use msgs::geometry_msgs::{Twist, TwistStamped, Vector3};
use msgs::sensor_msgs::{Image, Joy};
use msgs::std_msgs::Header;

use crate::observation::CameraFrame;
use crate::vehicle::{Action, DriveCommand};

/// `/ego/cmd_vel`: the speed setpoint [m/s] in `linear.x` and the yaw rate [rad/s] in `angular.z`.
pub fn command(stamp: Time, frame_id: &str, command: DriveCommand) -> TwistStamped {
    let twist = Twist {
        linear: Vector3 { x: command.speed, ..Default::default() },
        angular: Vector3 { z: command.yaw_rate, ..Default::default() },
    };
    TwistStamped { header: Header { stamp, frame_id: frame_id.into() }, twist }
}

/// `/sf_rssm/action`: the normalised `[steer, throttle_brake]` the command came from.
pub fn action(stamp: Time, frame_id: &str, action: Action) -> Joy {
    Joy { header: Header { stamp, frame_id: frame_id.into() }, axes: action.axes().to_vec(), buttons: vec![] }
}

/// `/sf_rssm/prediction`: the decoded camera the model expected at this step, in the camera's frame.
pub fn prediction(stamp: Time, camera_frame_id: String, frame: CameraFrame) -> Image {
    Image {
        header: Header { stamp, frame_id: camera_frame_id },
        height: frame.height,
        width: frame.width,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: frame.width * 3,
        data: frame.rgb,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_command_carries_speed_and_yaw_rate_where_the_contract_says() {
        let msg = command(Time::from_nanos(7), "ego", DriveCommand { speed: 12.5, yaw_rate: -0.25 });
        assert_eq!((msg.twist.linear.x, msg.twist.angular.z), (12.5, -0.25));
        assert_eq!((msg.twist.linear.y, msg.twist.angular.x), (0.0, 0.0));
        assert_eq!((msg.header.stamp, msg.header.frame_id.as_str()), (Time::from_nanos(7), "ego"));
        assert_eq!(action(Time::from_nanos(7), "ego", Action::new(0.5, -1.0)).axes, vec![0.5, -1.0]);
    }

    #[test]
    fn the_prediction_is_a_row_major_rgb8_image_of_the_frames_size() {
        let frame = CameraFrame { width: 3, height: 2, rgb: (0..18).collect() };
        let image = prediction(Time::from_nanos(1), "ego/camera".into(), frame);
        assert_eq!((image.width, image.height, image.step, image.encoding.as_str()), (3, 2, 9, "rgb8"));
        assert_eq!(image.data.len(), 18);
        assert_eq!(image.header.frame_id, "ego/camera");
    }
}
