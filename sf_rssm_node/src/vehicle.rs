//! The normalised action and its mapping to the contract's drive command (`/ego/cmd_vel`).
//!
//! The agent acts in `[steer, throttle_brake]`, both in [-1, 1], +steer = left. The command is a speed
//! setpoint and a yaw rate (the car-like convention of ros2_control's steering controllers):
//! `speed = v + throttle_brake * max_accel * dt` and `yaw_rate = v sin(beta) / (length / 2)` with
//! `beta = atan(tan(steer * max_steer) / 2)`, the kinematic bicycle of highway-env. The bridge inverts both
//! with the same constants (`sim_bridge/vehicle.py`), so the simulator gets exactly the chosen accel and steering.
//!
//! `max_steer` is a setting of the run (`action.max_steer` in its config, `--max-steer` on `drive`, recorded in
//! every bag): highway-env's full pi/4 makes lane keeping a matter of 1% of the range, below the actor's noise
//! floor, so highways use 0.1 rad. The bridge inverts a yaw rate, not a normalised steer, so it needs no setting.

/// A normalised action; both components are clamped to [-1, 1] on construction, NaN becomes the safe brake.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Action {
    pub steer: f32,
    pub throttle_brake: f32,
}

impl Action {
    pub const BRAKE: Action = Action { steer: 0.0, throttle_brake: -1.0 };

    pub fn new(steer: f32, throttle_brake: f32) -> Self {
        if !steer.is_finite() || !throttle_brake.is_finite() {
            return Self::BRAKE;
        }
        Action { steer: steer.clamp(-1.0, 1.0), throttle_brake: throttle_brake.clamp(-1.0, 1.0) }
    }

    pub fn axes(&self) -> [f32; 2] {
        [self.steer, self.throttle_brake]
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleLimits {
    pub length: f64,
    pub max_accel: f64,
    pub max_steer: f64,
}

/// The steering range of highway scenarios [rad].
pub const DEFAULT_MAX_STEER: f64 = 0.1;
/// highway-env's physical range, which bags recorded before the setting existed used.
pub const LEGACY_MAX_STEER: f64 = std::f64::consts::FRAC_PI_4;

impl Default for VehicleLimits {
    /// highway-env's car: 5 m long, +-5 m/s^2; the highway steering range.
    fn default() -> Self {
        VehicleLimits { length: 5.0, max_accel: 5.0, max_steer: DEFAULT_MAX_STEER }
    }
}

/// The drive command in physical units: speed setpoint [m/s] and yaw rate [rad/s, counter-clockwise].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveCommand {
    pub speed: f64,
    pub yaw_rate: f64,
}

impl DriveCommand {
    pub const STOP: DriveCommand = DriveCommand { speed: 0.0, yaw_rate: 0.0 };
}

impl VehicleLimits {
    pub fn with_max_steer(max_steer: f64) -> Self {
        VehicleLimits { max_steer, ..Default::default() }
    }

    /// The normalised action of a physical acceleration [m/s^2] and steering angle [rad], clamped to the range.
    pub fn normalise(&self, accel: f64, steer: f64) -> Action {
        Action::new((steer / self.max_steer) as f32, (accel / self.max_accel) as f32)
    }

    /// The command that realises `action` for one tick of `dt` seconds at the current `speed`.
    pub fn command(&self, action: Action, speed: f64, dt: f64) -> DriveCommand {
        let accel = action.throttle_brake as f64 * self.max_accel;
        let beta = ((action.steer as f64 * self.max_steer).tan() / 2.0).atan();
        DriveCommand { speed: (speed + accel * dt).max(0.0), yaw_rate: speed * beta.sin() / (self.length / 2.0) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_throttle_adds_max_accel_times_dt() {
        let cmd = VehicleLimits::default().command(Action::new(0.0, 1.0), 20.0, 0.2);
        assert!((cmd.speed - 21.0).abs() < 1e-9);
        assert_eq!(cmd.yaw_rate, 0.0);
    }

    #[test]
    fn positive_steer_turns_left_like_the_bicycle() {
        // steer 0.1 rad at 25 m/s: beta = atan(tan(0.1) / 2), yaw rate = 25 sin(beta) / 2.5 = 0.5010 rad/s.
        let limits = VehicleLimits::with_max_steer(0.1);
        let cmd = limits.command(Action::new(1.0, 0.0), 25.0, 0.2);
        assert!((cmd.yaw_rate - 0.501043).abs() < 1e-5, "{cmd:?}");
    }

    #[test]
    fn normalise_inverts_the_ranges_and_clamps() {
        let limits = VehicleLimits::with_max_steer(0.1);
        assert_eq!(limits.normalise(2.5, 0.05), Action::new(0.5, 0.5));
        assert_eq!(limits.normalise(-20.0, 0.3), Action::new(1.0, -1.0));
    }

    #[test]
    fn braking_never_commands_reverse_and_nan_brakes() {
        let cmd = VehicleLimits::default().command(Action::new(0.0, -1.0), 0.5, 0.2);
        assert_eq!(cmd.speed, 0.0);
        assert_eq!(Action::new(f32::NAN, 0.3), Action::BRAKE);
        assert_eq!(Action::new(3.0, -7.0), Action { steer: 1.0, throttle_brake: -1.0 });
    }
}
