//! Input watchdog (sans-io): notices when complete steps stop arriving, so the node can command a stop.
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchdogState {
    /// No step seen yet.
    Waiting,
    Ok,
    /// No complete step for longer than the limit: the node commands a stop.
    Stale,
}

impl WatchdogState {
    pub fn as_str(self) -> &'static str {
        match self {
            WatchdogState::Waiting => "waiting",
            WatchdogState::Ok => "ok",
            WatchdogState::Stale => "stale",
        }
    }
}

pub struct Watchdog {
    stale_after: Duration,
    last_step: Option<Instant>,
    state: WatchdogState,
    /// Times the inputs went stale.
    pub trips: u64,
}

impl Watchdog {
    pub fn new(stale_after: Duration) -> Self {
        Watchdog { stale_after, last_step: None, state: WatchdogState::Waiting, trips: 0 }
    }

    pub fn step_arrived(&mut self, now: Instant) {
        self.last_step = Some(now);
        self.state = WatchdogState::Ok;
    }

    /// Updates the state; true when the inputs have just gone stale.
    pub fn check(&mut self, now: Instant) -> bool {
        let Some(last) = self.last_step else { return false };
        if self.state == WatchdogState::Ok && now.duration_since(last) > self.stale_after {
            self.state = WatchdogState::Stale;
            self.trips += 1;
            return true;
        }
        false
    }

    pub fn state(&self) -> WatchdogState {
        self.state
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trips_once_after_the_limit_and_recovers_on_a_step() {
        let t0 = Instant::now();
        let mut w = Watchdog::new(Duration::from_millis(500));
        assert!(!w.check(t0 + Duration::from_secs(10)), "no trip before the first step");
        w.step_arrived(t0);
        assert!(!w.check(t0 + Duration::from_millis(400)));
        assert!(w.check(t0 + Duration::from_millis(600)));
        assert!(!w.check(t0 + Duration::from_millis(700)), "trips once");
        assert_eq!(w.state(), WatchdogState::Stale);
        w.step_arrived(t0 + Duration::from_millis(800));
        assert_eq!((w.state(), w.trips), (WatchdogState::Ok, 1));
    }
}
