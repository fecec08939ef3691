//! The world model: encoder, dual-branch RSSM, decoder, reward and continue heads, and its loss (Eq. 14).
//!
//! Decisions (README "World model"): the heads read the fast branch's features `[h_fast, z_fast]` only, since
//! control uses only the fast branch. The slow branch gets content from its own reconstruction of the image at
//! its ticks (the same decoder, `loss.slow_image`), and its KL pair (`loss.slow`) at ticks. The cross-timescale
//! loss (Eq. 13) is taken at every step against the held slow state, with the stop-gradient on the slow side
//! (the slow branch gives soft targets): `mean_d (h_fast - sg h_slow)^2 + KL(z_fast || sg z_slow)`; both
//! branches have the same sizes, so no projection is needed.
//!
//! With `model.measurements`, each step's embedding also carries the ego's measurements (speed, lane offset,
//! heading error: odometry and the lane geometry of `/sim/status`, as a car's lane detection would give), symlog
//! squashed through a small MLP, and a head reconstructs them (symlog squared error, `loss.measurements`), as
//! DreamerV3 does for vector observations beside images.
use tch::nn;
use tch::{Kind, Tensor};

use super::dists::{bins, categorical_kl, free_bits, symexp, symlog, twohot_mean, twohot_nll};
use super::nets::{ConvDecoder, ConvEncoder, Mlp, normalised_pixels};
use super::rssm::{Branch, BranchSizes, BranchState, SfRssm, State};
use crate::config::{ActorMeasurements, LossConfig, ModelConfig};
use crate::observation::{EgoOdometry, SimStatus};

/// How many measurements a step carries: speed [m/s], lane offset [m, +left], heading error [rad, +ccw], and the
/// front radar's gap to the leader [m] and closing speed [m/s].
pub const MEASUREMENTS: i64 = 5;
pub type Measurements = [f32; MEASUREMENTS as usize];
/// A step's measurements in the model's order, from the same odometry and status in training and on the road.
/// A status without the radar (bags recorded before it) reads as an empty road ahead.
pub fn measurements_of(odometry: &EgoOdometry, status: &SimStatus) -> Measurements {
    let (gap, closing) = status.radar.unwrap_or((RADAR_RANGE_M, 0.0));
    [odometry.speed as f32, status.lane_offset as f32, status.heading_error as f32, gap as f32, closing as f32]
}

/// The bridge's radar range, reported as the gap when no vehicle is ahead (`RADAR_RANGE_M` in sim_bridge).
pub const RADAR_RANGE_M: f64 = 80.0;

/// The speed's index among the measurements.
pub const SPEED: i64 = 0;
/// The heading error's index among the measurements.
pub const HEADING_ERROR: i64 = 2;
/// The radar gap's index among the measurements.
pub const RADAR_GAP: i64 = 3;

pub struct WorldModel {
    pub config: ModelConfig,
    pub encoder: ConvEncoder,
    /// symlog(measurements) -> embedding part, and features -> symlog(measurements); with `model.measurements`.
    measurement_encoder: Option<Mlp>,
    measurement_decoder: Option<Mlp>,
    pub rssm: SfRssm,
    pub decoder: ConvDecoder,
    pub reward: Mlp,
    pub cont: Mlp,
    bins: Tensor,
}

/// A training batch as tensors, `[b, t, ...]`.
pub struct SequenceBatch {
    /// uint8 `[b, t, h, w, 3]`.
    pub images: Tensor,
    /// The action taken at each step `[b, t, action_dim]`.
    pub actions: Tensor,
    pub rewards: Tensor,
    pub is_first: Tensor,
    pub is_terminal: Tensor,
    /// `[b, t, MEASUREMENTS]` float.
    pub measurements: Tensor,
}

impl SequenceBatch {
    /// Panics, naming the shapes, when the tensors disagree on `[b, t]` or their trailing sizes are wrong: a
    /// caller's bug, caught here rather than deep inside a matmul.
    pub fn assert_shapes(&self) {
        let images = self.images.size();
        let [b, t, _, _, 3] = images[..] else { panic!("images must be [b, t, h, w, 3], got {images:?}") };
        let expected = [
            ("actions", self.actions.size(), vec![b, t, 2]),
            ("rewards", self.rewards.size(), vec![b, t]),
            ("is_first", self.is_first.size(), vec![b, t]),
            ("is_terminal", self.is_terminal.size(), vec![b, t]),
            ("measurements", self.measurements.size(), vec![b, t, MEASUREMENTS]),
        ];
        for (name, got, want) in expected {
            assert_eq!(got, want, "{name} must be {want:?} beside images {images:?}");
        }
    }

    /// Steps `start..start + length` of every sequence.
    pub fn narrow(&self, start: i64, length: i64) -> SequenceBatch {
        let n = |x: &Tensor| x.narrow(1, start, length);
        SequenceBatch {
            images: n(&self.images),
            actions: n(&self.actions),
            rewards: n(&self.rewards),
            is_first: n(&self.is_first),
            is_terminal: n(&self.is_terminal),
            measurements: n(&self.measurements),
        }
    }
}

/// Per-step states and distributions of an observed sequence, stacked on axis 1.
pub struct Observed {
    pub fast_h: Tensor,
    pub fast_z: Tensor,
    pub fast_prior: Tensor,
    pub fast_posterior: Tensor,
    pub slow: Option<SlowObserved>,
    /// The slow branch's action buffer and the steps since the episode start, per step.
    pub recent_actions: Tensor,
    pub counter: Tensor,
    pub last: State,
}

impl Observed {
    /// Every posterior state of the sequence as a batch of `b * t` imagination starts, detached.
    pub fn starts(&self) -> State {
        let flat = |x: &Tensor| x.flatten(0, 1).detach();
        State {
            fast: BranchState { h: flat(&self.fast_h), z: flat(&self.fast_z) },
            slow: self.slow.as_ref().map(|s| BranchState { h: flat(&s.h), z: flat(&s.z) }),
            slow_posterior: self.slow.as_ref().map(|s| flat(&s.held_posterior)),
            recent_actions: flat(&self.recent_actions),
            counter: flat(&self.counter),
        }
    }
}

pub struct SlowObserved {
    pub h: Tensor,
    pub z: Tensor,
    /// The slow prior at each step's h (meaningful where `tick`).
    pub prior: Tensor,
    /// The posterior held since the last tick (at a tick, that tick's): the cross-timescale target.
    pub held_posterior: Tensor,
    pub tick: Tensor,
}

/// The loss, its terms (scalars, detached) for metrics, and the observed sequence (imagination starts there).
pub struct Losses {
    pub total: Tensor,
    pub terms: Vec<(&'static str, Tensor)>,
    pub observed: Observed,
}

impl WorldModel {
    pub fn new(p: &nn::Path, config: &ModelConfig) -> Self {
        let encoder = ConvEncoder::new(p / "encoder", config.depth, config.image_size, config.image_norm);
        let sizes = |action_inputs| BranchSizes {
            deter: config.deter,
            hidden: config.hidden,
            stoch: config.stoch,
            classes: config.classes,
            action_inputs,
            embed: encoder.output_size + if config.measurements { config.hidden } else { 0 },
        };
        let fast = Branch::new(p / "fast", sizes(config.action_dim), config.transition, config.unimix);
        let slow = config.slow.then(|| {
            Branch::new(p / "slow", sizes(config.slow_k * config.action_dim), config.slow_transition, config.unimix)
        });
        let features = config.deter + config.stoch * config.classes;
        let (read, decoded) = (config.measurement_inputs(), config.measurement_outputs());
        let measurement_encoder = config
            .measurements
            .then(|| Mlp::new(p / "measurement_encoder", read, config.hidden, 1, config.hidden, 1.0));
        let measurement_decoder = config
            .measurements
            .then(|| Mlp::new(p / "measurement_decoder", features, config.hidden, config.head_layers, decoded, 1.0));
        WorldModel {
            config: config.clone(),
            measurement_encoder,
            measurement_decoder,
            decoder: ConvDecoder::new(p / "decoder", features, config.depth, config.image_size),
            reward: Mlp::new(p / "reward", features, config.hidden, config.head_layers, config.reward_bins, 0.0),
            cont: Mlp::new(p / "cont", features, config.hidden, config.head_layers, 1, 1.0),
            rssm: SfRssm { fast, slow, k: config.slow_k, action_dim: config.action_dim },
            encoder,
            bins: bins(config.reward_bins, -20.0, 20.0),
        }
    }

    /// The embedding of observations `[n, h, w, 3]` uint8 (and `[n, MEASUREMENTS]` when the model takes them).
    pub fn embed(&self, images: &Tensor, measurements: &Tensor) -> Tensor {
        self.embed_encoded(self.encoder.encode(images), measurements)
    }

    /// The measurements' encoder, with `model.measurements` (the actor then also reads them, as
    /// `model.actor_measurements` says).
    pub fn measurement_encoder(&self) -> Option<&Mlp> {
        self.measurement_encoder.as_ref()
    }

    /// The head whose reconstruction the actor reads on an observed step (the road, a replay step): the
    /// measurement decoder under `actor_measurements: reconstructed`; None where the actor reads the observed
    /// measurements themselves, or the model has none.
    pub fn actor_reconstruction(&self) -> Option<&Mlp> {
        let reconstructed = self.config.actor_measurements == ActorMeasurements::Reconstructed;
        self.measurement_decoder.as_ref().filter(|_| reconstructed)
    }

    /// [`Self::embed`] of images already encoded (`[n, encoder.output_size]`, e.g. by the plain encoder).
    pub fn embed_encoded(&self, pixels: Tensor, measurements: &Tensor) -> Tensor {
        match &self.measurement_encoder {
            Some(mlp) => Tensor::cat(
                &[pixels, self.scaled_measurements(measurements, self.config.measurement_inputs()).apply(mlp)],
                -1,
            ),
            None => pixels,
        }
    }

    /// Runs the posterior over a batch's sequences from the initial state.
    pub fn observe_batch(&self, batch: &SequenceBatch, sample: bool) -> Observed {
        self.observe_pixels(batch, &self.batch_pixels(batch), sample)
    }

    /// The batch's frames `[b t, h, w, 3]` as the encoder reads them and the decoder reconstructs them.
    fn batch_pixels(&self, batch: &SequenceBatch) -> Tensor {
        normalised_pixels(&batch.images.flatten(0, 1), self.config.image_norm)
    }

    /// [`Self::observe_batch`] of the batch's `batch_pixels`, made once where the loss also reconstructs them.
    fn observe_pixels(&self, batch: &SequenceBatch, pixels: &Tensor, sample: bool) -> Observed {
        let (b, t) = (batch.images.size()[0], batch.images.size()[1]);
        let encoded = self.encoder.encode_pixels(pixels);
        let embed = self.embed_encoded(encoded, &batch.measurements.flatten(0, 1)).view([b, t, -1]);
        self.observe_embedded(&embed, &batch.actions, &batch.is_first, None, sample)
    }

    /// Runs the posterior over image sequences from `start` (or the initial state), for a model without
    /// measurements; step t pairs o_t with a_{t-1}.
    pub fn observe(
        &self,
        images: &Tensor,
        actions: &Tensor,
        is_first: &Tensor,
        start: Option<State>,
        sample: bool,
    ) -> Observed {
        assert!(self.measurement_encoder.is_none(), "a model with measurements observes through observe_batch");
        let (shape, action_shape, first_shape) = (images.size(), actions.size(), is_first.size());
        let [b, t, _, _, 3] = shape[..] else { panic!("images must be [b, t, h, w, 3], got {shape:?}") };
        assert!(
            action_shape == [b, t, 2] && first_shape == [b, t],
            "observe wants actions [{b}, {t}, 2] and is_first [{b}, {t}] beside images {shape:?}; got {action_shape:?} \
             and {first_shape:?}"
        );
        let embed = self.encoder.encode(&images.flatten(0, 1)).view([b, t, -1]); // [b, t, e]
        self.observe_embedded(&embed, actions, is_first, start, sample)
    }

    /// Runs the posterior over embedded sequences `[b, t, e]`.
    pub fn observe_embedded(
        &self,
        embed: &Tensor,
        actions: &Tensor,
        is_first: &Tensor,
        start: Option<State>,
        sample: bool,
    ) -> Observed {
        let (b, t) = (embed.size()[0], embed.size()[1]);
        let initial = self.rssm.initial(b);
        let mut state = start.unwrap_or_else(|| self.rssm.initial(b));
        let mut collect: Vec<Vec<Tensor>> = (0..9).map(|_| Vec::new()).collect();
        let zero_action = actions.select(1, 0).zeros_like();
        let evidence = self.rssm.evidence(embed); // every step's in one matmul per branch
        for i in 0..t {
            let prev_action = if i == 0 { zero_action.shallow_clone() } else { actions.select(1, i - 1) };
            let (next, stats) = self.rssm.observe_step(
                &initial,
                &state,
                &prev_action,
                &evidence.step(i),
                &is_first.select(1, i),
                sample,
            );
            collect[0].push(next.fast.h.shallow_clone());
            collect[1].push(next.fast.z.shallow_clone());
            collect[2].push(stats.fast_posterior);
            collect[3].push(next.recent_actions.shallow_clone());
            collect[4].push(next.counter.shallow_clone());
            if let (Some(slow), Some(posterior), Some(tick)) = (&next.slow, stats.slow_posterior, stats.tick) {
                collect[5].push(slow.h.shallow_clone());
                collect[6].push(slow.z.shallow_clone());
                collect[7].push(posterior);
                collect[8].push(tick);
            }
            state = next;
        }
        let stack = |v: &Vec<Tensor>| Tensor::stack(v, 1);
        // The priors depend on h alone: one batched pass over all steps instead of one per step in the loop.
        let prior = |branch: &Branch, h: &Tensor| {
            let logits = branch.prior_logits(&h.flatten(0, 1));
            logits.view([b, t, branch.sizes().stoch, branch.sizes().classes])
        };
        let slow = (!collect[5].is_empty()).then(|| {
            let h = stack(&collect[5]);
            SlowObserved {
                prior: prior(self.rssm.slow.as_ref().expect("slow states from the slow branch"), &h),
                h,
                z: stack(&collect[6]),
                held_posterior: stack(&collect[7]),
                tick: stack(&collect[8]),
            }
        });
        let fast_h = stack(&collect[0]);
        Observed {
            fast_prior: prior(&self.rssm.fast, &fast_h),
            fast_h,
            fast_z: stack(&collect[1]),
            fast_posterior: stack(&collect[2]),
            slow,
            recent_actions: stack(&collect[3]),
            counter: stack(&collect[4]),
            last: state,
        }
    }

    /// What the actor reads at features `[n, feat]`: the features and, with measurements, the measurements as
    /// `model.actor_measurements` says (scaled as the model takes them, detached): the model's reconstruction at
    /// those features, or the `observed` ones `[n, MEASUREMENTS]` where the step was observed (a replay step, the
    /// road; imagination has none and reads the reconstruction).
    pub fn actor_input(&self, features: &Tensor, observed: Option<&Tensor>) -> Tensor {
        let Some(head) = &self.measurement_decoder else { return features.shallow_clone() };
        let measurements = match (self.actor_reconstruction(), observed) {
            (None, Some(m)) => self.scaled_measurements(m, self.config.measurement_inputs()),
            _ => features.apply(head),
        };
        Tensor::cat(&[features.shallow_clone(), measurements.detach()], -1)
    }

    /// `symlog(m / scale)` of the first `count` of the measurements `[..., MEASUREMENTS]`: those this model
    /// reads (`measurement_inputs`: the speed alone, or all), or those it reconstructs (`measurement_outputs`).
    fn scaled_measurements(&self, measurements: &Tensor, count: i64) -> Tensor {
        symlog(&(measurements.narrow(-1, 0, count) / self.measurement_scales(count, measurements.device())))
    }

    /// The scales of the first `count` measurements, `[count]` on `device`.
    fn measurement_scales(&self, count: i64, device: tch::Device) -> Tensor {
        Tensor::from_slice(&self.config.measurement_scales[..count as usize]).to_device(device)
    }

    /// The measurements the model reconstructs at features `[..., feat]`, in their units (m/s, m, rad, ...):
    /// `[..., measurement_outputs]`; None for a model without measurements.
    pub fn reconstructed_measurements(&self, features: &Tensor) -> Option<Tensor> {
        let head = self.measurement_decoder.as_ref()?;
        let decoded = self.config.measurement_outputs();
        Some(symexp(&features.apply(head)) * self.measurement_scales(decoded, features.device()))
    }

    /// Measurement `index` (e.g. `HEADING_ERROR`) as the model reconstructs it at features `[n, feat]`: `[n]`; None
    /// for a model that does not reconstruct it (none, or only the speed).
    pub fn reconstructed_measurement(&self, features: &Tensor, index: i64) -> Option<Tensor> {
        self.reconstructed_measurements(features).filter(|m| m.size()[1] > index).map(|m| m.select(1, index))
    }

    /// Predicted image in [0, 1] units from features `[n, feat]`.
    pub fn decode(&self, features: &Tensor) -> Tensor {
        self.decoder.decode(features)
    }

    /// What `decode` predicts of uint8 frames `[..., h, w, 3]`: the frames as the model normalises them, in the
    /// same [0, 1] units.
    pub fn decode_target(&self, images: &Tensor) -> Tensor {
        normalised_pixels(images, self.config.image_norm) + 0.5
    }

    pub fn reward_mean(&self, features: &Tensor) -> Tensor {
        twohot_mean(&features.apply(&self.reward), &self.bins)
    }

    /// The probability that the episode goes on at features `[..., feat]`: `[...]`.
    pub fn continuation(&self, features: &Tensor) -> Tensor {
        features.apply(&self.cont).squeeze_dim(-1).sigmoid()
    }

    /// Eq. 14: image, reward and continue losses, plus L_fast + L_slow + L_cross in place of DreamerV3's KL.
    pub fn loss(&self, batch: &SequenceBatch, weights: &LossConfig) -> Losses {
        batch.assert_shapes();
        let target = self.batch_pixels(batch); // [b t, h, w, 3]
        let obs = self.observe_pixels(batch, &target, true);
        let fast_features = Tensor::cat(&[&obs.fast_h, &obs.fast_z], -1).flatten(0, 1); // [b t, feat]
        // Squared error summed over the pixels of the given rows (focal with `loss.image_focus`).
        let image_error = |features: &Tensor, target: &Tensor| -> Tensor {
            focal_squared_error(&self.decoder.decode_centered(features), target, weights.image_focus)
        };
        let image = image_error(&fast_features, &target) / fast_features.size()[0] as f64;
        let reward =
            twohot_nll(&fast_features.apply(&self.reward), &batch.rewards.flatten(0, 1), &self.bins).mean(Kind::Float);
        let cont_target = batch.is_terminal.logical_not().to_kind(Kind::Float).flatten(0, 1);
        let cont_logits = fast_features.apply(&self.cont).squeeze_dim(-1);
        let cont =
            cont_logits.binary_cross_entropy_with_logits::<Tensor>(&cont_target, None, None, tch::Reduction::Mean);
        let (dyn_fast, rep_fast) = kl_pair(&obs.fast_posterior, &obs.fast_prior, weights.free_bits);
        let (dyn_fast, rep_fast) = (dyn_fast.mean(Kind::Float), rep_fast.mean(Kind::Float));
        let fast_kl = weights.dynamics * &dyn_fast + weights.rep * &rep_fast;
        let mut total =
            weights.image * &image + weights.reward * &reward + weights.cont * &cont + weights.fast * &fast_kl;
        let mut terms =
            vec![("image", image), ("reward", reward), ("cont", cont), ("dyn_fast", dyn_fast), ("rep_fast", rep_fast)];
        if let Some(head) = &self.measurement_decoder {
            let target = self.scaled_measurements(&batch.measurements.flatten(0, 1), self.config.measurement_outputs());
            let error = (fast_features.apply(head) - target).square();
            let measurements = error.sum_dim_intlist(-1, false, Kind::Float).mean(Kind::Float);
            total += weights.measurements * &measurements;
            terms.push(("measurements", measurements));
        }
        terms.push(("h_fast_norm", obs.fast_h.norm_scalaropt_dim(2, [-1].as_slice(), false).mean(Kind::Float)));
        if let Some(slow) = &obs.slow {
            let ticks = slow.tick.to_kind(Kind::Float); // [b, t]
            let tick_count = ticks.sum(Kind::Float).clamp_min(1.0);
            let (dyn_slow, rep_slow) = kl_pair(&slow.held_posterior, &slow.prior, weights.free_bits);
            let dyn_slow = (dyn_slow * &ticks).sum(Kind::Float) / &tick_count;
            let rep_slow = (rep_slow * &ticks).sum(Kind::Float) / &tick_count;
            // Decoded at the ticks only: the other steps would carry zero weight.
            let tick_rows = slow.tick.flatten(0, 1).nonzero().squeeze_dim(-1);
            let slow_features = Tensor::cat(&[&slow.h, &slow.z], -1).flatten(0, 1).index_select(0, &tick_rows);
            let slow_image = image_error(&slow_features, &target.index_select(0, &tick_rows)) / &tick_count;
            let cross = cross_timescale(&obs.fast_h, &slow.h, &obs.fast_posterior, &slow.held_posterior);
            total = total
                + weights.slow * (weights.dynamics * &dyn_slow + weights.rep * &rep_slow)
                + weights.cross * &cross
                + weights.slow_image * &slow_image;
            terms.push(("dyn_slow", dyn_slow));
            terms.push(("rep_slow", rep_slow));
            terms.push(("slow_image", slow_image));
            terms.push(("cross", cross));
            terms.push(("h_slow_norm", slow.h.norm_scalaropt_dim(2, [-1].as_slice(), false).mean(Kind::Float)));
        }
        terms.insert(0, ("loss", total.shallow_clone()));
        Losses { total, terms: terms.into_iter().map(|(n, v)| (n, v.detach())).collect(), observed: obs }
    }
}

/// Squared error of images `[n, h, w, c]` summed over everything, each pixel weighted by `sg(its error)^(focus / 2)`
/// normalised to mean 1 over each image's pixels; `focus` 0 is the plain sum.
pub fn focal_squared_error(predicted: &Tensor, target: &Tensor, focus: f64) -> Tensor {
    let error = (predicted - target).square();
    if focus == 0.0 {
        return error.sum(Kind::Float);
    }
    let pixel = error.sum_dim_intlist(-1, true, Kind::Float).detach(); // [n, h, w, 1]
    let weight = (pixel + 1e-8).pow_tensor_scalar(focus / 2.0);
    let weight = &weight / weight.mean_dim([1i64, 2].as_slice(), true, Kind::Float);
    (error * weight).sum(Kind::Float)
}

/// DreamerV3's KL pair per step `[b, t]`: dyn = max(free, KL[sg(post) || prior]), rep = max(free, KL[post || sg(prior)]).
pub fn kl_pair(posterior: &Tensor, prior: &Tensor, free: f64) -> (Tensor, Tensor) {
    let dynamics = free_bits(&categorical_kl(&posterior.detach(), prior), free);
    let representation = free_bits(&categorical_kl(posterior, &prior.detach()), free);
    (dynamics, representation)
}

/// Eq. 13 with the stop-gradient on the slow side, averaged over steps (and over the deter dimensions).
pub fn cross_timescale(fast_h: &Tensor, slow_h: &Tensor, fast_posterior: &Tensor, slow_posterior: &Tensor) -> Tensor {
    let state = (fast_h - slow_h.detach()).square().mean_dim(-1, false, Kind::Float); // [b, t]
    let latent = categorical_kl(fast_posterior, &slow_posterior.detach()); // [b, t]
    (state + latent).mean(Kind::Float)
}

/// The fast branch's features from an observed sequence, `[b, t, feat]`.
pub fn fast_features(obs: &Observed) -> Tensor {
    Tensor::cat(&[&obs.fast_h, &obs.fast_z], -1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::tests::{GOOD_STATUS, status_array};
    use crate::observation::validate_status;

    #[test]
    fn the_slow_reconstruction_decoded_at_the_ticks_equals_the_masked_mean_over_all_steps() {
        let _rng = crate::test_support::hold_rng();
        let config = crate::config::Config::resolve(&["debug".to_string()], &[]).unwrap();
        tch::manual_seed(0);
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let model = WorldModel::new(&vs.root(), &config.model);
        let (b, t) = (3, 10);
        let cpu = tch::Device::Cpu;
        let is_first = Tensor::zeros([b, t], (Kind::Bool, cpu));
        let _ = is_first.narrow(1, 0, 1).fill_(1);
        let _ = is_first.get(2).get(5).fill_(1); // row 2's ticks fall between the others'
        let batch = SequenceBatch {
            images: Tensor::randint(256, [b, t, 64, 64, 3], (Kind::Uint8, cpu)),
            actions: Tensor::rand([b, t, 2], (Kind::Float, cpu)),
            rewards: Tensor::rand([b, t], (Kind::Float, cpu)),
            is_first,
            is_terminal: Tensor::zeros([b, t], (Kind::Bool, cpu)),
            measurements: Tensor::zeros([b, t, MEASUREMENTS], (Kind::Float, cpu)),
        };
        let losses = tch::no_grad(|| model.loss(&batch, &config.loss));
        let slow = losses.observed.slow.as_ref().unwrap();
        let target = model.decode_target(&batch.images);
        let features = Tensor::cat(&[&slow.h, &slow.z], -1).flatten(0, 1);
        let error = tch::no_grad(|| (model.decode(&features).view_as(&target) - &target).square()).sum_dim_intlist(
            [2, 3, 4].as_slice(),
            false,
            Kind::Float,
        );
        let ticks = slow.tick.to_kind(Kind::Float);
        let expected = ((error * &ticks).sum(Kind::Float) / ticks.sum(Kind::Float)).double_value(&[]);
        let got = losses.terms.iter().find(|(n, _)| *n == "slow_image").unwrap().1.double_value(&[]);
        assert!((got - expected).abs() < 1e-4 * expected.abs(), "{got} vs {expected}");
    }

    #[test]
    fn the_focal_reconstruction_pulls_hardest_on_the_pixels_the_model_misses_and_keeps_a_uniform_error_plain() {
        let cpu = tch::Device::Cpu;
        let target = Tensor::full([2, 4, 4, 3], 0.1, (Kind::Float, cpu));
        let _ = target.get(0).get(1).get(2).fill_(1.0); // one missed pixel in image 0
        let gradient_ratio = |focus: f64| {
            let predicted = Tensor::zeros([2, 4, 4, 3], (Kind::Float, cpu)).set_requires_grad(true);
            focal_squared_error(&predicted, &target, focus).backward();
            let grad = predicted.grad().abs();
            grad.get(0).get(1).get(2).get(0).double_value(&[]) / grad.get(0).get(0).get(0).get(0).double_value(&[])
        };
        // Plain squared error: the gradient follows the error (10x); focal: the error squared again (1000x).
        assert!((gradient_ratio(0.0) - 10.0).abs() < 1e-4);
        assert!((gradient_ratio(2.0) - 1000.0).abs() < 0.1, "{}", gradient_ratio(2.0));
        // Image 1's error is the same everywhere: its weights are all 1.
        let uniform = target.get(1).unsqueeze(0);
        let zeros = uniform.zeros_like();
        let plain = focal_squared_error(&zeros, &uniform, 0.0).double_value(&[]);
        assert!((focal_squared_error(&zeros, &uniform, 2.0).double_value(&[]) - plain).abs() < 1e-6 * plain);
    }

    #[test]
    fn measurements_carry_the_radar_and_read_an_empty_road_without_it() {
        let odometry = EgoOdometry { x: 0.0, y: 0.0, yaw: 0.0, speed: 21.0, yaw_rate: 0.0 };
        let status = validate_status(&status_array(GOOD_STATUS)).unwrap();
        assert_eq!(measurements_of(&odometry, &status), [21.0, -0.25, 0.01, 31.5, -1.25]);
        let before_radar: Vec<_> = GOOD_STATUS.iter().copied().filter(|(k, _)| !k.starts_with("lead_")).collect();
        let status = validate_status(&status_array(&before_radar)).unwrap();
        assert_eq!(measurements_of(&odometry, &status)[3..], [RADAR_RANGE_M as f32, 0.0]);
    }
}
