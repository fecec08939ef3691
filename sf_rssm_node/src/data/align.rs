//! Aligning a bag's messages into training steps (sans-io).
//!
//! A step is the camera, odometry and `/sim/status` the bridge stamped t, and the `/sf_rssm/action` the node
//! stamped t in answer: DreamerV3's layout, where step t holds o_t, the action a_t chosen at o_t, and the
//! reward r_t received on arriving at o_t. A stamp missing any part is dropped and counted, never filled in.
//! The node's own assembler ([`crate::steps::StampAssembler`]) groups the parts, in stamp order
//! ([`Emit::InOrder`]): parts may arrive out of order within a window of [`WINDOW`] stamps. The node's clock
//! rules ([`SimClock`]) apply as they did live: a part stamped ahead of `/clock` is rejected, and a `/clock` going
//! back (a restarted simulator) settles nothing more of the old one.
use crate::observation::{CameraFrame, EgoOdometry, SimStatus, validate_odometry, validate_status};
use crate::steps::{Emit, Parts, SimClock, StampAssembler};
use msgs::diagnostic_msgs::DiagnosticArray;
use msgs::nav_msgs::Odometry;
use msgs::rosgraph_msgs::Clock;
use msgs::sensor_msgs::{Image, Joy};

/// Open stamps kept while waiting for their parts.
pub const WINDOW: usize = 32;

/// One complete, validated step.
#[derive(Debug, Clone, PartialEq)]
pub struct AlignedStep {
    pub stamp_ns: i64,
    pub camera: CameraFrame,
    pub odometry: EgoOdometry,
    pub status: SimStatus,
    pub action: [f32; 2],
}

#[derive(Debug, Default, Clone)]
struct Partial {
    camera: Option<CameraFrame>,
    odometry: Option<EgoOdometry>,
    status: Option<SimStatus>,
    action: Option<[f32; 2]>,
}

impl Parts for Partial {
    type Step = AlignedStep;

    fn is_complete(&self) -> bool {
        self.camera.is_some() && self.odometry.is_some() && self.status.is_some() && self.action.is_some()
    }

    fn into_step(self, stamp_ns: i64) -> Option<AlignedStep> {
        let (camera, odometry, status, action) = (self.camera?, self.odometry?, self.status?, self.action?);
        Some(AlignedStep { stamp_ns, camera, odometry, status, action })
    }
}

/// Counts of what did not become a step.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct AlignStats {
    pub steps: u64,
    /// Stamps that had some parts but not all.
    pub dropped_steps: u64,
    /// Parts that failed validation (wrong image size, NaN, malformed status, bad action) or were stamped
    /// ahead of `/clock`.
    pub rejected_parts: u64,
    /// Parts for a stamp already emitted or dropped.
    pub late_parts: u64,
}

pub struct Aligner {
    width: u32,
    height: u32,
    assembler: StampAssembler<Partial>,
    clock: SimClock,
    rejected_parts: u64,
}

impl Aligner {
    /// An aligner that accepts camera frames of `width` x `height`; `None` takes the size of the first frame.
    pub fn new(size: Option<(u32, u32)>) -> Self {
        let (width, height) = size.unwrap_or((0, 0));
        let assembler = StampAssembler::new(Emit::InOrder, WINDOW);
        Aligner { width, height, assembler, clock: SimClock::default(), rejected_parts: 0 }
    }

    pub fn image_size(&self) -> Option<(u32, u32)> {
        (self.width > 0).then_some((self.width, self.height))
    }

    pub fn stats(&self) -> AlignStats {
        AlignStats {
            steps: self.assembler.emitted,
            dropped_steps: self.assembler.dropped,
            rejected_parts: self.rejected_parts,
            late_parts: self.assembler.late,
        }
    }

    /// A `/clock` message; returns whether the simulator restarted (the stamps open are dropped, counted, and the
    /// caller starts a new episode at the next step).
    pub fn clock(&mut self, clock: &Clock) -> bool {
        let restarted = self.clock.tick(clock.clock.nanos());
        if restarted {
            self.assembler.clear();
        }
        restarted
    }

    pub fn camera(&mut self, image: Image, out: &mut Vec<AlignedStep>) {
        if self.width == 0 && image.encoding == "rgb8" {
            (self.width, self.height) = (image.width, image.height);
        }
        let stamp = image.header.stamp.nanos();
        let part = crate::observation::validate_image(image, self.width, self.height);
        self.add_observed(stamp, part.ok().map(|c| move |p: &mut Partial| p.camera = Some(c)), out);
    }

    pub fn odometry(&mut self, odometry: &Odometry, out: &mut Vec<AlignedStep>) {
        let part = validate_odometry(odometry).ok().map(|o| move |p: &mut Partial| p.odometry = Some(o));
        self.add_observed(odometry.header.stamp.nanos(), part, out);
    }

    pub fn status(&mut self, status: &DiagnosticArray, out: &mut Vec<AlignedStep>) {
        let part = validate_status(status).ok().map(|s| move |p: &mut Partial| p.status = Some(s));
        self.add_observed(status.header.stamp.nanos(), part, out);
    }

    /// A part the simulator stamped (not the node's own action): refused ahead of the clock, as the node does.
    fn add_observed(&mut self, stamp: i64, part: Option<impl FnOnce(&mut Partial)>, out: &mut Vec<AlignedStep>) {
        self.add(stamp, part.filter(|_| self.clock.admits(stamp)), out);
    }

    pub fn action(&mut self, joy: &Joy, out: &mut Vec<AlignedStep>) {
        let part = match joy.axes.as_slice() {
            [steer, throttle] if steer.is_finite() && throttle.is_finite() => Some([*steer, *throttle]),
            _ => None,
        };
        self.add(joy.header.stamp.nanos(), part.map(|a| move |p: &mut Partial| p.action = Some(a)), out);
    }

    /// Adds a valid part; an invalid one (whatever its reason: the node counted that when it drove) is counted
    /// in `rejected_parts` and its step never completes.
    fn add(&mut self, stamp: i64, part: Option<impl FnOnce(&mut Partial)>, out: &mut Vec<AlignedStep>) {
        match part {
            Some(fill) => {
                self.assembler.add(stamp, fill, out);
                if let Some(newest) = out.last() {
                    self.clock.answered(newest.stamp_ns);
                }
            }
            None => self.rejected_parts += 1,
        }
    }

    /// Settles everything still open (end of input).
    pub fn finish(&mut self, out: &mut Vec<AlignedStep>) {
        self.assembler.finish(out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::tests::{GOOD_STATUS, status_array};
    use msgs::builtin_interfaces::Time;
    use msgs::std_msgs::Header;

    fn header(ns: i64) -> Header {
        Header { stamp: Time::from_nanos(ns), frame_id: String::new() }
    }

    fn feed(a: &mut Aligner, ns: i64, parts: &str, out: &mut Vec<AlignedStep>) {
        for p in parts.chars() {
            match p {
                'c' => a.camera(
                    Image {
                        header: header(ns),
                        width: 2,
                        height: 1,
                        encoding: "rgb8".into(),
                        step: 6,
                        data: vec![ns as u8; 6],
                        ..Default::default()
                    },
                    out,
                ),
                'o' => a.odometry(&Odometry { header: header(ns), ..Default::default() }, out),
                's' => a.status(&DiagnosticArray { header: header(ns), ..status_array(GOOD_STATUS) }, out),
                'a' => a.action(&Joy { header: header(ns), axes: vec![0.5, -0.5], buttons: vec![] }, out),
                'k' => assert!(!a.clock(&Clock { clock: Time::from_nanos(ns) }), "the clock went on"),
                _ => unreachable!(),
            }
        }
    }

    #[test]
    fn steps_come_out_in_stamp_order_and_incomplete_ones_are_counted() {
        let mut a = Aligner::new(None);
        let mut out = Vec::new();
        feed(&mut a, 1, "soca", &mut out);
        feed(&mut a, 2, "soc", &mut out); // the node never answered stamp 2
        feed(&mut a, 3, "sca", &mut out);
        feed(&mut a, 3, "o", &mut out);
        assert_eq!(out.iter().map(|s| s.stamp_ns).collect::<Vec<_>>(), vec![1]);
        a.finish(&mut out);
        assert_eq!(out.iter().map(|s| s.stamp_ns).collect::<Vec<_>>(), vec![1, 3]);
        assert_eq!(a.stats(), AlignStats { steps: 2, dropped_steps: 1, rejected_parts: 0, late_parts: 0 });
        assert_eq!(out[1].camera.rgb, vec![3; 6], "the camera of stamp 3, not of another stamp");
        assert_eq!(out[0].action, [0.5, -0.5]);
    }

    #[test]
    fn parts_out_of_order_within_the_window_still_align() {
        let mut a = Aligner::new(None);
        let mut out = Vec::new();
        feed(&mut a, 10, "s", &mut out);
        feed(&mut a, 20, "soca", &mut out);
        feed(&mut a, 10, "oca", &mut out);
        a.finish(&mut out);
        assert_eq!(out.iter().map(|s| s.stamp_ns).collect::<Vec<_>>(), vec![10, 20]);
    }

    #[test]
    fn a_frame_of_another_size_is_rejected_not_aligned() {
        let mut a = Aligner::new(Some((4, 4)));
        let mut out = Vec::new();
        feed(&mut a, 1, "soca", &mut out);
        a.finish(&mut out);
        assert!(out.is_empty());
        assert_eq!((a.stats().rejected_parts, a.stats().dropped_steps), (1, 1));
    }

    #[test]
    fn parts_stamped_ahead_of_the_clock_are_rejected_as_the_node_rejects_them() {
        let second = crate::steps::AHEAD_OF_CLOCK_NS;
        let mut a = Aligner::new(None);
        let mut out = Vec::new();
        feed(&mut a, second, "ksoca", &mut out);
        feed(&mut a, 5 * second, "soca", &mut out); // a flood's future stamps: every part refused but the action
        feed(&mut a, 2 * second, "ksoca", &mut out);
        a.finish(&mut out);
        assert_eq!(out.iter().map(|s| s.stamp_ns).collect::<Vec<_>>(), vec![second, 2 * second]);
        assert_eq!((a.stats().rejected_parts, a.stats().dropped_steps), (3, 1));
    }

    #[test]
    fn a_clock_going_back_drops_the_old_simulators_open_stamps() {
        let mut a = Aligner::new(None);
        let mut out = Vec::new();
        feed(&mut a, 10, "ksoca", &mut out);
        feed(&mut a, 20, "kso", &mut out); // killed before its camera and action
        assert!(a.clock(&Clock { clock: Time::from_nanos(0) }), "a restart");
        feed(&mut a, 0, "soca", &mut out);
        a.finish(&mut out);
        assert_eq!(out.iter().map(|s| s.stamp_ns).collect::<Vec<_>>(), vec![10, 0], "stamp 0 is the new simulator's");
        assert_eq!(a.stats().dropped_steps, 1);
    }
}
