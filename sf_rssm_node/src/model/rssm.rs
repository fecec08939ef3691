//! The dual-branch recurrent state-space model: a fast branch updated every step and a slow branch that ticks
//! every k steps counted from the episode start. One step function serves the batched training pass (a loop
//! over time) and online stepping in the node; the recurrent state is passed explicitly.
//!
//! Decisions (README "World model"):
//! * Fast transition (`Transition::Residual`): `h_t = h_{t-1} + u * c`, with u the GRU's update gate and c its
//!   candidate in [-1, 1], then bounded by rescaling to RMS 1 when its RMS exceeds 1. The `NoResidual` ablation
//!   drops the identity path (`h_t = u * c`); `Gru` is DreamerV3's convex `h_t = h_{t-1} + u * (c - h_{t-1})`
//!   (single-scale baseline). The mean norm of h is logged so drift would be visible.
//! * Slow branch: ticks where `steps_since_episode_start % k == 0`; its input is its own previous (h, z) and
//!   the k previous actions (zero at an episode start); its posterior sees only the observation of the tick
//!   step; between ticks its state is held. It has its own prior, so it can tick in imagination.
//! * `is_first` replaces both branches' states, the previous action, the slow action buffer and the step
//!   counter before the step.
use tch::nn;
use tch::{Kind, Tensor};

use super::dists::{mode_onehot, straight_through_sample, unimix_logits};
use super::nets::{Mlp, NormLinear};
use crate::config::Transition;

/// Sizes of one branch.
#[derive(Debug, Clone, Copy)]
pub struct BranchSizes {
    pub deter: i64,
    pub hidden: i64,
    pub stoch: i64,
    pub classes: i64,
    /// Width of the action input (k actions for the slow branch).
    pub action_inputs: i64,
    pub embed: i64,
}

/// The recurrent state of one branch.
#[derive(Debug)]
pub struct BranchState {
    /// Deterministic state `[b, deter]`.
    pub h: Tensor,
    /// Stochastic state, one-hot per latent, flattened `[b, stoch * classes]`.
    pub z: Tensor,
}

impl BranchState {
    pub fn shallow_clone(&self) -> Self {
        BranchState { h: self.h.shallow_clone(), z: self.z.shallow_clone() }
    }

    /// `[h, z]`, the features heads read.
    pub fn features(&self) -> Tensor {
        Tensor::cat(&[&self.h, &self.z], -1)
    }

    /// Keeps `self` where `keep` `[b]` is true, takes `other` elsewhere.
    fn select(&self, keep: &Tensor, other: &BranchState) -> BranchState {
        let k = keep.unsqueeze(-1);
        BranchState { h: self.h.where_self(&k, &other.h), z: self.z.where_self(&k, &other.z) }
    }
}

pub struct Branch {
    sizes: BranchSizes,
    transition: Transition,
    unimix: f64,
    input: NormLinear,
    gates: NormLinear,
    prior: Mlp,
    posterior: Mlp,
    /// Learned initial deterministic state before tanh.
    init: Tensor,
}

impl Branch {
    pub fn new(p: nn::Path, sizes: BranchSizes, transition: Transition, unimix: f64) -> Self {
        let BranchSizes { deter, hidden, stoch, classes, action_inputs, embed } = sizes;
        Branch {
            sizes,
            transition,
            unimix,
            input: NormLinear::new(&p / "input", stoch * classes + action_inputs, hidden),
            gates: NormLinear::new(&p / "gru", deter + hidden, 3 * deter),
            prior: Mlp::new(&p / "prior", deter, hidden, 1, stoch * classes, 1.0),
            posterior: Mlp::new(&p / "posterior", deter + embed, hidden, 1, stoch * classes, 1.0),
            init: p.zeros("init", &[deter]),
        }
    }

    pub fn sizes(&self) -> BranchSizes {
        self.sizes
    }

    /// h0 = tanh(w), z0 = the mode of the prior at h0, for `batch` sequences.
    pub fn initial(&self, batch: i64) -> BranchState {
        let h = self.init.tanh().unsqueeze(0).expand([batch, self.sizes.deter], true).contiguous();
        let z = mode_onehot(&self.prior_logits(&h)).flatten(1, -1);
        BranchState { h, z }
    }

    /// The next deterministic state from (h, z) and the action input `[b, action_inputs]`.
    pub fn advance(&self, state: &BranchState, action: &Tensor) -> Tensor {
        let x = Tensor::cat(&[&state.z, action], -1).apply(&self.input); // [b, hidden]
        let gates = self.gates.normed(&Tensor::cat(&[&state.h, &x], -1)); // [b, 3 deter]
        let parts = gates.chunk(3, -1);
        let reset = parts[0].sigmoid();
        let cand = (reset * &parts[1]).tanh();
        let update = (&parts[2] - 1.0).sigmoid();
        let h = &state.h;
        match self.transition {
            Transition::Gru => &update * &cand + (update.ones_like() - &update) * h,
            Transition::NoResidual => update * cand,
            Transition::Residual => {
                let next = h + update * cand;
                let rms = next.square().mean_dim(-1, true, Kind::Float).sqrt();
                next / rms.clamp_min(1.0)
            }
        }
    }

    /// Unimixed prior log-probabilities `[b, stoch, classes]`.
    pub fn prior_logits(&self, h: &Tensor) -> Tensor {
        self.categorical(h.apply(&self.prior))
    }

    /// Unimixed posterior log-probabilities from h and the observation embedding.
    pub fn posterior_logits(&self, h: &Tensor, embed: &Tensor) -> Tensor {
        self.categorical(Tensor::cat(&[h, embed], -1).apply(&self.posterior))
    }

    fn categorical(&self, flat: Tensor) -> Tensor {
        let b = flat.size()[0];
        unimix_logits(&flat.view([b, self.sizes.stoch, self.sizes.classes]), self.unimix)
    }
}

/// `a / max(1, |a|)` with the divisor under stop-gradient, so unbounded samples stay in [-1, 1].
fn clip_action(action: &Tensor) -> Tensor {
    action / action.abs().clamp_min(1.0).detach()
}

fn draw(logits: &Tensor, sample: bool) -> Tensor {
    if sample { straight_through_sample(logits) } else { mode_onehot(logits) }.flatten(1, -1)
}

/// The full recurrent state carried between steps.
#[derive(Debug)]
pub struct State {
    pub fast: BranchState,
    pub slow: Option<BranchState>,
    /// The slow branch's last posterior, held between ticks (the cross-timescale target).
    pub slow_posterior: Option<Tensor>,
    /// The last k previous actions, oldest first, flattened `[b, k * action_dim]`.
    pub recent_actions: Tensor,
    /// Steps since the episode start `[b]` (int64).
    pub counter: Tensor,
}

impl State {
    pub fn shallow_clone(&self) -> State {
        State {
            fast: self.fast.shallow_clone(),
            slow: self.slow.as_ref().map(BranchState::shallow_clone),
            slow_posterior: self.slow_posterior.as_ref().map(Tensor::shallow_clone),
            recent_actions: self.recent_actions.shallow_clone(),
            counter: self.counter.shallow_clone(),
        }
    }
}

/// What one observed step produced besides the new state.
#[derive(Debug)]
pub struct StepStats {
    pub fast_prior: Tensor,
    pub fast_posterior: Tensor,
    pub slow_prior: Option<Tensor>,
    pub slow_posterior: Option<Tensor>,
    /// Whether the slow branch ticked at this step `[b]`.
    pub tick: Option<Tensor>,
}

pub struct SfRssm {
    pub fast: Branch,
    pub slow: Option<Branch>,
    pub k: i64,
    pub action_dim: i64,
}

impl SfRssm {
    pub fn initial(&self, batch: i64) -> State {
        let fast = self.fast.initial(batch);
        let slow = self.slow.as_ref().map(|s| s.initial(batch));
        let slow_posterior = self.slow.as_ref().zip(slow.as_ref()).map(|(branch, state)| {
            let (s, c) = (branch.sizes.stoch, branch.sizes.classes);
            (state.z.view([batch, s, c]) * 0.98 + 0.01).log() // a near-one-hot target before the first tick
        });
        let device = fast.h.device();
        State {
            fast,
            slow,
            slow_posterior,
            recent_actions: Tensor::zeros([batch, self.k * self.action_dim], (Kind::Float, device)),
            counter: Tensor::zeros([batch], (Kind::Int64, device)),
        }
    }

    /// One observed step: reset to `initial` (from [`Self::initial`], computed once by the caller) where
    /// `is_first` `[b]`, advance both branches with the previous action `[b, action_dim]`, and take each
    /// posterior from the observation embedding `[b, embed]`.
    pub fn observe_step(
        &self,
        initial: &State,
        state: &State,
        prev_action: &Tensor,
        embed: &Tensor,
        is_first: &Tensor,
        sample: bool,
    ) -> (State, StepStats) {
        let (mid, fast_prior, fast_posterior) = self.observe_fast(initial, state, prev_action, embed, is_first, sample);
        let (next, slow_prior, slow_posterior, tick) = self.update_slow(&mid, embed, sample);
        (next, StepStats { fast_prior, fast_posterior, slow_prior, slow_posterior, tick })
    }

    /// The control path: resets, then the fast branch's prior and posterior step. The returned state has the
    /// new fast state and action buffer; the slow branch is still held and the counter not yet advanced, which
    /// [`Self::update_slow`] does (off the control path, in the node). Returns (state, prior, posterior).
    pub fn observe_fast(
        &self,
        initial: &State,
        state: &State,
        prev_action: &Tensor,
        embed: &Tensor,
        is_first: &Tensor,
        sample: bool,
    ) -> (State, Tensor, Tensor) {
        let batch = embed.size()[0];
        let (state, prev_action) = self.reset(initial, state, prev_action, is_first, batch);
        let action = clip_action(&prev_action);
        let h = self.fast.advance(&state.fast, &action);
        let fast_prior = self.fast.prior_logits(&h);
        let fast_posterior = self.fast.posterior_logits(&h, embed);
        let fast = BranchState { z: draw(&fast_posterior, sample), h };
        let mid = State {
            fast,
            slow: state.slow,
            slow_posterior: state.slow_posterior,
            recent_actions: self.push_action(&state.recent_actions, &action),
            counter: state.counter,
        };
        (mid, fast_prior, fast_posterior)
    }

    /// The slow branch's part of a step: ticks where the counter is a multiple of k (its posterior from this
    /// step's embedding), holds elsewhere, and advances the counter.
    pub fn update_slow(
        &self,
        mid: &State,
        embed: &Tensor,
        sample: bool,
    ) -> (State, Option<Tensor>, Option<Tensor>, Option<Tensor>) {
        let batch = embed.size()[0];
        let (mut slow, mut slow_posterior, mut stats) = (None, None, (None, None, None));
        if let (Some(branch), Some(held)) = (&self.slow, &mid.slow) {
            let tick = mid.counter.remainder(self.k).eq(0); // [b]
            let h = branch.advance(held, &mid.recent_actions);
            let prior = branch.prior_logits(&h);
            let posterior = branch.posterior_logits(&h, embed);
            let ticked = BranchState { z: draw(&posterior, sample), h };
            slow = Some(ticked.select(&tick, held));
            let held_posterior = mid.slow_posterior.as_ref().expect("slow posterior with the slow state");
            slow_posterior = Some(posterior.where_self(&tick.view([batch, 1, 1]), held_posterior));
            stats = (Some(prior), Some(posterior), Some(tick));
        }
        let next = State {
            fast: mid.fast.shallow_clone(),
            slow,
            slow_posterior,
            recent_actions: mid.recent_actions.shallow_clone(),
            counter: &mid.counter + 1,
        };
        (next, stats.0, stats.1, stats.2)
    }

    /// Drops the oldest of the k buffered actions and appends `action`.
    fn push_action(&self, recent: &Tensor, action: &Tensor) -> Tensor {
        if self.k == 1 {
            return action.shallow_clone();
        }
        Tensor::cat(&[recent.narrow(1, self.action_dim, (self.k - 1) * self.action_dim), action.shallow_clone()], 1)
    }

    /// Replaces the state, previous action, action buffer and counter of sequences that start here.
    fn reset(
        &self,
        init: &State,
        state: &State,
        prev_action: &Tensor,
        is_first: &Tensor,
        batch: i64,
    ) -> (State, Tensor) {
        // Most steps start no sequence: skip the selects (and their backward) then.
        if is_first.any().int64_value(&[]) == 0 {
            return (state.shallow_clone(), prev_action.shallow_clone());
        }
        let keep = is_first.logical_not();
        let keep2 = keep.unsqueeze(-1);
        let slow_posterior = match (&state.slow_posterior, &init.slow_posterior) {
            (Some(s), Some(i)) => Some(s.where_self(&keep.view([batch, 1, 1]), i)),
            _ => None,
        };
        let reset = State {
            fast: state.fast.select(&keep, &init.fast),
            slow: state.slow.as_ref().zip(init.slow.as_ref()).map(|(s, i)| s.select(&keep, i)),
            slow_posterior,
            recent_actions: state.recent_actions.where_self(&keep2, &init.recent_actions),
            counter: state.counter.where_self(&keep, &init.counter),
        };
        (reset, prev_action.where_self(&keep2, &prev_action.zeros_like()))
    }

    /// One imagined step of the fast branch with its prior (and the slow branch at its ticks).
    pub fn imagine_step(&self, state: &State, action: &Tensor, sample: bool) -> State {
        let action = clip_action(action);
        let h = self.fast.advance(&state.fast, &action);
        let z = draw(&self.fast.prior_logits(&h), sample);
        let recent_actions = self.push_action(&state.recent_actions, &action);
        let slow = match (&self.slow, &state.slow) {
            (Some(branch), Some(held)) => {
                let tick = state.counter.remainder(self.k).eq(0);
                let h = branch.advance(held, &recent_actions);
                let z = draw(&branch.prior_logits(&h), sample);
                Some(BranchState { h, z }.select(&tick, held))
            }
            _ => None,
        };
        State {
            fast: BranchState { h, z },
            slow,
            slow_posterior: state.slow_posterior.as_ref().map(Tensor::shallow_clone),
            recent_actions,
            counter: &state.counter + 1,
        }
    }
}
