//! DreamerV3's distributions as free functions: symlog, two-hot, unimix categoricals, straight-through
//! samples and the KL with free bits.
use tch::{Kind, Tensor};

use super::fused::onehot_sample;

/// `sign(x) ln(1 + |x|)`.
pub fn symlog(x: &Tensor) -> Tensor {
    x.sign() * x.abs().log1p()
}

/// The inverse of [`symlog`]: `sign(x) (e^|x| - 1)`.
pub fn symexp(x: &Tensor) -> Tensor {
    x.sign() * x.abs().expm1()
}

/// `n` bin centres spread evenly over [lo, hi] (DreamerV3: 255 over [-20, 20] in symlog space).
pub fn bins(n: i64, lo: f64, hi: f64) -> Tensor {
    Tensor::linspace(lo, hi, n, (Kind::Float, tch::Device::Cpu))
}

/// Two-hot encoding of `x` `[...]` over sorted `bins` `[n]`: weight on the two nearest bins, linear in the
/// distance, summing to 1; values beyond the ends go wholly to the end bin. Returns `[..., n]`.
pub fn twohot(x: &Tensor, bins: &Tensor) -> Tensor {
    let n = bins.size()[0];
    let bins = bins.to_device(x.device());
    let x = x.clamp(bins.double_value(&[0]), bins.double_value(&[n - 1]));
    // Index of the last bin <= x, kept one short of the end so that `above` exists.
    let below = (x.unsqueeze(-1).ge_tensor(&bins)).to_kind(Kind::Int64).sum_dim_intlist(-1, false, Kind::Int64) - 1;
    let below = below.clamp(0, n - 2);
    let above = &below + 1;
    let lo = bins.index_select(0, &below.flatten(0, -1)).view_as(&x);
    let hi = bins.index_select(0, &above.flatten(0, -1)).view_as(&x);
    let w_hi = ((&x - &lo) / (&hi - &lo)).clamp(0.0, 1.0);
    let w_lo = w_hi.ones_like() - &w_hi;
    let mut shape = x.size();
    shape.push(n);
    let out = Tensor::zeros(shape.as_slice(), (Kind::Float, x.device()));
    out.scatter_add(-1, &below.unsqueeze(-1), &w_lo.unsqueeze(-1)).scatter_add(
        -1,
        &above.unsqueeze(-1),
        &w_hi.unsqueeze(-1),
    )
}

/// Negative log-likelihood of `target` under the two-hot categorical with `logits` `[..., n]`, in symlog space.
pub fn twohot_nll(logits: &Tensor, target: &Tensor, bins: &Tensor) -> Tensor {
    let t = twohot(&symlog(target), bins);
    -(t * logits.log_softmax(-1, Kind::Float)).sum_dim_intlist(-1, false, Kind::Float)
}

/// The mean of a two-hot distribution, back in the original space.
pub fn twohot_mean(logits: &Tensor, bins: &Tensor) -> Tensor {
    let probs = logits.softmax(-1, Kind::Float);
    symexp(&(probs * bins.to_device(logits.device())).sum_dim_intlist(-1, false, Kind::Float))
}

/// Mixes `mix` of the uniform into a categorical: `probs = (1 - mix) softmax(logits) + mix / C`. Returns the
/// log of the mixed probs, usable as logits.
pub fn unimix_logits(logits: &Tensor, mix: f64) -> Tensor {
    if mix <= 0.0 {
        return logits.log_softmax(-1, Kind::Float);
    }
    let classes = *logits.size().last().expect("logits have a class axis") as f64;
    let probs = logits.softmax(-1, Kind::Float) * (1.0 - mix) + mix / classes;
    probs.log()
}

/// A one-hot sample of each categorical `[..., C]` with the gradient of its probabilities:
/// `sg(onehot) + probs - sg(probs)`. Forward it is exactly one-hot.
///
/// Drawn by inverting the CDF with one uniform per categorical (the class is the number of cumulative
/// probabilities below it, [`onehot_sample`]): the same distribution as `multinomial`, about ten times faster on a
/// CPU for the 16k categoricals of every imagined step.
pub fn straight_through_sample(logits: &Tensor) -> Tensor {
    let probs = logits.softmax(-1, Kind::Float);
    let classes = *logits.size().last().expect("class axis");
    let uniform = Tensor::rand([probs.numel() as i64 / classes], (Kind::Float, probs.device()));
    let onehot = onehot_sample(&probs.detach(), &uniform);
    if !probs.requires_grad() {
        return onehot; // under no-grad (imagination with REINFORCE) the straight-through term adds exactly zero
    }
    // `probs - sg(probs)` is exactly zero forward, so the sample is exactly one-hot (`onehot + probs - probs` is not:
    // 1 + p - p can round to 0.99999994).
    onehot + (&probs - probs.detach())
}

/// The one-hot mode of each categorical.
pub fn mode_onehot(logits: &Tensor) -> Tensor {
    let classes = *logits.size().last().expect("class axis");
    logits.argmax(-1, false).one_hot(classes).to_kind(Kind::Float)
}

/// KL(p || q) of categoricals given as log-probabilities `[..., latents, C]`, summed over the latents: `[...]`.
pub fn categorical_kl(log_p: &Tensor, log_q: &Tensor) -> Tensor {
    (log_p.exp() * (log_p - log_q)).sum_dim_intlist([-1, -2].as_slice(), false, Kind::Float)
}

/// Free bits per step: `max(free, kl)`, applied to each `[b, t]` KL after the sum over latents
/// (not after a batch mean, nor per latent).
pub fn free_bits(kl: &Tensor, free: f64) -> Tensor {
    kl.clamp_min(free)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Tensor, b: &[f64], tol: f64) {
        let a: Vec<f64> = a.flatten(0, -1).to_kind(Kind::Double).try_into().unwrap();
        assert_eq!(a.len(), b.len(), "{a:?} vs {b:?}");
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < tol, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn symlog_by_hand_and_symexp_inverts_it() {
        let x = Tensor::from_slice(&[-10.0f32, -1.0, 0.0, 1.0, 100.0]);
        // ln 11 = 2.397895, ln 101 = 4.615121
        close(&symlog(&x), &[-2.397895, -std::f64::consts::LN_2, 0.0, std::f64::consts::LN_2, 4.615121], 1e-5);
        close(&symexp(&symlog(&x)), &[-10.0, -1.0, 0.0, 1.0, 100.0], 1e-3);
    }

    #[test]
    fn twohot_splits_weight_between_the_two_nearest_bins() {
        let b = bins(5, -2.0, 2.0); // -2 -1 0 1 2
        close(&twohot(&Tensor::from_slice(&[0.25f32]), &b), &[0.0, 0.0, 0.75, 0.25, 0.0], 1e-6);
        close(&twohot(&Tensor::from_slice(&[-1.0f32]), &b), &[0.0, 1.0, 0.0, 0.0, 0.0], 1e-6);
        close(&twohot(&Tensor::from_slice(&[2.0f32]), &b), &[0.0, 0.0, 0.0, 0.0, 1.0], 1e-6);
        close(&twohot(&Tensor::from_slice(&[7.0f32, -9.0]), &b), &[0., 0., 0., 0., 1., 1., 0., 0., 0., 0.], 1e-6);
    }

    #[test]
    fn twohot_mean_of_a_confident_head_recovers_the_value() {
        let b = bins(255, -20.0, 20.0);
        let target = Tensor::from_slice(&[3.5f32, -0.2]);
        // softmax(log w) = w: a head whose probabilities are the two-hot target has exactly its mean.
        let logits = twohot(&symlog(&target), &b).clamp_min(1e-12).log();
        close(&twohot_mean(&logits, &b), &[3.5, -0.2], 1e-4);
        // The NLL of a uniform head is ln(255) whatever the target.
        let uniform = Tensor::zeros([2, 255], (Kind::Float, tch::Device::Cpu));
        close(&twohot_nll(&uniform, &target, &b), &[(255f64).ln(), (255f64).ln()], 1e-4);
    }

    #[test]
    fn unimix_puts_one_percent_on_the_uniform() {
        // softmax of [0, ln 3] = [0.25, 0.75]; mixed: 0.99 * p + 0.005.
        let logits = Tensor::from_slice(&[0.0f32, 3f32.ln()]);
        close(&unimix_logits(&logits, 0.01).exp(), &[0.2525, 0.7475], 1e-6);
        // A one-hot-confident categorical keeps at least mix / C everywhere.
        let sharp = Tensor::from_slice(&[100.0f32, 0.0, 0.0, 0.0]);
        close(&unimix_logits(&sharp, 0.01).exp(), &[0.9925, 0.0025, 0.0025, 0.0025], 1e-6);
    }

    #[test]
    fn straight_through_is_one_hot_forward_with_the_probs_gradient() {
        let _rng = crate::test_support::hold_rng();
        tch::manual_seed(0);
        let logits = Tensor::from_slice(&[0.3f32, -0.2, 1.0, 0.0, 0.5, 0.1]).view([2, 3]).set_requires_grad(true);
        let sample = straight_through_sample(&logits);
        let rows: Vec<f32> = sample.sum_dim_intlist(-1, false, Kind::Float).try_into().unwrap();
        assert_eq!(rows, vec![1.0, 1.0]);
        let values: Vec<f32> = sample.flatten(0, -1).try_into().unwrap();
        assert!(values.iter().all(|v| *v == 0.0 || *v == 1.0), "{values:?}");
        // d(sum(sample * w))/d logits equals that of sum(softmax(logits) * w).
        let w = Tensor::from_slice(&[1.0f32, 2.0, 3.0, -1.0, 0.5, 4.0]).view([2, 3]);
        let g = Tensor::run_backward(&[(&sample * &w).sum(Kind::Float)], &[&logits], false, false).remove(0);
        let logits2 = logits.detach().set_requires_grad(true);
        let expected = (logits2.softmax(-1, Kind::Float) * &w).sum(Kind::Float);
        let g2 = Tensor::run_backward(&[expected], &[&logits2], false, false).remove(0);
        close(&g, &Vec::<f64>::try_from(g2.flatten(0, -1).to_kind(Kind::Double)).unwrap(), 1e-6);
    }

    #[test]
    fn samples_follow_the_categorical() {
        let _rng = crate::test_support::hold_rng();
        tch::manual_seed(0);
        let probs = Tensor::from_slice(&[0.1f32, 0.2, 0.3, 0.4, 0.0]).view([1, 5]).expand([40_000, 5], true);
        let samples = straight_through_sample(&probs.clamp_min(1e-12).log());
        let frequencies = samples.mean_dim(0, false, Kind::Float);
        close(&frequencies, &[0.1, 0.2, 0.3, 0.4, 0.0], 0.01);
    }

    #[test]
    fn kl_sums_over_latents_and_free_bits_clamp_each_step() {
        // Two latents of two classes: KL([.5,.5] || [.25,.75]) = 0.5 ln 2 + 0.5 ln(2/3) = 0.143841 each.
        let p = Tensor::from_slice(&[0.5f32, 0.5, 0.5, 0.5]).view([1, 2, 2]).log();
        let q = Tensor::from_slice(&[0.25f32, 0.75, 0.25, 0.75]).view([1, 2, 2]).log();
        let kl = categorical_kl(&p, &q);
        close(&kl, &[0.287682], 1e-5);
        // Per step after the sum: 0.2877 < 1 becomes 1; a step at 1.5 stays.
        close(&free_bits(&Tensor::from_slice(&[0.287682f32, 1.5]), 1.0), &[1.0, 1.5], 1e-6);
        // Per latent it would have been max(1, .1438) * 2 = 2: the sum must come first.
        assert!((free_bits(&kl, 1.0).double_value(&[0]) - 1.0).abs() < 1e-6);
    }
}
