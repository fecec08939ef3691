//! Returns for behaviour learning: lambda-returns, return normalisation and the curiosity reward (Eq. 15-16).
//!
//! Curiosity's disagreement between the branches (`curiosity.form`), decided in README "Curiosity":
//! * `prior_kl` (the default): at each slow tick, both branches predict the latent of the same step before seeing
//!   its observation, the fast one from `h_fast` (one step of history old), the slow one from `h_slow` (its own
//!   k-step stride). Their disagreement is the symmetric KL between the two priors, summed over the latents
//!   ([`prior_disagreement`]). The cross-timescale loss pulls the fast posterior onto the slow one at every step, so
//!   both categoricals are one space. Where the model has learned the scene the two predictions agree; where it has
//!   not, two predictors from different histories fail differently. Between ticks there is no slow prediction of
//!   the current step: imagination counts the disagreement at the ticks only, and the node holds its last tick's.
//!   The node divides it by its mean over the training batches ([`NoveltyNorm`], saved with the checkpoint), so a
//!   familiar scene reads about 1.
//! * `deter_l2`: Eq. 15's `||h_slow - h_fast||_2`, every step. The two deterministic states are different spaces
//!   (nothing ties their coordinates), so the distance is mostly a fixed offset: 0.35 +- 0.03 on familiar and on
//!   unseen scenarios alike (issue 32). Kept as the `curiosity_l2` ablation.
use tch::{Kind, Tensor};

use super::dists::categorical_kl;

/// DreamerV3's lambda-returns over an imagined trajectory of H + 1 states (the start and H imagined ones):
/// `R_t = r_{t+1} + gamma c_{t+1} ((1 - lambda) v_{t+1} + lambda R_{t+1})`, `R_H = v_H`.
/// `rewards`, `conts` and `values` are `[b, H + 1]`, index t belonging to state t (index 0 of rewards and
/// conts is unused). Returns `[b, H]` for t = 0..H-1.
pub fn lambda_returns(rewards: &Tensor, conts: &Tensor, values: &Tensor, gamma: f64, lambda: f64) -> Tensor {
    let (r, c, v) = (rewards.size(), conts.size(), values.size());
    assert!(
        v.len() == 2 && r == v && c == v && v[1] >= 2,
        "lambda_returns wants rewards, conts and values of one shape [n, H + 1], H >= 1; got {r:?}, {c:?}, {v:?}"
    );
    recursion(rewards, &(conts * gamma), values, lambda, None)
}

/// The lambda-return recursion both forms share: `R_t = r_{t+1} + live_{t+1} ((1 - l_{t+1}) v_{t+1} + l_{t+1}
/// R_{t+1})`, `R_{T-1} = v_{T-1}`, over `[b, T]` tensors (`live` the discounted continuation), with `l = lambda`,
/// or `lambda x mask` per step where a mask is given; `[b, T - 1]`.
fn recursion(rewards: &Tensor, live: &Tensor, values: &Tensor, lambda: f64, mask: Option<&Tensor>) -> Tensor {
    let length = values.size()[1];
    let mut next = values.select(1, length - 1);
    let mut out = Vec::with_capacity(length as usize - 1);
    for t in (0..length - 1).rev() {
        let value = values.select(1, t + 1);
        let bootstrap = match mask {
            None => value * (1.0 - lambda) + &next * lambda,
            Some(mask) => {
                let l = mask.select(1, t + 1) * lambda;
                value * (-&l + 1.0) + &next * &l
            }
        };
        next = rewards.select(1, t + 1) + live.select(1, t + 1) * bootstrap;
        out.push(next.shallow_clone());
    }
    out.reverse();
    Tensor::stack(&out, 1)
}

/// DreamerV3 2024's lambda-returns over a replayed sequence (its `repval` loss), which train the critic on what
/// really happened: recorded rewards and terminations, bootstrapped at each step with the return imagined from
/// it (`boot`). `R_t = r_{t+1} + gamma (1 - term_{t+1}) ((1 - lambda_{t+1}) boot_{t+1} + lambda_{t+1} R_{t+1})`
/// with `lambda_{t+1} = lambda (1 - last_{t+1})`, so no return runs from one episode into the next, and
/// `R_{T-1} = boot_{T-1}`. A step is its episode's last when the next one is first (windows cross episodes).
/// `rewards`, `is_terminal`, `is_first` and `boot` are `[b, T]`; returns the targets `[b, T - 1]` for t = 0..T-2
/// and their weights: 0 on an episode's last step (terminal or truncated), which has no recorded future.
pub fn replay_lambda_returns(
    rewards: &Tensor,
    is_terminal: &Tensor,
    is_first: &Tensor,
    boot: &Tensor,
    gamma: f64,
    lambda: f64,
) -> (Tensor, Tensor) {
    let length = boot.size()[1];
    let complement = |x: &Tensor| -x.to_kind(Kind::Float) + 1.0;
    // last_t = is_first_{t+1}; the window's final step has no known successor and its lambda is never used.
    let last =
        Tensor::cat(&[is_first.narrow(1, 1, length - 1).to_kind(Kind::Float), boot.narrow(1, 0, 1).zeros_like()], 1);
    let returns = recursion(rewards, &(complement(is_terminal) * gamma), boot, lambda, Some(&complement(&last)));
    let weights = complement(&last.narrow(1, 0, length - 1)) * complement(&is_terminal.narrow(1, 0, length - 1));
    (returns, weights)
}

/// The scale of returns: EMAs (decay 0.99) of their 5th and 95th percentiles, started at zero as DreamerV3's
/// are (so the scale grows from 1 over the first hundred updates instead of jumping to the first batch's
/// spread, which an untrained critic makes arbitrary); advantages are divided by `max(1, hi - lo)`, so small
/// returns are not blown up.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReturnNorm {
    pub lo: f64,
    pub hi: f64,
    pub decay: f64,
}

impl ReturnNorm {
    pub fn new(decay: f64) -> Self {
        ReturnNorm { lo: 0.0, hi: 0.0, decay }
    }

    /// Folds in a batch of returns where their `weights` (same shape) are positive and gives the current scale.
    /// A terminal start's rollout carries no weight in the losses (it imagines on past a crash), so it does not
    /// set their scale either; DreamerV3 keeps them in the percentiles.
    pub fn update(&mut self, returns: &Tensor, weights: &Tensor) -> f64 {
        let flat = returns.detach().masked_select(&weights.gt(0.0)).to_kind(Kind::Float);
        if flat.numel() == 0 {
            return self.scale();
        }
        let lo = flat.quantile_scalar(0.05, None, false, "linear").double_value(&[]);
        let hi = flat.quantile_scalar(0.95, None, false, "linear").double_value(&[]);
        self.lo = self.decay * self.lo + (1.0 - self.decay) * lo;
        self.hi = self.decay * self.hi + (1.0 - self.decay) * hi;
        self.scale()
    }

    pub fn scale(&self) -> f64 {
        (self.hi - self.lo).max(1.0)
    }
}

/// Running maxima of the absolute extrinsic reward and of the raw branch distance, for Eq. 16's ratio.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct CuriosityMaxima {
    pub extrinsic: f64,
    pub intrinsic: f64,
}

impl CuriosityMaxima {
    /// Eq. 15-16's factor on the branch distance: `scale exp(-decay t) (r_e_max / r_i_max)`, 0 before any
    /// distance was seen. Training and the node's online curiosity both use it.
    pub fn weight(&self, scale: f64, decay: f64, t: f64) -> f64 {
        let ratio = if self.intrinsic > 1e-8 { self.extrinsic / self.intrinsic } else { 0.0 };
        scale * (-decay * t).exp() * ratio
    }
}

/// Eq. 15's distance `||h_slow - h_fast||_2` over the last axis (the `deter_l2` form), under stop-gradient.
pub fn deter_distance(h_fast: &Tensor, h_slow: &Tensor) -> Tensor {
    (h_slow.detach() - h_fast.detach()).norm_scalaropt_dim(2, [-1].as_slice(), false)
}

/// The `prior_kl` form: `(KL(f || s) + KL(s || f)) / 2` of the fast and the slow prior (log-probabilities
/// `[..., latents, C]`), summed over the latents, under stop-gradient: `[...]`. Zero where they agree.
pub fn prior_disagreement(fast_prior: &Tensor, slow_prior: &Tensor) -> Tensor {
    let (f, s) = (fast_prior.detach(), slow_prior.detach());
    (categorical_kl(&f, &s) + categorical_kl(&s, &f)) * 0.5
}

/// The mean of the `prior_kl` disagreement over the slow ticks of the training batches: an EMA over updates (decay
/// [`NoveltyNorm::DECAY`], started at the first batch), so it follows the model as it trains. Saved with the
/// checkpoint (progress.json); the node publishes the disagreement divided by it. A run saved before it has
/// `count` 0 and the node publishes 0.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct NoveltyNorm {
    pub mean: f64,
    /// Batches folded in.
    pub count: u64,
}

impl NoveltyNorm {
    pub const DECAY: f64 = 0.99;

    /// Folds in one batch's disagreement `[...]` at the steps where `ticks` (bool, same shape) holds.
    pub fn update(&mut self, disagreement: &Tensor, ticks: &Tensor) {
        let ticks = ticks.to_kind(Kind::Float);
        let count = ticks.sum(Kind::Float).double_value(&[]);
        if count < 1.0 {
            return;
        }
        let mean = (disagreement.detach() * &ticks).sum(Kind::Float).double_value(&[]) / count;
        self.mean = if self.count == 0 { mean } else { Self::DECAY * self.mean + (1.0 - Self::DECAY) * mean };
        self.count += 1;
    }

    /// `disagreement` over the training mean: about 1 on what the model was trained on; 0 before any batch.
    pub fn normalise(&self, disagreement: f64) -> f64 {
        if self.count == 0 || self.mean <= 1e-12 { 0.0 } else { disagreement / self.mean }
    }
}

/// Eq. 16 on a disagreement `[...]` per state (`signal`, from [`deter_distance`] or [`prior_disagreement`]):
/// `r_i = scale exp(-decay t) signal (r_e_max / r_i_max)`, under stop-gradient. `t` is the global env-step count;
/// the maxima are updated with this batch first.
pub fn curiosity_reward(
    signal: &Tensor,
    extrinsic: &Tensor,
    maxima: &mut CuriosityMaxima,
    scale: f64,
    decay: f64,
    t: f64,
) -> Tensor {
    let signal = signal.detach();
    maxima.extrinsic = maxima.extrinsic.max(extrinsic.detach().abs().max().double_value(&[]));
    maxima.intrinsic = maxima.intrinsic.max(signal.max().double_value(&[]));
    signal * maxima.weight(scale, decay, t)
}

/// Eq. 15-16: `r_i = scale exp(-decay t) ||h_slow - h_fast||_2 (r_e_max / r_i_max)` per state, under
/// stop-gradient (the `deter_l2` form).
pub fn curiosity(
    h_fast: &Tensor,
    h_slow: &Tensor,
    extrinsic: &Tensor,
    maxima: &mut CuriosityMaxima,
    scale: f64,
    decay: f64,
    t: f64,
) -> Tensor {
    curiosity_reward(&deter_distance(h_fast, h_slow), extrinsic, maxima, scale, decay, t)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(t: &Tensor) -> Vec<f64> {
        Vec::<f64>::try_from(t.flatten(0, -1).to_kind(Kind::Double)).unwrap()
    }

    #[test]
    #[should_panic(expected = "lambda_returns wants rewards, conts and values of one shape")]
    fn lambda_returns_names_mismatched_shapes() {
        let values = Tensor::zeros([2, 4], (Kind::Float, tch::Device::Cpu));
        let _ = lambda_returns(&values.narrow(1, 0, 3), &values, &values, 0.99, 0.95);
    }

    #[test]
    fn lambda_returns_by_hand() {
        // H = 2, gamma 0.5, lambda 0.5. r = [_, 1, 2], c = [_, 1, 0], v = [0, 4, 8].
        // R_1 = r_2 + g c_2 ((1-l) v_2 + l R_2), R_2 = v_2 = 8 -> 2 + 0.5 * 0 * ... = 2
        // R_0 = r_1 + g c_1 ((1-l) v_1 + l R_1) = 1 + 0.5 * (0.5 * 4 + 0.5 * 2) = 2.5
        let r = Tensor::from_slice(&[0.0f32, 1.0, 2.0]).view([1, 3]);
        let c = Tensor::from_slice(&[1.0f32, 1.0, 0.0]).view([1, 3]);
        let v = Tensor::from_slice(&[0.0f32, 4.0, 8.0]).view([1, 3]);
        assert_eq!(values(&lambda_returns(&r, &c, &v, 0.5, 0.5)), vec![2.5, 2.0]);
        // lambda = 0 is the one-step TD target, lambda = 1 the discounted sum bootstrapped at the end.
        assert_eq!(values(&lambda_returns(&r, &c, &v, 0.5, 0.0)), vec![1.0 + 0.5 * 4.0, 2.0]);
        let full = lambda_returns(&r, &Tensor::ones([1, 3], (Kind::Float, tch::Device::Cpu)), &v, 0.5, 1.0);
        assert_eq!(values(&full), vec![1.0 + 0.5 * (2.0 + 0.5 * 8.0), 2.0 + 0.5 * 8.0]);
    }

    #[test]
    fn replay_returns_stop_at_a_termination_and_at_an_episode_boundary() {
        let row = |v: &[f32]| Tensor::from_slice(v).view([1, -1]);
        let flag = |v: &[bool]| Tensor::from_slice(v).view([1, -1]);
        // Steps 0-2 are one episode ending in a crash at step 2; step 3 starts the next, step 4 continues it.
        let rewards = row(&[0.0, 1.0, 2.0, 0.0, 4.0]);
        let terminal = flag(&[false, false, true, false, false]);
        let first = flag(&[true, false, false, true, false]);
        let boot = row(&[10.0, 20.0, 30.0, 40.0, 50.0]);
        let (returns, weights) = replay_lambda_returns(&rewards, &terminal, &first, &boot, 0.5, 0.5);
        // R_1 = r_2 (the crash: nothing after it); R_0 = r_1 + 0.5 (0.5 boot_1 + 0.5 R_1) = 1 + 0.5 (10 + 1).
        // R_3 = r_4 + 0.5 boot_4 (the window's end) = 29; R_2 belongs to the crash step, which weighs nothing.
        let returns = values(&returns);
        assert_eq!([returns[0], returns[1], returns[3]], [6.5, 2.0, 29.0]);
        assert_eq!(values(&weights), vec![1.0, 1.0, 0.0, 1.0], "the crash step has no recorded future");
        // A truncated episode (no termination) ending at step 2: R_1 = r_2 + gamma boot_2, nothing of step 3.
        let (returns, weights) = replay_lambda_returns(&rewards, &terminal.zeros_like(), &first, &boot, 0.5, 0.5);
        assert_eq!(values(&returns)[1], 2.0 + 0.5 * 30.0);
        assert_eq!(values(&weights), vec![1.0, 1.0, 0.0, 1.0], "the truncated last step has no recorded future");
    }

    #[test]
    fn return_scale_is_clamped_at_one_and_follows_percentiles() {
        let all = |t: &Tensor| t.ones_like();
        let mut norm = ReturnNorm::new(0.99);
        let small = Tensor::linspace(0.0, 0.5, 101, (Kind::Float, tch::Device::Cpu));
        assert_eq!(norm.update(&small, &all(&small)), 1.0, "a spread below 1 is not blown up");
        // Zero-initialised EMAs: one wide batch moves the percentiles 1% of the way (scale still 1), and
        // the scale approaches the spread (95th - 5th percentile of 0..100 = 90) as batches keep coming.
        let mut norm = ReturnNorm::new(0.99);
        let wide = Tensor::linspace(0.0, 100.0, 101, (Kind::Float, tch::Device::Cpu));
        assert_eq!(norm.update(&wide, &all(&wide)), 1.0, "the first batch does not set the scale");
        assert!((norm.hi - 0.95).abs() < 1e-4 && (norm.lo - 0.05).abs() < 1e-4, "{norm:?}");
        for _ in 0..999 {
            norm.update(&wide, &all(&wide));
        }
        assert!((norm.scale() - 90.0 * (1.0 - 0.99f64.powi(1000))).abs() < 1e-2, "{}", norm.scale());
    }

    #[test]
    fn returns_without_weight_do_not_set_the_scale() {
        let cpu = (Kind::Float, tch::Device::Cpu);
        // Two weighted starts with returns 0..10, and a terminal start (weight 0) imagining returns of 1000.
        let returns =
            Tensor::cat(&[Tensor::linspace(0.0, 10.0, 20, cpu).view([2, 10]), Tensor::full([1, 10], 1000.0, cpu)], 0);
        let weights = Tensor::cat(&[Tensor::ones([2, 10], cpu), Tensor::zeros([1, 10], cpu)], 0);
        let (mut masked, mut alone) = (ReturnNorm::new(0.0), ReturnNorm::new(0.0));
        let scale = masked.update(&returns, &weights);
        assert_eq!(scale, alone.update(&returns.narrow(0, 0, 2), &weights.narrow(0, 0, 2)));
        assert!((scale - 9.0).abs() < 1e-3, "the 5th to 95th percentile of 0..10: {scale}");
        assert_eq!(masked.update(&returns, &weights.zeros_like()), scale, "no weighted return leaves it alone");
    }

    #[test]
    fn the_prior_disagreement_is_zero_where_the_priors_agree_and_grows_with_their_disagreement() {
        let _rng = crate::test_support::hold_rng();
        tch::manual_seed(3);
        let cpu = (Kind::Float, tch::Device::Cpu);
        // Two unimixed priors over 4 latents x 6 classes, and mixtures walking from the first to the second.
        let p = crate::model::dists::unimix_logits(&Tensor::randn([1, 4, 6], cpu), 0.01);
        let q = crate::model::dists::unimix_logits(&(Tensor::randn([1, 4, 6], cpu) * 3.0), 0.01);
        let between = |w: f64| (p.exp() * (1.0 - w) + q.exp() * w).log();
        assert!(values(&prior_disagreement(&p, &p))[0].abs() < 1e-6, "the same prior: no disagreement");
        let steps: Vec<f64> = [0.0, 0.25, 0.5, 0.75, 1.0]
            .iter()
            .map(|&w| values(&prior_disagreement(&between(0.0), &between(w)))[0])
            .collect();
        assert!(steps.windows(2).all(|w| w[1] > w[0]), "grows as the priors part: {steps:?}");
        assert!(steps[4] > 1.0, "two unrelated priors disagree by more than a nat: {steps:?}");
        // Symmetric, per row, and under stop-gradient.
        let (pq, qp) = (prior_disagreement(&p, &q), prior_disagreement(&q, &p));
        assert!((values(&pq)[0] - values(&qp)[0]).abs() < 1e-5);
        let rows = prior_disagreement(&Tensor::cat(&[&p, &q], 0), &Tensor::cat(&[&q, &q], 0));
        assert_eq!(rows.size(), vec![2]);
        assert!((values(&rows)[0] - values(&pq)[0]).abs() < 1e-5 && values(&rows)[1].abs() < 1e-6);
        assert!(!prior_disagreement(&p.set_requires_grad(true), &q).requires_grad());
    }

    #[test]
    fn the_novelty_norm_averages_the_ticks_only_and_follows_the_batches() {
        let mut norm = NoveltyNorm::default();
        assert_eq!(norm.normalise(3.0), 0.0, "no training batch seen: nothing to compare with");
        let d = Tensor::from_slice(&[2.0f32, 100.0, 4.0, 100.0]).view([2, 2]);
        let ticks = Tensor::from_slice(&[true, false, true, false]).view([2, 2]);
        norm.update(&d, &ticks);
        assert_eq!(
            norm,
            NoveltyNorm { mean: 3.0, count: 1 },
            "the first batch sets the mean; steps between ticks ignored"
        );
        norm.update(&d, &ticks.zeros_like());
        assert_eq!(norm.count, 1, "a batch without ticks changes nothing");
        norm.update(&(d * 2.0), &ticks);
        assert!((norm.mean - (0.99 * 3.0 + 0.01 * 6.0)).abs() < 1e-9 && norm.count == 2, "{norm:?}");
        assert!((norm.normalise(norm.mean) - 1.0).abs() < 1e-12, "the training mean reads 1");
    }

    #[test]
    fn curiosity_formula_decay_scaling_and_agreement() {
        let h_fast = Tensor::from_slice(&[0.0f32, 0.0, 1.0, 1.0]).view([2, 2]);
        let h_slow = Tensor::from_slice(&[3.0f32, 4.0, 1.0, 1.0]).view([2, 2]);
        let extrinsic = Tensor::from_slice(&[2.0f32, -10.0]);
        let mut maxima = CuriosityMaxima::default();
        // Distances 5 and 0; maxima 10 and 5: r_i = 0.1 * 1 * 5 * (10 / 5) = 1.0, and 0 where they agree.
        let r = curiosity(&h_fast, &h_slow, &extrinsic, &mut maxima, 0.1, 0.0, 0.0);
        assert_eq!(values(&r), vec![1.0, 0.0]);
        assert_eq!(maxima, CuriosityMaxima { extrinsic: 10.0, intrinsic: 5.0 });
        // Decay: exp(-1e-3 * 1000) = e^-1.
        let r = curiosity(&h_fast, &h_slow, &extrinsic, &mut maxima, 0.1, 1e-3, 1000.0);
        assert!((values(&r)[0] - (-1.0f64).exp()).abs() < 1e-6);
        // Stop-gradient: no gradient flows back into either branch.
        let h = h_fast.set_requires_grad(true);
        let r = curiosity(&h, &h_slow, &extrinsic, &mut maxima, 0.1, 0.0, 0.0);
        assert!(!r.requires_grad());
    }
}
