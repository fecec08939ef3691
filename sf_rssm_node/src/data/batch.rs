//! A batch of training sequences, and what the trainer and the evaluator make of one: its tensors and the
//! behaviour-cloning targets.
use tch::{Device, Tensor};

use super::dataset::Steps;
use crate::model::world_model::{MEASUREMENTS, SequenceBatch};
use crate::vehicle::VehicleLimits;

/// A batch of sequences, `[batch, length, ...]` row-major.
#[derive(Debug, Clone)]
pub struct Batch {
    pub batch: usize,
    pub length: usize,
    pub steps: Steps,
}

impl Batch {
    /// The batch as tensors on `device`.
    pub fn to_tensors(&self, height: u32, width: u32, device: Device) -> SequenceBatch {
        let (b, t) = (self.batch as i64, self.length as i64);
        let s = &self.steps;
        let actions: Vec<f32> = s.actions.iter().flatten().copied().collect();
        let measurements: Vec<f32> = s.measurements.iter().flatten().copied().collect();
        SequenceBatch {
            images: Tensor::from_slice(&s.images).view([b, t, height as i64, width as i64, 3]).to_device(device),
            actions: Tensor::from_slice(&actions).view([b, t, 2]).to_device(device),
            rewards: Tensor::from_slice(&s.rewards).view([b, t]).to_device(device),
            is_first: Tensor::from_slice(&s.is_first).view([b, t]).to_device(device),
            is_terminal: Tensor::from_slice(&s.is_terminal).view([b, t]).to_device(device),
            measurements: Tensor::from_slice(&measurements).view([b, t, MEASUREMENTS]).to_device(device),
        }
    }

    /// What behaviour cloning imitates at each step of a batch, flattened: the privileged expert's action where the
    /// bridge's status carried one (a teacher that labels every state the car visits, the learned driver's own too,
    /// as in DAgger and CARLA's "learning by cheating"), else the executed action of a demonstrator's bag; and whether
    /// the step has a target at all (without `dagger`, only a demonstrator's steps have one).
    pub fn cloning_targets(&self, max_steer: f64, dagger: bool) -> (Vec<f32>, Vec<bool>) {
        let limits = VehicleLimits::with_max_steer(max_steer);
        let s = &self.steps;
        let mut targets = Vec::with_capacity(2 * s.actions.len());
        let mut labelled = Vec::with_capacity(s.actions.len());
        for ((action, [accel, steer]), demo) in s.actions.iter().zip(&s.expert).zip(&s.is_demo) {
            let target = if accel.is_finite() && steer.is_finite() {
                limits.normalise(*accel as f64, *steer as f64).axes()
            } else {
                *action
            };
            targets.extend(target);
            labelled.push(*demo || (dagger && accel.is_finite()));
        }
        (targets, labelled)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::dataset::Steps;

    #[test]
    fn cloning_prefers_the_experts_label_then_a_demonstrators_action() {
        let nan = f32::NAN;
        let steps = Steps {
            actions: vec![[0.3, 0.1], [0.3, 0.1], [0.3, 0.1]],
            // Labelled by the expert (steer 0.05 rad = half the 0.1 rad range, brake 2.5 m/s^2); a
            // demonstrator's step without a label; a learned driver's step without one.
            expert: vec![[-2.5, 0.05], [nan, nan], [nan, nan]],
            is_demo: vec![false, true, false],
            ..Default::default()
        };
        let batch = Batch { batch: 1, length: 3, steps };
        let (targets, labelled) = batch.cloning_targets(0.1, true);
        assert_eq!(targets[..4], [0.5, -0.5, 0.3, 0.1]);
        assert_eq!(labelled, vec![true, true, false]);
        let (_, labelled) = batch.cloning_targets(0.1, false);
        assert_eq!(labelled, vec![false, true, false], "without DAgger only the demonstrator's steps");
    }
}
