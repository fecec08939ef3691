use super::Policy;
use crate::observation::Step;
use crate::vehicle::{Action, VehicleLimits};

/// Scripted lane keeping: steer toward a heading that closes the lane offset, hold a target speed.
///
/// Lateral: the wanted heading error is `-atan(gain * lane_offset / v)` (a Stanley-style law), reached with
/// time constant `heading_time_constant`; the yaw rate for it becomes a steering angle through the small-angle
/// bicycle `yaw_rate = v * delta / length`. Longitudinal: proportional on speed.
#[derive(Debug, Clone)]
pub struct LaneKeeping {
    pub target_speed: f64,
    pub speed_gain: f64,
    pub offset_gain: f64,
    pub heading_time_constant: f64,
    pub limits: VehicleLimits,
}

impl Default for LaneKeeping {
    fn default() -> Self {
        LaneKeeping {
            target_speed: 22.0,
            speed_gain: 0.2,
            offset_gain: 1.0,
            heading_time_constant: 0.6,
            limits: VehicleLimits::default(),
        }
    }
}

impl Policy for LaneKeeping {
    fn name(&self) -> &str {
        "scripted"
    }

    fn reset(&mut self) {}

    fn act(&mut self, step: &Step) -> Action {
        let speed = step.odometry.speed.max(1.0);
        let wanted_heading_error = -(self.offset_gain * step.status.lane_offset / speed).atan();
        let yaw_rate = (wanted_heading_error - step.status.heading_error) / self.heading_time_constant;
        let steering_angle = yaw_rate * self.limits.length / speed;
        let throttle = self.speed_gain * (self.target_speed - step.odometry.speed);
        Action::new((steering_angle / self.limits.max_steer) as f32, throttle as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::tests::{status_array, GOOD_STATUS};
    use crate::observation::{validate_status, CameraFrame, EgoOdometry};
    use msgs::builtin_interfaces::Time;

    fn step(lane_offset: f64, heading_error: f64, speed: f64) -> Step {
        let mut status = validate_status(&status_array(GOOD_STATUS)).unwrap();
        status.lane_offset = lane_offset;
        status.heading_error = heading_error;
        Step {
            stamp: Time::default(),
            camera: CameraFrame { width: 1, height: 1, rgb: vec![0; 3] },
            odometry: EgoOdometry { x: 0.0, y: 0.0, yaw: heading_error, speed, yaw_rate: 0.0 },
            status,
        }
    }

    #[test]
    fn left_of_centre_steers_right_and_slow_accelerates() {
        let action = LaneKeeping::default().act(&step(1.0, 0.0, 15.0));
        assert!(action.steer < 0.0, "{action:?}");
        assert!(action.throttle_brake > 0.0, "{action:?}");
    }

    #[test]
    fn pointing_left_on_centre_steers_right_and_fast_brakes() {
        let action = LaneKeeping::default().act(&step(0.0, 0.1, 30.0));
        assert!(action.steer < 0.0, "{action:?}");
        assert!(action.throttle_brake < 0.0, "{action:?}");
    }

    #[test]
    fn centred_at_target_speed_holds() {
        let action = LaneKeeping::default().act(&step(0.0, 0.0, 22.0));
        assert_eq!(action, Action::new(0.0, 0.0));
    }
}
