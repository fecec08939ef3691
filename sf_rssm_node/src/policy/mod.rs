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

use rand::Rng;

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
    /// Work that may wait until the command is published.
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
    /// The bridge's privileged expert (highway-env's IDM and MOBIL on the true state).
    Expert,
}

/// The speed the `cruise` baseline holds [m/s].
pub const CRUISE_BASELINE_SPEED: f64 = 15.0;

/// A policy of `kind`; `action_noise` is the lane keeper's largest per-episode noise level (0: none).
pub fn make_policy(kind: PolicyKind, seed: u64, limits: VehicleLimits, action_noise: f64) -> Box<dyn Policy> {
    match kind {
        PolicyKind::Random => Box::new(RandomPolicy::new(seed)),
        PolicyKind::Scripted => Box::new(LaneKeeping::new(limits, action_noise, seed)),
        PolicyKind::Zero => Box::new(ZeroAction),
        PolicyKind::Cruise => Box::new(Cruise { speed: CRUISE_BASELINE_SPEED }),
        PolicyKind::Expert => Box::new(Expert::new(limits)),
    }
}

/// A standard normal draw (Box-Muller), for action noise.
pub(crate) fn gaussian(rng: &mut impl Rng) -> f32 {
    let u: f64 = rng.random_range(f64::EPSILON..1.0);
    let v: f64 = rng.random_range(0.0..1.0);
    ((-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()) as f32
}
