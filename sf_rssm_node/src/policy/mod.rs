//! Decision makers: each turns an assembled [`Step`] into an [`Action`].
//!
//! A policy carries whatever state it needs between steps (a recurrent state, later) and is told when an
//! episode starts, so the node never feeds one episode's memory into the next.
mod lane_keeping;
mod random;

pub use lane_keeping::LaneKeeping;
pub use random::RandomPolicy;

use crate::observation::Step;
use crate::vehicle::Action;

pub trait Policy {
    /// A short name for diagnostics and bags.
    fn name(&self) -> &str;
    /// Called before the first step of every episode.
    fn reset(&mut self);
    fn act(&mut self, step: &Step) -> Action;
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
