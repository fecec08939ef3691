//! Baselines that a learned driver must beat or match: do nothing, hold a speed straight, and the privileged
//! expert that the bridge computes from the simulator's true state.
use super::Policy;
use super::lane_keeping::SPEED_GAIN;
use crate::observation::Step;
use crate::vehicle::{Action, VehicleLimits};

/// The zero action: keep the speed, wheels straight. On a straight road it is a strong floor.
pub struct ZeroAction;

impl Policy for ZeroAction {
    fn name(&self) -> &str {
        "zero"
    }

    fn reset(&mut self) {}

    fn act(&mut self, _step: &Step) -> Action {
        Action::new(0.0, 0.0)
    }
}

/// Holds `speed` [m/s] with the wheels straight (proportional throttle, as the lane keeper's).
pub struct Cruise {
    pub speed: f64,
}

impl Policy for Cruise {
    fn name(&self) -> &str {
        "cruise"
    }

    fn reset(&mut self) {}

    fn act(&mut self, step: &Step) -> Action {
        Action::new(0.0, (SPEED_GAIN * (self.speed - step.odometry.speed)) as f32)
    }
}

/// Executes the bridge's privileged expert (IDM car following and lane changes from the true state: `expert_accel`
/// and `expert_steer` in `/sim/status`), normalised by the run's ranges. A status without them (an older bridge)
/// gets the safe brake, reported once.
pub struct Expert {
    pub limits: VehicleLimits,
    warned: bool,
}

impl Expert {
    pub fn new(limits: VehicleLimits) -> Self {
        Expert { limits, warned: false }
    }
}

impl Policy for Expert {
    fn name(&self) -> &str {
        "expert"
    }

    fn reset(&mut self) {}

    fn act(&mut self, step: &Step) -> Action {
        match step.status.expert {
            Some((accel, steer)) => self.limits.normalise(accel, steer),
            None => {
                if !self.warned {
                    eprintln!("[sf-rssm] /sim/status carries no expert action (an older bridge?): braking");
                    self.warned = true;
                }
                Action::BRAKE
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::observation::tests::{GOOD_STATUS, status_array};
    use crate::observation::{CameraFrame, EgoOdometry, validate_status};
    use msgs::builtin_interfaces::Time;

    pub fn step(extra: &[(&str, &str)], speed: f64) -> Step {
        let pairs: Vec<(&str, &str)> = GOOD_STATUS.iter().chain(extra).copied().collect();
        Step {
            stamp: Time::default(),
            camera: CameraFrame { width: 1, height: 1, rgb: vec![0; 3] },
            odometry: EgoOdometry { x: 0.0, y: 0.0, yaw: 0.0, speed, yaw_rate: 0.0 },
            status: validate_status(&status_array(&pairs)).unwrap(),
        }
    }

    #[test]
    fn expert_executes_the_bridges_action_in_the_runs_units() {
        let mut expert = Expert::new(VehicleLimits::with_max_steer(0.1));
        let action = expert.act(&step(&[("expert_accel", "-2.5"), ("expert_steer", "0.02")], 20.0));
        assert!((action.steer - 0.2).abs() < 1e-6 && (action.throttle_brake + 0.5).abs() < 1e-6, "{action:?}");
        // Beyond the run's range it saturates; without the keys it brakes.
        assert_eq!(expert.act(&step(&[("expert_accel", "0"), ("expert_steer", "-0.5")], 20.0)).steer, -1.0);
        assert_eq!(expert.act(&step(&[], 20.0)), Action::BRAKE);
        assert_eq!(expert.act(&step(&[("expert_accel", "nan"), ("expert_steer", "0")], 20.0)), Action::BRAKE);
    }

    #[test]
    fn cruise_holds_its_speed_straight_and_zero_does_nothing() {
        let mut cruise = Cruise { speed: 15.0 };
        let slow = cruise.act(&step(&[], 10.0));
        let fast = cruise.act(&step(&[], 20.0));
        assert!(slow.throttle_brake > 0.0 && fast.throttle_brake < 0.0 && slow.steer == 0.0);
        assert_eq!(ZeroAction.act(&step(&[], 30.0)), Action::new(0.0, 0.0));
    }
}
