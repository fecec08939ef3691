//! Steps from stamped parts, and where episodes start (sans-io): one assembler and one episode rule, shared by
//! the node (what it acts on, when it resets its policy) and the dataset (what training reads, `is_first`), so
//! the two see the same steps by construction.
//!
//! A step is the set of parts that share a stamp. Parts may arrive in any order and interleaved across stamps;
//! a stamp that can no longer complete is dropped and counted, never filled in from another stamp, and the open
//! stamps are bounded, so memory stays bounded whatever the input does.
use std::collections::BTreeMap;

use crate::observation::SimStatus;

/// The parts of one stamp, filled in as they arrive.
pub trait Parts: Default {
    type Step;

    fn is_complete(&self) -> bool;

    /// The step, if every part is in.
    fn into_step(self, stamp_ns: i64) -> Option<Self::Step>;
}

/// When a complete stamp comes out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Emit {
    /// At once, dropping the older stamps still open: a live controller acts on the newest complete step and
    /// never waits for a part that may have been lost.
    Eager,
    /// In stamp order: an older open stamp holds the newer ones back until it completes or falls out of the
    /// window (a recording, which may interleave its messages).
    InOrder,
}

pub struct StampAssembler<P> {
    pending: BTreeMap<i64, P>,
    /// Stamps up to this one are settled: emitted or dropped.
    settled: Option<i64>,
    window: usize,
    emit: Emit,
    /// Steps handed out.
    pub emitted: u64,
    /// Stamps dropped with some but not all of their parts.
    pub dropped: u64,
    /// Parts that arrived for a stamp already settled (late or duplicated).
    pub late: u64,
}

impl<P: Parts> StampAssembler<P> {
    /// An assembler that keeps at most `window` stamps open.
    pub fn new(emit: Emit, window: usize) -> Self {
        StampAssembler {
            pending: BTreeMap::new(),
            settled: None,
            window: window.max(1),
            emit,
            emitted: 0,
            dropped: 0,
            late: 0,
        }
    }

    /// Adds a part to stamp `stamp_ns` with `fill`; pushes the steps this completes onto `out`.
    pub fn add(&mut self, stamp_ns: i64, fill: impl FnOnce(&mut P), out: &mut Vec<P::Step>) {
        if self.settled.is_some_and(|settled| stamp_ns <= settled) {
            self.late += 1;
            return;
        }
        let entry = self.pending.entry(stamp_ns).or_default();
        fill(entry);
        if self.emit == Emit::Eager && entry.is_complete() {
            let newer = self.pending.split_off(&stamp_ns);
            self.dropped += self.pending.len() as u64;
            self.pending = newer;
        }
        while let Some(oldest) = self.pending.first_entry() {
            if !(oldest.get().is_complete() || self.pending.len() > self.window) {
                break;
            }
            let (stamp, parts) = self.pending.pop_first().expect("non-empty");
            self.settle(stamp, parts, out);
        }
    }

    /// Settles every open stamp (the end of the input).
    pub fn finish(&mut self, out: &mut Vec<P::Step>) {
        while let Some((stamp, parts)) = self.pending.pop_first() {
            self.settle(stamp, parts, out);
        }
    }

    /// Forgets the open stamps and what was settled, e.g. when the sim clock jumps back (a restarted bridge).
    pub fn clear(&mut self) {
        self.dropped += self.pending.len() as u64;
        self.pending.clear();
        self.settled = None;
    }

    pub fn open_stamps(&self) -> usize {
        self.pending.len()
    }

    fn settle(&mut self, stamp: i64, parts: P, out: &mut Vec<P::Step>) {
        self.settled = Some(stamp);
        match parts.into_step(stamp) {
            Some(step) => {
                self.emitted += 1;
                out.push(step);
            }
            None => self.dropped += 1,
        }
    }
}

/// How far past the sim time known (the latest `/clock`, or the newest step answered where a best-effort `/clock`
/// message was lost) a part's stamp may be: a part can overtake its tick's `/clock` message (another topic) by a
/// tick or so, never by a second.
pub const AHEAD_OF_CLOCK_NS: i64 = 1_000_000_000;

/// The node's rules for the sim clock, shared with the dataset so that training reads a recording as the node
/// read it live: a `/clock` that goes back is a restarted simulator (its steps are new ones, not late parts of the
/// old), and once a `/clock` has come, a part stamped more than [`AHEAD_OF_CLOCK_NS`] past the time known is
/// rejected (a flood of future stamps would crowd the real steps out of the assembler's window).
#[derive(Debug, Default, Clone, Copy)]
pub struct SimClock {
    /// The latest `/clock` [ns]; `None` before the first.
    clock: Option<i64>,
    newest_step: i64,
}

impl SimClock {
    /// Takes a `/clock`; returns whether it went back (the simulator restarted: the caller clears what it holds).
    pub fn tick(&mut self, clock_ns: i64) -> bool {
        let restarted = self.clock.is_some_and(|c| clock_ns < c);
        if restarted {
            self.newest_step = 0;
        }
        self.clock = Some(clock_ns);
        restarted
    }

    /// The step stamped `stamp_ns` was answered (the node) or emitted (a recording).
    pub fn answered(&mut self, stamp_ns: i64) {
        self.newest_step = stamp_ns;
    }

    /// Whether a part stamped `stamp_ns` may join a step.
    pub fn admits(&self, stamp_ns: i64) -> bool {
        self.clock.is_none_or(|clock| stamp_ns <= clock.max(self.newest_step) + AHEAD_OF_CLOCK_NS)
    }

    /// The latest `/clock` [ns], 0 before the first.
    pub fn now_ns(&self) -> i64 {
        self.clock.unwrap_or(0)
    }
}

/// Where an episode starts: at the first step seen, after a step that ended one (terminated or truncated), where
/// the episode number changes, or where the step counter does not advance (a restarted bridge numbers its
/// episodes afresh), and at the next step after [`EpisodeStarts::interrupt`] (a new bag file, the sim clock
/// going back).
#[derive(Debug, Default, Clone)]
pub struct EpisodeStarts {
    /// The last step's (episode, step, ended).
    last: Option<(u64, u64, bool)>,
    interrupted: bool,
}

impl EpisodeStarts {
    /// Whether the step with this status starts an episode; steps must be given in order.
    pub fn starts(&mut self, status: &SimStatus) -> bool {
        let starts = self.interrupted
            || self.last.is_none_or(|(episode, step, ended)| ended || episode != status.episode || status.step <= step);
        self.last = Some((status.episode, status.step, status.terminated || status.truncated));
        self.interrupted = false;
        starts
    }

    /// The next step starts an episode, whatever its status says.
    pub fn interrupt(&mut self) {
        self.interrupted = true;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::tests::{GOOD_STATUS, status_array};
    use crate::observation::validate_status;

    /// Two parts, `a` and `b`, each a byte.
    #[derive(Default)]
    struct Pair(Option<u8>, Option<u8>);

    impl Parts for Pair {
        type Step = (i64, u8, u8);

        fn is_complete(&self) -> bool {
            self.0.is_some() && self.1.is_some()
        }

        fn into_step(self, stamp_ns: i64) -> Option<Self::Step> {
            Some((stamp_ns, self.0?, self.1?))
        }
    }

    fn feed(assembler: &mut StampAssembler<Pair>, parts: &[(i64, char, u8)]) -> Vec<(i64, u8, u8)> {
        let mut out = Vec::new();
        for &(stamp, which, value) in parts {
            let fill = move |p: &mut Pair| match which {
                'a' => p.0 = Some(value),
                _ => p.1 = Some(value),
            };
            assembler.add(stamp, fill, &mut out);
        }
        out
    }

    #[test]
    fn eager_emits_the_newest_complete_stamp_at_once_and_drops_the_older_open_ones() {
        let mut a = StampAssembler::new(Emit::Eager, 16);
        let out = feed(&mut a, &[(1, 'a', 10), (2, 'a', 20), (2, 'b', 21)]);
        assert_eq!(out, vec![(2, 20, 21)], "stamp 1 never mixes with stamp 2's parts");
        assert_eq!(a.dropped, 1);
        assert!(feed(&mut a, &[(1, 'b', 11)]).is_empty());
        assert_eq!(a.late, 1, "a part for a dropped stamp is late");
    }

    #[test]
    fn in_order_waits_for_an_older_stamp_within_the_window() {
        let mut a = StampAssembler::new(Emit::InOrder, 4);
        assert!(feed(&mut a, &[(1, 'a', 10), (2, 'a', 20), (2, 'b', 21)]).is_empty());
        let out = feed(&mut a, &[(1, 'b', 11)]);
        assert_eq!(out, vec![(1, 10, 11), (2, 20, 21)]);
        assert_eq!((a.emitted, a.dropped, a.late), (2, 0, 0));
    }

    #[test]
    fn open_stamps_stay_within_the_window_in_both_modes() {
        for emit in [Emit::Eager, Emit::InOrder] {
            let mut a = StampAssembler::new(emit, 8);
            let parts: Vec<_> = (0..100).map(|i| (i, 'a', 0)).collect();
            assert!(feed(&mut a, &parts).is_empty());
            assert_eq!(a.open_stamps(), 8);
            assert_eq!(a.dropped, 92);
        }
    }

    #[test]
    fn finish_settles_what_is_open_and_clear_forgets_it() {
        let mut a = StampAssembler::new(Emit::InOrder, 8);
        feed(&mut a, &[(1, 'a', 10), (2, 'a', 20), (2, 'b', 21)]);
        let mut out = Vec::new();
        a.finish(&mut out);
        assert_eq!((out, a.dropped), (vec![(2, 20, 21)], 1));
        a.clear();
        assert_eq!(feed(&mut a, &[(1, 'a', 1), (1, 'b', 2)]), vec![(1, 1, 2)], "after a clock reset, stamps anew");
    }

    #[test]
    fn parts_ahead_of_the_clock_are_refused_once_a_clock_came_and_a_clock_going_back_is_a_restart() {
        let mut c = SimClock::default();
        assert!(c.admits(1_000 * AHEAD_OF_CLOCK_NS), "before any /clock, nothing is known to be ahead");
        assert!(!c.tick(5 * AHEAD_OF_CLOCK_NS));
        assert!(c.admits(6 * AHEAD_OF_CLOCK_NS));
        assert!(!c.admits(6 * AHEAD_OF_CLOCK_NS + 1));
        c.answered(7 * AHEAD_OF_CLOCK_NS);
        assert!(c.admits(8 * AHEAD_OF_CLOCK_NS), "the newest answered step counts where a /clock was lost");
        assert!(c.tick(AHEAD_OF_CLOCK_NS), "the clock went back");
        assert!(!c.admits(2 * AHEAD_OF_CLOCK_NS + 1), "a restart forgets the old simulator's steps");
        assert_eq!(c.now_ns(), AHEAD_OF_CLOCK_NS);
    }

    fn status(episode: u64, step: u64, ended: bool) -> SimStatus {
        let mut s = validate_status(&status_array(GOOD_STATUS)).expect("valid");
        (s.episode, s.step, s.terminated, s.truncated) = (episode, step, false, ended);
        s
    }

    #[test]
    fn episodes_start_at_the_first_step_a_new_number_after_an_end_and_where_the_counter_goes_back() {
        let mut e = EpisodeStarts::default();
        let starts: Vec<bool> = [
            status(3, 5, false), // the first step seen, mid-episode
            status(3, 6, false),
            status(3, 7, true),  // the time limit
            status(3, 8, false), // a step after the end starts one even with the same number
            status(4, 9, false), // a new episode number
            status(4, 0, false), // the counter went back: a restarted bridge reusing the number
            status(4, 1, false),
        ]
        .iter()
        .map(|s| e.starts(s))
        .collect();
        assert_eq!(starts, [true, false, false, true, true, true, false]);
        e.interrupt();
        assert!(e.starts(&status(4, 2, false)), "a new bag file or a clock reset starts one");
        assert!(!e.starts(&status(4, 3, false)));
    }
}
