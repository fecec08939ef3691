//! Groups the camera, odometry and status that share a stamp into one [`Step`] (sans-io).
//!
//! Parts may arrive in any order. A step is handed out the moment its third part arrives. Older stamps that
//! never completed (a part was lost or rejected) are dropped and counted when a newer step completes, or
//! when more than [`MAX_PENDING`] stamps are open, so memory stays bounded whatever the network does.
use std::collections::BTreeMap;
use std::time::SystemTime;

use msgs::builtin_interfaces::Time;

use crate::observation::{CameraFrame, EgoOdometry, SimStatus, Step};

pub const MAX_PENDING: usize = 16;

/// One validated part of a step.
#[derive(Debug, Clone)]
pub enum Part {
    Camera(CameraFrame),
    Odometry(EgoOdometry),
    Status(SimStatus),
}

#[derive(Default)]
struct Pending {
    camera: Option<CameraFrame>,
    odometry: Option<EgoOdometry>,
    status: Option<SimStatus>,
}

/// A complete step and the time its last part was received (for the control latency).
#[derive(Debug, Clone)]
pub struct Assembled {
    pub step: Step,
    pub last_part_received: SystemTime,
}

#[derive(Default)]
pub struct StepAssembler {
    pending: BTreeMap<i64, Pending>,
    /// Stamps dropped with some but not all of their parts.
    pub partial_steps_dropped: u64,
    /// Parts that arrived for a stamp already completed or older than one (late or duplicated).
    pub late_parts: u64,
    newest_completed: Option<i64>,
}

impl StepAssembler {
    /// Adds a part; returns the step it completes, if any.
    pub fn add(&mut self, stamp: Time, part: Part, received: SystemTime) -> Option<Assembled> {
        let key = stamp.nanos();
        if self.newest_completed.is_some_and(|newest| key <= newest) {
            self.late_parts += 1;
            return None;
        }
        let entry = self.pending.entry(key).or_default();
        match part {
            Part::Camera(c) => entry.camera = Some(c),
            Part::Odometry(o) => entry.odometry = Some(o),
            Part::Status(s) => entry.status = Some(s),
        }
        if entry.camera.is_some() && entry.odometry.is_some() && entry.status.is_some() {
            let done = self.pending.remove(&key)?;
            self.drop_older_than(key);
            self.newest_completed = Some(key);
            let (Some(camera), Some(odometry), Some(status)) = (done.camera, done.odometry, done.status) else {
                return None;
            };
            return Some(Assembled { step: Step { stamp, camera, odometry, status }, last_part_received: received });
        }
        while self.pending.len() > MAX_PENDING {
            self.pending.pop_first();
            self.partial_steps_dropped += 1;
        }
        None
    }

    /// Forgets open stamps, e.g. when the sim clock jumps back (a restarted bridge).
    pub fn clear(&mut self) {
        self.partial_steps_dropped += self.pending.len() as u64;
        self.pending.clear();
        self.newest_completed = None;
    }

    fn drop_older_than(&mut self, key: i64) {
        let newer = self.pending.split_off(&key);
        self.partial_steps_dropped += self.pending.len() as u64;
        self.pending = newer;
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
        assert_eq!(a.partial_steps_dropped, 1);
        // A late camera for 100 is counted, not assembled.
        assert!(a.add(t(100), c, now).is_none());
        assert_eq!(a.late_parts, 1);
    }

    #[test]
    fn pending_stamps_stay_bounded() {
        let mut a = StepAssembler::default();
        let (_, o, _) = parts();
        for i in 0..100 {
            a.add(t(i), o.clone(), SystemTime::now());
        }
        assert_eq!(a.pending.len(), MAX_PENDING);
        assert_eq!(a.partial_steps_dropped, 100 - MAX_PENDING as u64);
    }
}
