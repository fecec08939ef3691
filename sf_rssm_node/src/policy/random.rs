use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::Policy;
use crate::observation::Step;
use crate::vehicle::Action;

/// Independent uniform actions in [-1, 1]^2, seeded for repeatable runs.
pub struct RandomPolicy {
    rng: StdRng,
}

impl RandomPolicy {
    pub fn new(seed: u64) -> Self {
        RandomPolicy { rng: StdRng::seed_from_u64(seed) }
    }
}

impl Policy for RandomPolicy {
    fn name(&self) -> &str {
        "random"
    }

    fn reset(&mut self) {}

    fn act(&mut self, _step: &Step) -> Action {
        Action::new(self.rng.random_range(-1.0..=1.0), self.rng.random_range(-1.0..=1.0))
    }
}
