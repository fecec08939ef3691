//! Decision makers: each turns an assembled [`Step`] into an [`Action`].
//!
//! A policy carries whatever state it needs between steps and is told when an episode starts, so the node
//! never feeds one episode's memory into the next.
mod baselines;
mod lane_keeping;
mod learned;
mod random;

pub use baselines::{Cruise, Expert, ZeroAction};
pub use lane_keeping::LaneKeeping;
pub use learned::LearnedPolicy;
pub use random::RandomPolicy;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::observation::{CameraFrame, Step};
use crate::vehicle::{Action, VehicleLimits};

/// What a learned policy computes after its command is out, off the control path.
#[derive(Debug, Clone)]
pub struct Insight {
    /// The intrinsic reward of Eq. 15 for this step.
    pub curiosity: f32,
    /// ||h_slow - h_fast||.
    pub branch_distance: f32,
    /// The decoded one-step prior prediction of this step's camera.
    pub prediction: Option<CameraFrame>,
}

pub trait Policy {
    /// A short name for diagnostics and bags.
    fn name(&self) -> &str;
    /// Called before the first step of every episode.
    fn reset(&mut self);
    /// The action for this step: the only work on the control path.
    fn act(&mut self, step: &Step) -> Action;
    /// Work that may wait until the command is published. Optional: a policy whose state advances here
    /// finishes that at its next `act` when no one called it.
    fn after_act(&mut self) -> Option<Insight> {
        None
    }
    /// The checkpoint driving, for diagnostics and bags.
    fn model_id(&self) -> String {
        "none".into()
    }
}

/// The policies that `sf-rssm drive --policy` accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PolicyKind {
    /// Uniform random actions: the floor.
    Random,
    /// Lane keeping at a steady speed from odometry and status: the yardstick learned policies must beat.
    Scripted,
    /// Keep the speed, wheels straight.
    Zero,
    /// Hold 15 m/s, wheels straight.
    Cruise,
    /// The bridge's privileged expert (IDM car following and lane changes on the true state).
    Expert,
}

/// The speed the `cruise` baseline holds [m/s].
pub const CRUISE_BASELINE_SPEED: f64 = 15.0;

/// A policy of `kind`; with `action_noise` > 0 it records training data: its actions get [`Noisy`]'s noise,
/// and the lane keeper draws its speed per episode.
pub fn make_policy(kind: PolicyKind, seed: u64, limits: VehicleLimits, action_noise: f64) -> Box<dyn Policy> {
    let recording = action_noise > 0.0;
    let policy: Box<dyn Policy> = match kind {
        PolicyKind::Random => Box::new(RandomPolicy::new(seed)),
        PolicyKind::Scripted => Box::new(LaneKeeping::new(limits, recording, seed)),
        PolicyKind::Zero => Box::new(ZeroAction),
        PolicyKind::Cruise => Box::new(Cruise { speed: CRUISE_BASELINE_SPEED }),
        PolicyKind::Expert => Box::new(Expert::new(limits)),
    };
    if recording { Box::new(Noisy::new(policy, action_noise, seed)) } else { policy }
}

/// Exploration noise for recording training data: each episode draws a level in [0, max_level], and every action
/// gets Gaussian noise of that level on both axes.
pub struct ActionNoise {
    max_level: f64,
    level: f32,
    rng: StdRng,
}

impl ActionNoise {
    pub fn new(max_level: f64, seed: u64) -> Self {
        ActionNoise { max_level, level: 0.0, rng: StdRng::seed_from_u64(seed ^ 0x6e6f_6973) }
    }

    /// Draws the next episode's level.
    pub fn reset(&mut self) {
        self.level = self.rng.random_range(0.0..=self.max_level) as f32;
    }

    /// `clean` with this episode's noise, within the action's range.
    pub fn apply(&mut self, clean: Action) -> Action {
        let (steer, throttle) = (self.gaussian(), self.gaussian());
        Action::new(clean.steer + self.level * steer, clean.throttle_brake + self.level * throttle)
    }

    fn gaussian(&mut self) -> f32 {
        // Box-Muller.
        let u: f64 = self.rng.random_range(f64::EPSILON..1.0);
        let v: f64 = self.rng.random_range(0.0..1.0);
        ((-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()) as f32
    }
}

/// A demonstrator with exploration noise, for recording training data (`drive --action-noise SIGMA`, see
/// [`ActionNoise`]). The node publishes and records the noisy action it executed, so the bags hold the mistakes and
/// the corrections that follow them, not one action per situation. It keeps the inner policy's name, so the bags
/// still say who demonstrated.
pub struct Noisy {
    inner: Box<dyn Policy>,
    noise: ActionNoise,
}

impl Noisy {
    pub fn new(inner: Box<dyn Policy>, max_level: f64, seed: u64) -> Self {
        Noisy { inner, noise: ActionNoise::new(max_level, seed) }
    }
}

impl Policy for Noisy {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn reset(&mut self) {
        self.noise.reset();
        self.inner.reset();
    }

    fn act(&mut self, step: &Step) -> Action {
        let clean = self.inner.act(step);
        self.noise.apply(clean)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_levels_vary_per_episode_and_actions_stay_in_range() {
        let mut noisy = Noisy::new(Box::new(ZeroAction), 0.5, 7);
        let step = crate::policy::baselines::tests::step(&[], 20.0);
        let mut spreads = Vec::new();
        for _ in 0..20 {
            noisy.reset();
            let steer: Vec<f64> = (0..400).map(|_| noisy.act(&step).steer as f64).collect();
            assert!(steer.iter().all(|s| s.abs() <= 1.0));
            spreads.push((steer.iter().map(|s| s * s).sum::<f64>() / 400.0).sqrt());
        }
        let (lo, hi) = spreads.iter().fold((f64::MAX, 0.0f64), |(lo, hi), &v| (lo.min(v), hi.max(v)));
        assert!(lo < 0.15 && hi > 0.35 && hi < 0.6, "per-episode levels span [0, 0.5]: {lo} .. {hi}");
        assert_eq!(noisy.name(), "zero", "the bags name the demonstrator");
    }
}
