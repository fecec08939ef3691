//! The node's step assembly: camera, odometry and status of one stamp become one [`Step`] the moment the third
//! part arrives ([`Emit::Eager`] on the shared [`StampAssembler`]); older stamps still open are dropped then, and
//! at most [`MAX_PENDING`] stamps stay open.
use std::time::SystemTime;

use msgs::builtin_interfaces::Time;

use crate::observation::{CameraFrame, EgoOdometry, SimStatus, Step};
use crate::steps::{Emit, Parts, StampAssembler};

pub const MAX_PENDING: usize = 16;

/// One validated part of a step.
#[derive(Debug, Clone)]
pub enum Part {
    Camera(CameraFrame),
    Odometry(EgoOdometry),
    Status(SimStatus),
}

#[derive(Default)]
struct LiveParts {
    camera: Option<CameraFrame>,
    odometry: Option<EgoOdometry>,
    status: Option<SimStatus>,
    last_received: Option<SystemTime>,
}

impl Parts for LiveParts {
    type Step = Assembled;

    fn is_complete(&self) -> bool {
        self.camera.is_some() && self.odometry.is_some() && self.status.is_some()
    }

    fn into_step(self, stamp_ns: i64) -> Option<Assembled> {
        let step = Step {
            stamp: Time::from_nanos(stamp_ns),
            camera: self.camera?,
            odometry: self.odometry?,
            status: self.status?,
        };
        Some(Assembled { step, last_part_received: self.last_received? })
    }
}

/// A complete step and the time its last part was received (for the control latency).
#[derive(Debug, Clone)]
pub struct Assembled {
    pub step: Step,
    pub last_part_received: SystemTime,
}

pub struct StepAssembler {
    inner: StampAssembler<LiveParts>,
    ready: Vec<Assembled>,
}

impl Default for StepAssembler {
    fn default() -> Self {
        StepAssembler { inner: StampAssembler::new(Emit::Eager, MAX_PENDING), ready: Vec::new() }
    }
}

impl StepAssembler {
    /// Adds a part; returns the step it completes, if any.
    pub fn add(&mut self, stamp: Time, part: Part, received: SystemTime) -> Option<Assembled> {
        let fill = move |p: &mut LiveParts| {
            match part {
                Part::Camera(c) => p.camera = Some(c),
                Part::Odometry(o) => p.odometry = Some(o),
                Part::Status(s) => p.status = Some(s),
            }
            p.last_received = Some(received);
        };
        self.inner.add(stamp.nanos(), fill, &mut self.ready);
        // Eager: a part completes at most its own stamp.
        self.ready.pop()
    }

    /// Forgets open stamps, e.g. when the sim clock jumps back (a restarted bridge).
    pub fn clear(&mut self) {
        self.inner.clear();
    }

    /// Stamps dropped with some but not all of their parts.
    pub fn partial_steps_dropped(&self) -> u64 {
        self.inner.dropped
    }

    /// Parts that arrived for a stamp already completed or dropped (late or duplicated).
    pub fn late_parts(&self) -> u64 {
        self.inner.late
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::tests::{GOOD_STATUS, status_array};
    use crate::observation::validate_status;

    fn parts() -> (Part, Part, Part) {
        let camera = CameraFrame { width: 2, height: 1, rgb: vec![0; 6] };
        let odometry = EgoOdometry { x: 0.0, y: 0.0, yaw: 0.0, speed: 20.0, yaw_rate: 0.0 };
        let status = validate_status(&status_array(GOOD_STATUS)).unwrap();
        (Part::Camera(camera), Part::Odometry(odometry), Part::Status(status))
    }

    fn t(ns: i64) -> Time {
        Time::from_nanos(ns)
    }

    #[test]
    fn completes_on_the_third_part_in_any_order() {
        let mut a = StepAssembler::default();
        let now = SystemTime::now();
        let (c, o, s) = parts();
        assert!(a.add(t(200), s, now).is_none());
        assert!(a.add(t(200), c, now).is_none());
        let step = a.add(t(200), o, now).expect("complete");
        assert_eq!(step.step.stamp, t(200));
        assert_eq!(step.step.odometry.speed, 20.0);
    }

    #[test]
    fn parts_of_different_stamps_never_mix_and_incomplete_ones_are_counted() {
        let mut a = StepAssembler::default();
        let now = SystemTime::now();
        let (c, o, s) = parts();
        // Stamp 100 loses its camera (rejected): it must not complete with stamp 200's camera.
        assert!(a.add(t(100), o.clone(), now).is_none());
        assert!(a.add(t(100), s.clone(), now).is_none());
        assert!(a.add(t(200), c.clone(), now).is_none());
        assert!(a.add(t(200), o, now).is_none());
        assert!(a.add(t(200), s, now).is_some());
        assert_eq!(a.partial_steps_dropped(), 1);
        // A late camera for 100 is counted, not assembled.
        assert!(a.add(t(100), c, now).is_none());
        assert_eq!(a.late_parts(), 1);
    }

    #[test]
    fn pending_stamps_stay_bounded() {
        let mut a = StepAssembler::default();
        let (_, o, _) = parts();
        for i in 0..100 {
            a.add(t(i), o.clone(), SystemTime::now());
        }
        assert_eq!(a.inner.open_stamps(), MAX_PENDING);
        assert_eq!(a.partial_steps_dropped(), 100 - MAX_PENDING as u64);
    }
}
