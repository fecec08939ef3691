//! Decision makers: each turns an assembled [`Step`] into an [`Action`].
//!
//! A policy carries whatever state it needs between steps (a recurrent state, later) and is told when an
//! episode starts, so the node never feeds one episode's memory into the next.
mod lane_keeping;
mod learned;
mod random;

pub use lane_keeping::LaneKeeping;
pub use learned::LearnedPolicy;
pub use random::RandomPolicy;

use crate::observation::{CameraFrame, Step};
use crate::vehicle::Action;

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
}

pub fn make_policy(kind: PolicyKind, seed: u64) -> Box<dyn Policy> {
    match kind {
        PolicyKind::Random => Box::new(RandomPolicy::new(seed)),
        PolicyKind::Scripted => Box::new(LaneKeeping::default()),
    }
}
