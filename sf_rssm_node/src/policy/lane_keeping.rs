use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::Policy;
use crate::observation::Step;
use crate::vehicle::{Action, VehicleLimits};

/// Scripted lane keeping: steer toward a heading that closes the lane offset, hold a target speed.
///
/// Lateral: the wanted heading error is `-atan(gain * lane_offset / v)` (a Stanley-style law), reached with
/// time constant `heading_time_constant`; the yaw rate for it becomes a steering angle through the small-angle
/// bicycle `yaw_rate = v * delta / length`. Longitudinal: proportional on speed.
///
/// As a recorder of training data (`--action-noise SIGMA`, see [`super::Noisy`]) each episode also draws its
/// target speed in [18, 26] m/s, so the bags hold more than one speed.
#[derive(Debug, Clone)]
pub struct LaneKeeping {
    pub target_speed: f64,
    pub speed_gain: f64,
    pub offset_gain: f64,
    pub heading_time_constant: f64,
    pub limits: VehicleLimits,
    /// Draw a target speed per episode (else hold 22 m/s).
    pub random_speed: bool,
    rng: StdRng,
}

/// The plain lane keeper's speed [m/s].
const CRUISE_SPEED: f64 = 22.0;
/// Normalised throttle per m/s of speed error: full throttle (5 m/s^2) at 5 m/s too slow. The cruise baseline
/// holds its speed with the same gain.
pub const SPEED_GAIN: f64 = 0.2;

impl LaneKeeping {
    pub fn new(limits: VehicleLimits, random_speed: bool, seed: u64) -> Self {
        LaneKeeping {
            target_speed: CRUISE_SPEED,
            speed_gain: SPEED_GAIN,
            offset_gain: 1.0,
            heading_time_constant: 0.6,
            limits,
            random_speed,
            rng: StdRng::seed_from_u64(seed),
        }
    }
}

impl Default for LaneKeeping {
    fn default() -> Self {
        Self::new(VehicleLimits::default(), false, 0)
    }
}

impl Policy for LaneKeeping {
    fn name(&self) -> &str {
        "scripted"
    }

    fn reset(&mut self) {
        if self.random_speed {
            self.target_speed = self.rng.random_range(18.0..=26.0);
        }
    }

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
    use crate::observation::tests::{GOOD_STATUS, status_array};
    use crate::observation::{CameraFrame, EgoOdometry, validate_status};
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
    fn a_recording_lane_keeper_draws_its_speed_per_episode() {
        let mut keeper = LaneKeeping::new(VehicleLimits::default(), true, 7);
        let speeds: Vec<f64> = (0..20)
            .map(|_| {
                keeper.reset();
                keeper.target_speed
            })
            .collect();
        assert!(speeds.iter().all(|v| (18.0..=26.0).contains(v)));
        assert!(
            speeds.iter().cloned().fold(0.0, f64::max) - speeds.iter().cloned().fold(99.0, f64::min) > 4.0,
            "{speeds:?}"
        );
        let mut plain = LaneKeeping::default();
        plain.reset();
        assert_eq!(plain.target_speed, 22.0);
    }

    #[test]
    fn steering_is_normalised_by_the_runs_range() {
        // The same physical correction is ten times the normalised steer at a tenth of the range.
        let wide = LaneKeeping::new(VehicleLimits::with_max_steer(0.5), false, 0).act(&step(0.3, 0.0, 22.0));
        let narrow = LaneKeeping::new(VehicleLimits::with_max_steer(0.05), false, 0).act(&step(0.3, 0.0, 22.0));
        assert!((narrow.steer - 10.0 * wide.steer).abs() < 1e-5, "{wide:?} {narrow:?}");
    }

    #[test]
    fn centred_at_target_speed_holds() {
        let action = LaneKeeping::default().act(&step(0.0, 0.0, 22.0));
        assert_eq!(action, Action::new(0.0, 0.0));
    }
}
