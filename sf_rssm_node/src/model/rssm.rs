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
use super::precision;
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
    /// The cell's inputs, embedded apart as in DreamerV3 2024: the action gets `hidden` units of its own rather
    /// than 2 of `stoch * classes + 2` columns of one layer, with which a model trained 600 updates on the
    /// expert's bags imagined no turn under full lock (README "Behaviour and driving").
    stoch_input: NormLinear,
    action_input: NormLinear,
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
            stoch_input: NormLinear::new(&p / "stoch_input", stoch * classes, hidden),
            action_input: NormLinear::biased(&p / "action_input", action_inputs, hidden),
            gates: NormLinear::new(&p / "gru", deter + 2 * hidden, 3 * deter),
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
        let _small_products_in_fp32 = precision::fp32_scope();
        let (z, a) = (state.z.apply(&self.stoch_input), action.apply(&self.action_input)); // [b, hidden] each
        let gates = self.gates.normed(&Tensor::cat(&[&state.h, &z, &a], -1)); // [b, 3 deter]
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
        let _small_products_in_fp32 = precision::fp32_scope();
        self.categorical(h.apply(&self.prior))
    }

    /// The observation's share of this branch's posterior, for embeddings `[..., embed]` of any number of steps.
    pub fn evidence(&self, embed: &Tensor) -> Evidence {
        let weight = self.posterior.first_weight();
        let deter = self.sizes.deter;
        let embedded = precision::matmul(embed, &weight.narrow(1, deter, self.sizes.embed).tr());
        Evidence { recurrent_weight: weight.narrow(1, 0, deter), embedded }
    }

    /// The posterior MLP (on `[h, e]`), the latent's stoch and classes, and the unimix share.
    pub fn posterior_head(&self) -> (&Mlp, i64, i64, f64) {
        (&self.posterior, self.sizes.stoch, self.sizes.classes, self.unimix)
    }

    /// Unimixed posterior log-probabilities from h `[b, deter]` and the evidence of the same step `[b, ...]`.
    pub fn posterior_logits(&self, h: &Tensor, evidence: &Evidence) -> Tensor {
        let _small_products_in_fp32 = precision::fp32_scope();
        let first = h.matmul(&evidence.recurrent_weight.tr()) + &evidence.embedded;
        self.categorical(self.posterior.forward_after_first_linear(&first))
    }

    /// One tick on the rows of `ticking` from their held state and action input, z drawn from the posterior
    /// of `evidence` where given, else from the prior (imagination). Returns the new state (the held one on the
    /// other rows) and the ticking rows' logits z was drawn from.
    fn tick(
        &self,
        held: &BranchState,
        actions: &Tensor,
        ticking: &Ticking,
        evidence: Option<&Evidence>,
        sample: bool,
    ) -> (BranchState, Tensor) {
        let rows = BranchState { h: ticking.take(&held.h), z: ticking.take(&held.z) };
        let h = self.advance(&rows, &ticking.take(actions));
        let logits = match evidence {
            Some(e) => self.posterior_logits(&h, &e.rows(ticking)),
            None => self.prior_logits(&h),
        };
        let z = draw(&logits, sample);
        (BranchState { h: ticking.put(&held.h, &h), z: ticking.put(&held.z, &z) }, logits)
    }

    fn categorical(&self, flat: Tensor) -> Tensor {
        let b = flat.size()[0];
        unimix_logits(&flat.view([b, self.sizes.stoch, self.sizes.classes]), self.unimix)
    }
}

/// The observation's share of a branch's posterior input. The posterior is an MLP on `[h, e]`, whose first
/// Linear splits as `W_h h + W_e e`: `embedded` is `W_e e`, computed for a whole sequence in one matmul before
/// the time loop (instead of a concatenation and a narrow matmul per step), and `recurrent_weight` is `W_h`,
/// narrowed once so that its gradient gathers in one piece.
#[derive(Debug)]
pub struct Evidence {
    recurrent_weight: Tensor,
    pub embedded: Tensor,
}

impl Evidence {
    /// The evidence of step `t` of a sequence's `[b, t, ...]`.
    pub fn step(&self, t: i64) -> Evidence {
        Evidence { recurrent_weight: self.recurrent_weight.shallow_clone(), embedded: self.embedded.select(1, t) }
    }

    fn rows(&self, ticking: &Ticking) -> Evidence {
        Evidence { recurrent_weight: self.recurrent_weight.shallow_clone(), embedded: ticking.take(&self.embedded) }
    }
}

/// The evidence of both branches for the same embeddings.
#[derive(Debug)]
pub struct StepEvidence {
    pub fast: Evidence,
    pub slow: Option<Evidence>,
}

impl StepEvidence {
    pub fn step(&self, t: i64) -> StepEvidence {
        StepEvidence { fast: self.fast.step(t), slow: self.slow.as_ref().map(|e| e.step(t)) }
    }
}

/// Which rows of a batch the slow branch ticks on at a step. Only those rows are computed: in training all rows
/// tick together except around episode starts, in imagination the starts' counters differ and about 1/k of the
/// rows tick at each step.
enum Ticking {
    None,
    All,
    Rows(Tensor),
}

impl Ticking {
    /// From a `[b]` bool mask (one host read).
    fn of(tick: &Tensor) -> Ticking {
        let count = tick.sum(Kind::Int64).int64_value(&[]);
        match count {
            0 => Ticking::None,
            n if n == tick.size()[0] => Ticking::All,
            _ => Ticking::Rows(tick.nonzero().squeeze_dim(-1)),
        }
    }

    /// The ticking rows of `x` `[b, ...]`.
    fn take(&self, x: &Tensor) -> Tensor {
        match self {
            Ticking::Rows(rows) => x.index_select(0, rows),
            _ => x.shallow_clone(),
        }
    }

    /// `held` with the ticking rows replaced by `values` (the rows of [`Self::take`]).
    fn put(&self, held: &Tensor, values: &Tensor) -> Tensor {
        match self {
            Ticking::None => held.shallow_clone(),
            Ticking::All => values.shallow_clone(),
            Ticking::Rows(rows) => held.index_copy(0, rows, values),
        }
    }
}

/// `a / max(1, |a|)` with the divisor under stop-gradient, so unbounded samples stay in [-1, 1].
fn clip_action(action: &Tensor) -> Tensor {
    action / action.abs().clamp_min(1.0).detach()
}

fn draw(logits: &Tensor, sample: bool) -> Tensor {
    if sample { straight_through_sample(logits) } else { mode_onehot(logits) }.flatten(1, -1)
}

/// A state whose fast branch has taken its deterministic step (`h`) but not yet seen the observation.
#[derive(Debug)]
pub struct Advanced {
    state: State,
    h: Tensor,
    recent_actions: Tensor,
}

impl Advanced {
    /// The fast branch's deterministic state `[b, deter]` for the coming observation.
    pub fn h(&self) -> &Tensor {
        &self.h
    }

    pub fn shallow_clone(&self) -> Advanced {
        Advanced {
            state: self.state.shallow_clone(),
            h: self.h.shallow_clone(),
            recent_actions: self.recent_actions.shallow_clone(),
        }
    }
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

/// What one observed step produced besides the new state. The priors are functions of the new h alone
/// (`Branch::prior_logits`): a caller computes them when it needs them, the training pass for all steps at once.
#[derive(Debug)]
pub struct StepStats {
    pub fast_posterior: Tensor,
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
    /// Both branches' evidence from embeddings `[b, e]` (one step) or `[b, t, e]` (a sequence).
    pub fn evidence(&self, embed: &Tensor) -> StepEvidence {
        StepEvidence { fast: self.fast.evidence(embed), slow: self.slow.as_ref().map(|s| s.evidence(embed)) }
    }

    /// The `prior_kl` curiosity's disagreement `[b]` between the fast prior at `fast_h` and the slow prior at
    /// `slow_h` ([`super::returns::prior_disagreement`]); None without a slow branch.
    pub fn prior_disagreement(&self, fast_h: &Tensor, slow_h: &Tensor) -> Option<Tensor> {
        let slow = self.slow.as_ref()?;
        Some(super::returns::prior_disagreement(&self.fast.prior_logits(fast_h), &slow.prior_logits(slow_h)))
    }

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
    /// posterior from the observation's evidence ([`Self::evidence`] of its embedding `[b, embed]`).
    pub fn observe_step(
        &self,
        initial: &State,
        state: &State,
        prev_action: &Tensor,
        evidence: &StepEvidence,
        is_first: &Tensor,
        sample: bool,
    ) -> (State, StepStats) {
        let (mid, fast_posterior) = self.observe_fast(initial, state, prev_action, &evidence.fast, is_first, sample);
        let (next, slow_posterior, tick) = self.update_slow(&mid, evidence.slow.as_ref(), sample);
        (next, StepStats { fast_posterior, slow_posterior, tick })
    }

    /// The control path: resets, then the fast branch's posterior step. The returned state has the new fast
    /// state and action buffer; the slow branch is still held and the counter not yet advanced, which
    /// [`Self::update_slow`] does (off the control path, in the node). Returns (state, posterior).
    pub fn observe_fast(
        &self,
        initial: &State,
        state: &State,
        prev_action: &Tensor,
        evidence: &Evidence,
        is_first: &Tensor,
        sample: bool,
    ) -> (State, Tensor) {
        let (state, prev_action) = self.reset(initial, state, prev_action, is_first, evidence.embedded.size()[0]);
        self.posterior_fast(self.advance_fast(state, &prev_action), evidence, sample)
    }

    /// The fast branch's deterministic step into the next observation: a function of the past alone (the state
    /// and the action taken in it), so the node computes it before that observation arrives.
    pub fn advance_fast(&self, state: State, prev_action: &Tensor) -> Advanced {
        let action = clip_action(prev_action);
        let h = self.fast.advance(&state.fast, &action);
        let recent_actions = self.push_action(&state.recent_actions, &action);
        Advanced { state, h, recent_actions }
    }

    /// The fast branch's posterior on an advanced state: the part of a step that needs its observation.
    pub fn posterior_fast(&self, advanced: Advanced, evidence: &Evidence, sample: bool) -> (State, Tensor) {
        let fast_posterior = self.fast.posterior_logits(&advanced.h, evidence);
        let z = draw(&fast_posterior, sample);
        (Self::observed_fast(advanced, z), fast_posterior)
    }

    /// The state after the fast branch's posterior step, given its drawn latent `z` `[b, stoch * classes]`.
    pub fn observed_fast(advanced: Advanced, z: Tensor) -> State {
        let Advanced { state, h, recent_actions } = advanced;
        State {
            fast: BranchState { z, h },
            slow: state.slow,
            slow_posterior: state.slow_posterior,
            recent_actions,
            counter: state.counter,
        }
    }

    /// The slow branch's part of a step: ticks where the counter is a multiple of k (its posterior from this
    /// step's evidence, the slow branch's, given whenever it exists), holds elsewhere, and advances the counter.
    /// Returns the new state, the posterior (the held one where a row does not tick) and the tick mask `[b]`.
    pub fn update_slow(
        &self,
        mid: &State,
        evidence: Option<&Evidence>,
        sample: bool,
    ) -> (State, Option<Tensor>, Option<Tensor>) {
        let (mut slow, mut slow_posterior, mut tick_mask) = (None, None, None);
        if let (Some(branch), Some(held), Some(held_posterior)) = (&self.slow, &mid.slow, &mid.slow_posterior) {
            let tick = mid.counter.remainder(self.k).eq(0); // [b]
            let (state, posterior) = match Ticking::of(&tick) {
                Ticking::None => (held.shallow_clone(), held_posterior.shallow_clone()),
                ticking => {
                    let evidence = evidence.expect("slow evidence with the slow branch");
                    let (ticked, posterior) = branch.tick(held, &mid.recent_actions, &ticking, Some(evidence), sample);
                    (ticked, ticking.put(held_posterior, &posterior))
                }
            };
            slow = Some(state);
            slow_posterior = Some(posterior);
            tick_mask = Some(tick);
        }
        let next = State {
            fast: mid.fast.shallow_clone(),
            slow,
            slow_posterior: slow_posterior.as_ref().map(Tensor::shallow_clone),
            recent_actions: mid.recent_actions.shallow_clone(),
            counter: &mid.counter + 1,
        };
        (next, slow_posterior, tick_mask)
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
            (Some(branch), Some(held)) => match Ticking::of(&state.counter.remainder(self.k).eq(0)) {
                Ticking::None => Some(held.shallow_clone()),
                ticking => Some(branch.tick(held, &recent_actions, &ticking, None, sample).0),
            },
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

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;
    use tch::nn::VarStore;

    const SIZES: BranchSizes = BranchSizes { deter: 16, hidden: 12, stoch: 3, classes: 5, action_inputs: 8, embed: 20 };

    fn max_difference(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    /// The posterior as written in the paper: the MLP on the concatenation `[h, e]`.
    fn posterior_by_concatenation(branch: &Branch, h: &Tensor, embed: &Tensor) -> Tensor {
        branch.categorical(Tensor::cat(&[h, embed], -1).apply(&branch.posterior))
    }

    #[test]
    fn the_split_posterior_input_equals_the_concatenated_one_for_a_step_and_for_a_sequence() {
        let _rng = crate::test_support::hold_rng();
        tch::manual_seed(0);
        let vs = VarStore::new(Device::Cpu);
        let branch = Branch::new(vs.root() / "b", SIZES, Transition::Gru, 0.01);
        let h = Tensor::randn([4, 16], (Kind::Float, Device::Cpu));
        let embed = Tensor::randn([4, 7, 20], (Kind::Float, Device::Cpu));
        let sequence = tch::no_grad(|| branch.evidence(&embed));
        for t in [0, 3, 6] {
            let expected = tch::no_grad(|| posterior_by_concatenation(&branch, &h, &embed.select(1, t)));
            let from_step = tch::no_grad(|| branch.posterior_logits(&h, &branch.evidence(&embed.select(1, t))));
            let from_sequence = tch::no_grad(|| branch.posterior_logits(&h, &sequence.step(t)));
            assert!(max_difference(&from_step, &expected) < 1e-5, "step {t}");
            assert!(max_difference(&from_sequence, &expected) < 1e-5, "sequence step {t}");
        }
    }

    #[test]
    fn the_slow_branch_computed_on_its_ticking_rows_equals_the_masked_whole_batch() {
        let _rng = crate::test_support::hold_rng();
        tch::manual_seed(0);
        let vs = VarStore::new(Device::Cpu);
        let fast =
            Branch::new(vs.root() / "fast", BranchSizes { action_inputs: 2, ..SIZES }, Transition::Residual, 0.01);
        let slow = Branch::new(vs.root() / "slow", SIZES, Transition::Gru, 0.01);
        let rssm = SfRssm { fast, slow: Some(slow), k: 4, action_dim: 2 };
        let batch = 5;
        let random = |shape: &[i64]| Tensor::randn(shape, (Kind::Float, Device::Cpu));
        let mut mid = rssm.initial(batch);
        let held =
            BranchState { h: random(&[batch, 16]).tanh(), z: mode_onehot(&random(&[batch, 3, 5])).flatten(1, -1) };
        mid.slow = Some(held.shallow_clone());
        mid.slow_posterior = Some(random(&[batch, 3, 5]).log_softmax(-1, Kind::Float));
        mid.recent_actions = random(&[batch, 8]);
        let embed = random(&[batch, 20]);
        let evidence = rssm.evidence(&embed);
        // Rows 1 and 3 tick (counter a multiple of 4), the others hold; then all tick; then none.
        for counters in [[1i64, 4, 6, 8, 3], [0, 4, 8, 12, 16], [1, 2, 3, 5, 6]] {
            mid.counter = Tensor::from_slice(&counters);
            let (next, posterior, tick) = tch::no_grad(|| rssm.update_slow(&mid, evidence.slow.as_ref(), false));
            let tick = tick.unwrap();
            let branch = rssm.slow.as_ref().unwrap();
            let h = tch::no_grad(|| branch.advance(&held, &mid.recent_actions));
            let expected_posterior = tch::no_grad(|| posterior_by_concatenation(branch, &h, &embed));
            let expected = BranchState { h, z: mode_onehot(&expected_posterior).flatten(1, -1) }.select(&tick, &held);
            let got = next.slow.unwrap();
            assert!(max_difference(&got.h, &expected.h) < 1e-5, "h at counters {counters:?}");
            assert!(max_difference(&got.z, &expected.z) < 1e-5, "z at counters {counters:?}");
            let ticks = tick.view([batch, 1, 1]);
            let masked = |x: &Tensor| x.where_self(&ticks, &x.zeros_like());
            let posterior = posterior.unwrap();
            assert!(max_difference(&masked(&posterior), &masked(&expected_posterior)) < 1e-5, "{counters:?}");
            let held_posterior = mid.slow_posterior.as_ref().unwrap();
            let expected_held = expected_posterior.where_self(&ticks, held_posterior);
            assert!(max_difference(&next.slow_posterior.unwrap(), &expected_held) < 1e-5, "{counters:?}");
            // Imagination ticks the same rows, z from the prior.
            let action = random(&[batch, 2]);
            let imagined = tch::no_grad(|| rssm.imagine_step(&mid, &action, false)).slow.unwrap();
            let recent = rssm.push_action(&mid.recent_actions, &clip_action(&action));
            let h = tch::no_grad(|| branch.advance(&held, &recent));
            let z = tch::no_grad(|| mode_onehot(&branch.prior_logits(&h)).flatten(1, -1));
            let expected = BranchState { h, z }.select(&tick, &held);
            assert!(max_difference(&imagined.h, &expected.h) < 1e-5, "imagined h at counters {counters:?}");
            assert!(max_difference(&imagined.z, &expected.z) < 1e-5, "imagined z at counters {counters:?}");
        }
    }

    #[test]
    fn the_cell_tells_a_small_steer_from_full_lock() {
        // The action has an embedding of its own; a norm right after a bias-free product would divide its size
        // away (LN(W a) is the same for a = (0.2, 0) and (1, 0)), leaving only the steering's sign.
        let _rng = crate::test_support::hold_rng();
        tch::manual_seed(0);
        let vs = VarStore::new(Device::Cpu);
        let sizes = BranchSizes { deter: 64, hidden: 64, stoch: 16, classes: 16, action_inputs: 2, embed: 8 };
        let branch = Branch::new(vs.root() / "fast", sizes, Transition::Residual, 0.01);
        let batch = 64;
        let options = (Kind::Float, Device::Cpu);
        let state = BranchState {
            h: Tensor::randn([batch, 64], options).tanh(),
            z: mode_onehot(&Tensor::randn([batch, 16, 16], options)).flatten(1, -1),
        };
        let next = |steer: f64| {
            let action = Tensor::stack(&[Tensor::full([batch], steer, options), Tensor::zeros([batch], options)], 1);
            tch::no_grad(|| branch.advance(&state, &action))
        };
        let (small, large, left) = (next(0.2), next(1.0), next(-1.0));
        let small_to_large = max_difference(&small, &large);
        assert!(small_to_large > 0.2 * max_difference(&large, &left), "0.2 against 1: {small_to_large}");
    }
}
