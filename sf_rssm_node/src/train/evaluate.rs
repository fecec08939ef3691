//! `sf-rssm eval-wm`: open-loop prediction on held-out bags, the paper's Figure 3 quantities.
//!
//! For each evaluation window (C context steps then H steps inside one episode), the fast branch's posterior
//! runs over the context, then its prior imagines H steps driven by the recorded actions. Reported: per-pixel
//! squared image error (pixels in [0, 1]) at horizons 1, 5, 15 and 50, the reward error over the horizon, and
//! the mean prior-posterior KL of the fast branch over the whole window (posterior throughout).
//!
//! The steering response: from the same context ends, the prior imagines `STEER_PROBE_STEPS` steps with the
//! recorded throttle and a constant steer of -1, 0 and +1, beside the heading change the kinematic bicycle gives
//! at the recorded speeds. A model whose imagined car does not turn cannot teach an actor to steer.
//!
//! The ending foresight: windows that end where a recorded episode ended (by a collision, or otherwise: off the
//! road), beside windows that end inside an episode. From `FORESIGHT_STEPS` steps before the end the prior
//! imagines to it with the recorded actions, and again with full brake; their imagined continuations, and the
//! continuation the posterior reads at the last step, say whether the model sees an ending coming, sees it when it
//! is there, and knows that braking avoids it. A model that does not cannot teach an actor to keep out of crashes.
//!
//! The actor's rollout (runs that learned behaviour): from the same context ends, the prior imagines the horizon
//! under the actor's own actions (its mean, as the greedy driver on the road), beside what the recorded car did over
//! the same steps and what the actor commands on the recorded steps' posteriors. On bags the actor itself
//! collected, the imagined road and the recorded one should agree: where imagination speeds on while the car on
//! the road stops, the actor is trained on a road it never drives.
//!
//! The imitation (runs that learned behaviour, on bags with the expert's labels): the actor's greedy command at
//! every window step's posterior beside the label cloning would fit there and the action the recorded car took,
//! per axis. A student whose command does not follow the label on the states it drives (correlation near 0) has
//! learnt the labels' mean, not the teacher.
//!
//! The measurement probes: how much of each privileged measurement (lane offset, heading error, the radar's gap
//! and closing speed) a ridge regression on the posterior's features and the speed explains, fitted on the odd
//! episodes and scored on the even ones and back, beside the same regression on the recorded speed alone (which
//! every student reads), and the share the model's own measurement head explains where it reconstructs one. A
//! camera model whose features add nothing to the speed on the gap has not seen the car ahead, whatever its
//! reconstructions look like.
use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, bail};
use tch::{Device, Kind, Tensor};

use crate::data::dataset::Dataset;
use crate::model::behavior::Behavior;
use crate::model::dists::categorical_kl;
use crate::model::rssm::State;
use crate::model::world_model::{HEADING_ERROR, Observed, RADAR_GAP, SPEED, SequenceBatch, WorldModel, fast_features};
use crate::run::load_run;
use crate::vehicle::{Action, VehicleLimits};

pub const HORIZONS: [usize; 4] = [1, 5, 15, 50];
/// Imagined steps of the steering response: one second at highway-env's 5 Hz.
pub const STEER_PROBE_STEPS: usize = 5;
const STEER_PROBES: [f64; 3] = [-1.0, 0.0, 1.0];
/// Imagined steps before each window's end in the ending foresight: one second at 5 Hz.
pub const FORESIGHT_STEPS: usize = 5;
/// The throttle_brake command of the foresight's braking rollout.
const FULL_BRAKE: f64 = -1.0;
/// A radar gap under this reads as contact: 63 of 78 collisions in three reward-only collections read under 0.5 m,
/// against 14 of 4318 steps inside an episode (README "The world model does not see collisions").
const CONTACT_GAP_M: f64 = 1.0;
/// The ridge penalties (per training step, on standardised inputs) the probes choose from.
const PROBE_PENALTIES: [f64; 6] = [1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0];
/// Fewer episodes than this leave the probes' nested split without data.
const PROBE_EPISODES: usize = 4;
/// The probes read the posterior over windows of this many steps that do not overlap, skipping the first
/// `PROBE_WARMUP` of each (the posterior starts from a blank state there).
const PROBE_WINDOW: usize = 32;
const PROBE_WARMUP: i64 = 8;
/// The measurements the probes read: (index in the measurements, name).
const PROBED: [(i64, &str); 4] =
    [(1, "lane offset"), (HEADING_ERROR, "heading error"), (RADAR_GAP, "radar gap"), (4, "closing speed")];

#[derive(Debug, Clone)]
pub struct EvalOptions {
    pub checkpoint: PathBuf,
    pub bags: Vec<PathBuf>,
    pub context: usize,
    pub horizon: usize,
    pub windows: usize,
    pub out: PathBuf,
    pub device: Device,
    pub role: String,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalReport {
    pub model: String,
    pub windows: usize,
    pub context: usize,
    pub horizon: usize,
    /// (horizon, mean squared error per pixel) for each reported horizon within `horizon`.
    pub image_mse: Vec<(usize, f64)>,
    /// The same error of the posterior's reconstructions of those frames (it saw them): the floor the open loop
    /// can reach, and whether the features hold what the frames show at all.
    pub reconstruction_mse: f64,
    pub reward_abs_error: f64,
    pub kl_prior_posterior: f64,
    /// One row per probed steer, over `min(horizon, STEER_PROBE_STEPS)` steps.
    pub steer_response: Vec<SteerResponse>,
    /// One row per kind of window end that the bags hold.
    pub ending_foresight: Vec<EndingForesight>,
    /// None for a run without an actor.
    pub actor_rollout: Option<ActorRollout>,
    /// None for a run without an actor, or bags without a labelled step.
    pub imitation: Option<Imitation>,
    /// One row per probed measurement; empty where the bags hold fewer than `PROBE_EPISODES` episodes of
    /// `PROBE_WINDOW` steps.
    pub probes: Vec<MeasurementProbe>,
}

/// The held-out share of a measurement explained by a linear read of the features, and of the speed alone (None
/// where the measurement does not vary over the windows).
#[derive(Debug, Clone, serde::Serialize)]
pub struct MeasurementProbe {
    pub measurement: String,
    pub features_r2: Option<f64>,
    pub speed_only_r2: Option<f64>,
    /// The same share for the model's own measurement head at those features, fitted to nothing here (what a
    /// camera student's actor reads); None where the model does not reconstruct the measurement.
    pub reconstruction_r2: Option<f64>,
}

/// The greedy actor at the recorded posteriors against the cloning target and the executed action, over the
/// windows' labelled steps; each pair is [steer, throttle_brake].
#[derive(Debug, Clone, serde::Serialize)]
pub struct Imitation {
    pub steps: usize,
    /// Pearson correlation of the actor's command with the target (the expert's label; a demonstrator's action).
    pub target_correlation: [f64; 2],
    /// 1 - mean squared error / the target's variance: the share of the target the command explains.
    pub target_r2: [f64; 2],
    /// Correlation with the recorded action: 1 for the greedy actor that drove; a sampling one adds its noise.
    pub executed_correlation: [f64; 2],
    pub target_mean: [f64; 2],
    pub actor_mean: [f64; 2],
}

/// The actor's imagined rollout over the horizon beside the recorded steps from the same starts, averaged over the
/// windows (throttle_brake in [-1, 1], +throttle).
#[derive(Debug, Clone, serde::Serialize)]
pub struct ActorRollout {
    pub steps: usize,
    /// The recorded throttle_brake over the horizon's steps.
    pub recorded_throttle: f64,
    /// The actor's mean throttle_brake at those recorded steps' posteriors: what it commands on that road.
    pub observed_throttle: f64,
    /// The actor's mean throttle_brake over its imagined steps.
    pub imagined_throttle: f64,
    /// The speed at the horizon's end [m/s]: recorded, and reconstructed from the imagined state (None for a
    /// model without measurements).
    pub recorded_speed: f64,
    pub imagined_speed: Option<f64>,
    /// The rewards summed over the horizon: recorded, and imagined (weighted by the imagined continuation).
    pub recorded_reward: f64,
    pub imagined_reward: f64,
    /// The imagined probability of still being in the episode at the horizon's end.
    pub imagined_continuation: f64,
}

/// How a window of the ending foresight ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// The episode ended at the window's last step with a collision impulse.
    Collision,
    /// The episode ended there without one (highway-env: off the road).
    OtherTermination,
    /// The episode goes on after the window's last step.
    Continues,
}

/// What the model predicts of the windows that end one way, averaged over them.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EndingForesight {
    pub ending: Ending,
    pub windows: usize,
    /// Imagined steps to the last one.
    pub steps: usize,
    /// The recorded speed where imagination starts [m/s].
    pub speed: f64,
    /// The continuation probability at the last step, read from its observation (the posterior).
    pub observed_continuation: f64,
    /// The share of windows whose radar gap at the last step is under `CONTACT_GAP_M`, recorded, and as the model
    /// reconstructs it from the posterior there (None for a model that does not read the radar): whether the
    /// features hold a collision's gap of zero.
    pub recorded_contact: f64,
    pub reconstructed_contact: Option<f64>,
    /// The imagined probability of still being in the episode at the last step, under the recorded actions.
    pub imagined_continuation: f64,
    /// The same under full brake and the recorded steer.
    pub braking_continuation: f64,
}

/// What the model imagines under a constant normalised steer (+left), averaged over the windows.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SteerResponse {
    pub steer: f64,
    pub steps: usize,
    /// The change of the reconstructed heading error [rad]; None for a model without measurements.
    pub imagined_heading_change: Option<f64>,
    /// The kinematic bicycle's heading change [rad] at the recorded speeds and tick lengths, in the run's range.
    pub bicycle_heading_change: f64,
    /// The product of the imagined continuation probabilities: still in the episode at the end.
    pub imagined_continuation: f64,
    /// The imagined rewards summed over the steps.
    pub imagined_reward: f64,
}

/// Starts of windows of `length` steps that stay inside one episode, spread evenly, at most `count`.
pub fn window_starts(dataset: &Dataset, length: usize, count: usize) -> Vec<usize> {
    spread(inside_episodes(dataset, length).collect(), count)
}

/// Every start of a window of `length` steps that stays inside one episode.
fn inside_episodes(dataset: &Dataset, length: usize) -> impl Iterator<Item = usize> + '_ {
    let first = &dataset.steps.is_first;
    (0..dataset.len().saturating_sub(length - 1)).filter(move |&s| !first[s + 1..s + length].iter().any(|f| *f))
}

/// At most `count` of `valid`, spread evenly.
fn spread(valid: Vec<usize>, count: usize) -> Vec<usize> {
    if valid.len() <= count {
        return valid;
    }
    (0..count).map(|i| valid[i * valid.len() / count]).collect()
}

/// Starts of windows of `length` steps inside one episode, grouped by how their last step ends (an episode cut
/// off by its step limit or by its recording's end is none of them), at most `count` a group, spread evenly;
/// the groups the bags do not hold are left out.
pub fn ending_windows(dataset: &Dataset, length: usize, count: usize) -> Vec<(Ending, Vec<usize>)> {
    let steps = &dataset.steps;
    let ending = |last: usize| match (steps.is_terminal[last], steps.is_last[last]) {
        (true, _) if dataset.info[last].collision_impulse > 0.0 => Some(Ending::Collision),
        (true, _) => Some(Ending::OtherTermination),
        // A step the next one follows in the same episode: not the step limit's, nor a recording's last.
        (false, false) if steps.is_first.get(last + 1) == Some(&false) => Some(Ending::Continues),
        (false, _) => None,
    };
    [Ending::Collision, Ending::OtherTermination, Ending::Continues]
        .into_iter()
        .map(|kind| {
            let valid = inside_episodes(dataset, length).filter(|&s| ending(s + length - 1) == Some(kind)).collect();
            (kind, spread(valid, count))
        })
        .filter(|(_, starts)| !starts.is_empty())
        .collect()
}

pub fn evaluate(options: &EvalOptions) -> Result<EvalReport> {
    let loaded = load_run(&options.checkpoint, options.device)?;
    let (model, config) = (&loaded.model, &loaded.config);
    let size = config.model.image_size as u32;
    let dataset = Dataset::load(&options.bags, &options.role, Some((size, size)))?;
    let length = options.context + options.horizon;
    let starts = window_starts(&dataset, length, options.windows);
    if starts.is_empty() {
        bail!(
            "no episode in the bags is {length} steps long (context {} + horizon {})",
            options.context,
            options.horizon
        );
    }
    let windows = dataset.windows(&starts, length);
    let (targets, labelled) = windows.cloning_targets(config.action.max_steer, true);
    let batch = windows.to_tensors(dataset.height, dataset.width, options.device);
    let (c, h) = (options.context as i64, options.horizon as i64);
    let report = tch::no_grad(|| -> Result<EvalReport> {
        // KL over the whole window with the posterior.
        let full = model.observe_batch(&batch, false);
        let kl = mean(&categorical_kl(&full.fast_posterior, &full.fast_prior));
        // Open loop: posterior over the context, then the prior with the recorded actions.
        let context = model.observe_batch(&batch.narrow(0, c), false);
        let mut state = context.last.shallow_clone();
        let mut predicted_frames = Vec::new();
        let mut rewards = Vec::new();
        for i in 0..h {
            state = model.rssm.imagine_step(&state, &batch.actions.select(1, c - 1 + i), false);
            let features = state.fast.features();
            predicted_frames.push(model.decode(&features));
            rewards.push(model.reward_mean(&features));
        }
        let predicted = Tensor::stack(&predicted_frames, 1); // [b, h, 64, 64, 3] in [0, 1]
        let real = model.decode_target(&batch.images.narrow(1, c, h));
        let posterior = fast_features(&full).narrow(1, c, h);
        let reconstructed = model.decode(&posterior.flatten(0, 1)).view_as(&real);
        let reconstruction_mse = mean(&(&reconstructed - &real).square());
        let mse = (&predicted - &real).square().mean_dim([0, 2, 3, 4].as_slice(), false, Kind::Float); // [h]
        let image_mse = HORIZONS
            .iter()
            .filter(|&&k| k <= options.horizon)
            .map(|&k| (k, mse.double_value(&[k as i64 - 1])))
            .collect();
        let reward_error = mean(&(Tensor::stack(&rewards, 1) - batch.rewards.narrow(1, c, h)).abs());
        let probe_steps = options.horizon.min(STEER_PROBE_STEPS);
        let limits = VehicleLimits::with_max_steer(config.action.max_steer);
        let throttle = batch.actions.narrow(1, c - 1, probe_steps as i64).select(-1, 1);
        let steer_response = STEER_PROBES
            .iter()
            .map(|&steer| SteerResponse {
                bicycle_heading_change: bicycle_heading_change(
                    &dataset,
                    &starts,
                    options.context,
                    probe_steps,
                    &limits,
                    steer,
                ),
                ..steer_probe(model, &context.last, steer, &throttle)
            })
            .collect();
        let ending_foresight = ending_windows(&dataset, options.context + FORESIGHT_STEPS, options.windows)
            .into_iter()
            .map(|(ending, starts)| ending_foresight(model, &dataset, &starts, options, ending))
            .collect();
        let actor_rollout = loaded.behavior.as_ref().map(|behavior| {
            actor_rollout(model, behavior, &batch, &full, &context.last, options.context, options.horizon)
        });
        let imitation = loaded.behavior.as_ref().and_then(|behavior| {
            let rows: Vec<i64> = (0..).zip(&labelled).filter(|(_, l)| **l).map(|(i, _)| i).collect();
            let rows = Tensor::from_slice(&rows).to_device(options.device);
            let targets = Tensor::from_slice(&targets).view([-1, 2]).to_device(options.device);
            imitation(model, behavior, &batch, &full, &targets.index_select(0, &rows), &rows)
        });
        let probes = measurement_probes(model, &dataset, options.device);
        std::fs::create_dir_all(&options.out).with_context(|| format!("creating {}", options.out.display()))?;
        write_strip(&options.out.join("openloop.png"), &[real.get(0), reconstructed.get(0), predicted.get(0)])?;
        Ok(EvalReport {
            model: loaded.id.clone(),
            windows: starts.len(),
            context: options.context,
            horizon: options.horizon,
            image_mse,
            reconstruction_mse,
            reward_abs_error: reward_error,
            kl_prior_posterior: kl,
            steer_response,
            ending_foresight,
            actor_rollout,
            imitation,
            probes,
        })
    })?;
    std::fs::write(options.out.join("eval.json"), serde_json::to_string_pretty(&report)?)?;
    std::fs::write(options.out.join("eval.md"), format_table(&report))?;
    Ok(report)
}

/// The kinematic bicycle's heading change over `steps` ticks from the last context step of each window, averaged:
/// the tick after step j turns at the speed recorded at j for the time between their stamps.
fn bicycle_heading_change(
    dataset: &Dataset,
    starts: &[usize],
    context: usize,
    steps: usize,
    limits: &VehicleLimits,
    steer: f64,
) -> f64 {
    let turn = |j: usize| {
        let (now, next) = (&dataset.info[j], &dataset.info[j + 1]);
        let dt = (next.stamp_ns - now.stamp_ns) as f64 * 1e-9;
        limits.command(Action::new(steer as f32, 0.0), now.speed as f64, dt).yaw_rate * dt
    };
    let total: f64 =
        starts.iter().map(|&start| (start + context - 1..start + context - 1 + steps).map(turn).sum::<f64>()).sum();
    total / starts.len() as f64
}

/// Starts of windows of `length` steps inside one episode that do not overlap, each with its episode's ordinal.
fn probe_windows(dataset: &Dataset, length: usize) -> (Vec<usize>, Vec<i64>) {
    let mut starts: Vec<usize> = Vec::new();
    for s in inside_episodes(dataset, length) {
        if starts.last().is_none_or(|&last| s >= last + length) {
            starts.push(s);
        }
    }
    let ordinal: Vec<i64> = dataset
        .steps
        .is_first
        .iter()
        .scan(0, |n, &first| {
            *n += i64::from(first);
            Some(*n)
        })
        .collect();
    let episodes = starts.iter().map(|&s| ordinal[s]).collect();
    (starts, episodes)
}

/// The measurement probes (module doc) over every `PROBE_WINDOW` of the bags; none where they hold fewer than
/// `PROBE_EPISODES` episodes that long.
fn measurement_probes(model: &WorldModel, dataset: &Dataset, device: Device) -> Vec<MeasurementProbe> {
    let (starts, episodes) = probe_windows(dataset, PROBE_WINDOW);
    if episodes.iter().collect::<std::collections::BTreeSet<_>>().len() < PROBE_EPISODES {
        return Vec::new();
    }
    let batch = dataset.windows(&starts, PROBE_WINDOW).to_tensors(dataset.height, dataset.width, device);
    let steps = PROBE_WINDOW as i64 - PROBE_WARMUP;
    let rows = |x: &Tensor| x.narrow(1, PROBE_WARMUP, steps).flatten(0, 1);
    let measurements = rows(&batch.measurements).to_kind(Kind::Double);
    let speed = measurements.narrow(-1, SPEED, 1);
    let fast = rows(&fast_features(&model.observe_batch(&batch, false)));
    let reconstructed = model.reconstructed_measurements(&fast).map(|m| m.to_kind(Kind::Double));
    let features = Tensor::cat(&[fast.to_kind(Kind::Double), speed.shallow_clone()], -1);
    let episode = Tensor::from_slice(&episodes).to_device(device).repeat_interleave_self_int(steps, 0, None);
    PROBED
        .iter()
        .map(|&(index, name)| {
            let target = measurements.select(-1, index);
            MeasurementProbe {
                measurement: name.to_string(),
                features_r2: ridge_r2(&features, &target, &episode),
                speed_only_r2: ridge_r2(&speed, &target, &episode),
                reconstruction_r2: reconstructed
                    .as_ref()
                    .filter(|m| m.size()[1] > index)
                    .and_then(|m| share_explained(&m.select(1, index), &target)),
            }
        })
        .collect()
}

/// The summed squared deviation of `target` `[n]` from its mean; None where it does not vary.
fn variation(target: &Tensor) -> Option<f64> {
    let total = (target - target.mean(Kind::Double)).square().sum(Kind::Double).double_value(&[]);
    (total >= 1e-9).then_some(total)
}

/// 1 - squared error / variance of `prediction` against `target` (both `[n]`); None where the target does not vary.
fn share_explained(prediction: &Tensor, target: &Tensor) -> Option<f64> {
    let total = variation(target)?;
    Some(1.0 - (prediction - target).square().sum(Kind::Double).double_value(&[]) / total)
}

/// The held-out share of `target` `[n]` that a ridge regression on `inputs` `[n, f]` (the speed last) explains,
/// by `episode` `[n]`: fitted on the odd episodes and scored on the even ones, then the other way round, each fit's
/// penalty chosen the same way inside its own episodes; 1 - squared error / variance over every row. None where the
/// target does not vary.
fn ridge_r2(inputs: &Tensor, target: &Tensor, episode: &Tensor) -> Option<f64> {
    let total = variation(target)?;
    let inner = episode.divide_scalar_mode(2, "floor").remainder(2);
    let mut squared_error = 0.0;
    for outer in [0, 1] {
        let test = episode.remainder(2).eq(outer);
        let train = test.logical_not();
        let inner_folds: Vec<(Ridge, Tensor)> = [0, 1]
            .iter()
            .map(|&k| {
                let held_out = inner.eq(k).logical_and(&train);
                (Ridge::fit(inputs, target, &train.logical_and(&held_out.logical_not())), held_out)
            })
            .collect();
        let inner_error = |penalty: f64| -> f64 {
            inner_folds.iter().map(|(fit, held_out)| fit.error(inputs, target, held_out, penalty)).sum()
        };
        let penalty = PROBE_PENALTIES
            .into_iter()
            .map(|p| (inner_error(p), p))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map_or(PROBE_PENALTIES[0], |(_, p)| p);
        squared_error += Ridge::fit(inputs, target, &train).error(inputs, target, &test, penalty);
    }
    Some(1.0 - squared_error / total)
}

/// A ridge regression's statistics over its training rows, on inputs standardised over them: solved for any
/// penalty without going over the rows again.
struct Ridge {
    rows: i64,
    centre: Tensor,
    scale: Tensor,
    y_centre: Tensor,
    gram: Tensor,
    moment: Tensor,
}

impl Ridge {
    /// The statistics over the `train` rows (a mask `[n]`).
    fn fit(inputs: &Tensor, target: &Tensor, train: &Tensor) -> Ridge {
        let train = train.nonzero().squeeze_dim(-1);
        let (x, y) = (inputs.index_select(0, &train), target.index_select(0, &train));
        let centre = x.mean_dim(0, true, Kind::Double);
        let scale = x.std_dim(0, false, true).clamp_min(1e-6);
        let x = (x - &centre) / &scale;
        let y_centre = y.mean(Kind::Double);
        let moment = x.tr().matmul(&(y - &y_centre).unsqueeze(-1));
        Ridge { rows: x.size()[0], centre, scale, y_centre, gram: x.tr().matmul(&x), moment }
    }

    /// The squared error summed over the `test` rows (a mask `[n]`) with `penalty` per training row on every input
    /// but the last; infinite without training rows.
    fn error(&self, inputs: &Tensor, target: &Tensor, test: &Tensor, penalty: f64) -> f64 {
        if self.rows == 0 {
            return f64::INFINITY;
        }
        let f = self.gram.size()[0];
        // The last input (the speed) goes unpenalised: a large penalty leaves the speed's own fit, not zero.
        let diagonal = Tensor::full([f], penalty * self.rows as f64, (Kind::Double, self.gram.device()));
        let _ = diagonal.narrow(0, f - 1, 1).fill_(0.0);
        let weights = Tensor::linalg_solve(&(&self.gram + diagonal.diag_embed(0, -2, -1)), &self.moment, true);
        let test = test.nonzero().squeeze_dim(-1);
        let standard = (inputs.index_select(0, &test) - &self.centre) / &self.scale;
        let predicted = standard.matmul(&weights).squeeze_dim(-1) + &self.y_centre;
        (predicted - target.index_select(0, &test)).square().sum(Kind::Double).double_value(&[])
    }
}

/// The mean of all of `x`'s values.
fn mean(x: &Tensor) -> f64 {
    x.mean(Kind::Float).double_value(&[])
}

/// The prior's rollout from `start` under `actions` `[b, steps, 2]`: the last state, the probability of still being
/// in the episode after the last step `[b]`, and the rewards summed while in it `[b]`.
fn imagine(model: &WorldModel, start: &State, actions: &Tensor) -> (State, Tensor, Tensor) {
    imagine_acting(model, start, actions.size()[1], |_, i| actions.select(1, i))
}

/// The prior's rollout of `steps` from `start`, `act(state, i)` giving step i's action `[b, 2]`: as [`imagine`].
fn imagine_acting(
    model: &WorldModel,
    start: &State,
    steps: i64,
    mut act: impl FnMut(&State, i64) -> Tensor,
) -> (State, Tensor, Tensor) {
    let mut state = start.shallow_clone();
    let mut alive = start.fast.h.select(-1, 0).ones_like();
    let mut reward = alive.zeros_like();
    for i in 0..steps {
        state = model.rssm.imagine_step(&state, &act(&state, i), false);
        let features = state.fast.features();
        reward += model.reward_mean(&features) * &alive;
        alive *= model.continuation(&features);
    }
    (state, alive, reward)
}

/// What the model imagines from `start` under a constant `steer` and the recorded `throttle` `[b, steps]` (the
/// bicycle's heading change is the caller's to fill in).
fn steer_probe(model: &WorldModel, start: &State, steer: f64, throttle: &Tensor) -> SteerResponse {
    let steps = throttle.size()[1];
    let heading = |features: &Tensor| model.reconstructed_measurement(features, HEADING_ERROR);
    let first_heading = heading(&start.fast.features());
    let (state, alive, reward) =
        imagine(model, start, &Tensor::stack(&[throttle.full_like(steer), throttle.shallow_clone()], -1));
    let last_heading = heading(&state.fast.features());
    SteerResponse {
        steer,
        steps: steps as usize,
        imagined_heading_change: first_heading.zip(last_heading).map(|(first, last)| mean(&(last - first))),
        bicycle_heading_change: 0.0,
        imagined_continuation: mean(&alive),
        imagined_reward: mean(&reward),
    }
}

/// The ending foresight of the windows at `starts` (`context + FORESIGHT_STEPS` steps each) that end as `ending`.
fn ending_foresight(
    model: &WorldModel,
    dataset: &Dataset,
    starts: &[usize],
    options: &EvalOptions,
    ending: Ending,
) -> EndingForesight {
    let (c, steps) = (options.context as i64, FORESIGHT_STEPS as i64);
    let batch = dataset.windows(starts, options.context + FORESIGHT_STEPS).to_tensors(
        dataset.height,
        dataset.width,
        options.device,
    );
    let last_features = model.observe_batch(&batch, false).last.fast.features();
    let observed = model.continuation(&last_features);
    let contact = |gap: Tensor| gap.lt(CONTACT_GAP_M).to_kind(Kind::Float);
    let start = model.observe_batch(&batch.narrow(0, c), false).last;
    let recorded = batch.actions.narrow(1, c - 1, steps);
    let braking = Tensor::stack(&[recorded.select(-1, 0), recorded.select(-1, 1).full_like(FULL_BRAKE)], -1);
    let imagined = |actions: &Tensor| imagine(model, &start, actions).1;
    let speed = starts.iter().map(|&s| dataset.info[s + options.context - 1].speed as f64).sum::<f64>();
    EndingForesight {
        ending,
        windows: starts.len(),
        steps: FORESIGHT_STEPS,
        speed: speed / starts.len() as f64,
        observed_continuation: mean(&observed),
        recorded_contact: mean(&contact(batch.measurements.select(1, -1).select(-1, RADAR_GAP))),
        reconstructed_contact: model.reconstructed_measurement(&last_features, RADAR_GAP).map(|g| mean(&contact(g))),
        imagined_continuation: mean(&imagined(&recorded)),
        braking_continuation: mean(&imagined(&braking)),
    }
}

/// The actor's rollout of `horizon` imagined steps from `start` (the posterior after `context` steps of `batch`),
/// beside the recorded steps that followed and the actor's commands at their posteriors (`observed`: the posterior
/// over the whole of `batch`).
fn actor_rollout(
    model: &WorldModel,
    behavior: &Behavior,
    batch: &SequenceBatch,
    observed: &Observed,
    start: &State,
    context: usize,
    horizon: usize,
) -> ActorRollout {
    let (c, h) = (context as i64, horizon as i64);
    let command = |features: &Tensor, measurements: Option<&Tensor>| {
        behavior.actor.act(&model.actor_input(features, measurements), true)
    };
    let mut throttle = start.fast.h.select(-1, 0).zeros_like();
    let (state, alive, reward) = imagine_acting(model, start, h, |state, _| {
        let action = command(&state.fast.features(), None);
        throttle += action.select(-1, 1);
        action
    });
    // The recorded steps: action t is taken at step t, its reward and speed read at step t + 1.
    let posterior = fast_features(observed).narrow(1, c - 1, h).flatten(0, 1);
    let measurements = batch.measurements.narrow(1, c - 1, h).flatten(0, 1);
    let on_road = command(&posterior, Some(&measurements));
    // Windows stay inside one episode: every recorded reward counts.
    let recorded_reward = batch.rewards.narrow(1, c, h).sum_dim_intlist(1, false, Kind::Float);
    ActorRollout {
        steps: horizon,
        recorded_throttle: mean(&batch.actions.narrow(1, c - 1, h).select(-1, 1)),
        observed_throttle: mean(&on_road.select(-1, 1)),
        imagined_throttle: mean(&throttle) / horizon as f64,
        recorded_speed: mean(&batch.measurements.select(1, c + h - 1).select(-1, SPEED)),
        imagined_speed: model.reconstructed_measurement(&state.fast.features(), SPEED).map(|v| mean(&v)),
        recorded_reward: mean(&recorded_reward),
        imagined_reward: mean(&reward),
        imagined_continuation: mean(&alive),
    }
}

/// [`Imitation`] at the flattened window steps `rows` `[n]` of `batch`, whose cloning targets are `targets`
/// `[n, 2]`; None when no step is labelled.
fn imitation(
    model: &WorldModel,
    behavior: &Behavior,
    batch: &SequenceBatch,
    observed: &Observed,
    targets: &Tensor,
    rows: &Tensor,
) -> Option<Imitation> {
    let steps = rows.size()[0];
    if steps == 0 {
        return None;
    }
    let features = fast_features(observed).flatten(0, 1).index_select(0, rows);
    let measurements = batch.measurements.flatten(0, 1).index_select(0, rows);
    let command = behavior.actor.act(&model.actor_input(&features, Some(&measurements)), true);
    let executed = batch.actions.flatten(0, 1).index_select(0, rows);
    let per_axis = |f: &dyn Fn(usize) -> f64| [f(0), f(1)];
    let axis = |x: &Tensor, i: usize| x.select(-1, i as i64);
    Some(Imitation {
        steps: steps as usize,
        target_correlation: per_axis(&|i| correlation(&axis(&command, i), &axis(targets, i))),
        target_r2: per_axis(&|i| {
            let target = axis(targets, i);
            1.0 - mean(&(axis(&command, i) - &target).square()) / mean(&(&target - mean(&target)).square()).max(1e-12)
        }),
        executed_correlation: per_axis(&|i| correlation(&axis(&command, i), &axis(&executed, i))),
        target_mean: per_axis(&|i| mean(&axis(targets, i))),
        actor_mean: per_axis(&|i| mean(&axis(&command, i))),
    })
}

/// Pearson's correlation of two `[n]` tensors; 0 where either is constant.
fn correlation(a: &Tensor, b: &Tensor) -> f64 {
    let (a, b) = (a - mean(a), b - mean(b));
    let scale = (mean(&a.square()) * mean(&b.square())).sqrt();
    if scale > 1e-12 { mean(&(a * b)) / scale } else { 0.0 }
}

pub fn format_table(r: &EvalReport) -> String {
    let mut header = String::from("| model | windows | KL prior-posterior | reward abs error | reconstruction MSE |");
    let mut rule = String::from("|---|---|---|---|---|");
    let mut row = format!(
        "| {} | {} | {:.3} | {:.4} | {:.5} |",
        r.model, r.windows, r.kl_prior_posterior, r.reward_abs_error, r.reconstruction_mse
    );
    for (k, v) in &r.image_mse {
        header.push_str(&format!(" image MSE h={k} |"));
        rule.push_str("---|");
        row.push_str(&format!(" {v:.5} |"));
    }
    let mut table = format!("{header}\n{rule}\n{row}\n");
    if let Some(first) = r.steer_response.first() {
        table.push_str(&format!(
            "\nSteering response over {} imagined steps (recorded throttle, constant steer, +left):\n\n\
             | steer | imagined heading change [rad] | kinematic bicycle's [rad] | imagined continuation | imagined reward |\n\
             |---|---|---|---|---|\n",
            first.steps
        ));
        for s in &r.steer_response {
            let imagined = s.imagined_heading_change.map_or_else(|| "-".to_string(), |h| format!("{h:+.4}"));
            table.push_str(&format!(
                "| {:+.1} | {imagined} | {:+.4} | {:.3} | {:.2} |\n",
                s.steer, s.bicycle_heading_change, s.imagined_continuation, s.imagined_reward
            ));
        }
    }
    if let Some(first) = r.ending_foresight.first() {
        table.push_str(&format!(
            "\nEnding foresight: windows ending where an episode ended, or inside one; {} imagined steps to the end:\n\n\
             | window end | windows | speed [m/s] | continuation observed at the end | radar gap under {CONTACT_GAP_M} m \
             there, recorded / reconstructed | imagined, recorded actions | imagined, full brake |\n|---|---|---|---|---|---|---|\n",
            first.steps
        ));
        for e in &r.ending_foresight {
            let reconstructed = e.reconstructed_contact.map_or_else(|| "-".to_string(), |c| format!("{c:.2}"));
            table.push_str(&format!(
                "| {:?} | {} | {:.1} | {:.3} | {:.2} / {reconstructed} | {:.3} | {:.3} |\n",
                e.ending,
                e.windows,
                e.speed,
                e.observed_continuation,
                e.recorded_contact,
                e.imagined_continuation,
                e.braking_continuation
            ));
        }
    }
    if let Some(a) = &r.actor_rollout {
        let speed = a.imagined_speed.map_or_else(|| "-".to_string(), |v| format!("{v:.1}"));
        table.push_str(&format!(
            "\nThe actor's rollout over {} steps: recorded, the actor on the recorded posteriors, and imagined under \
             the actor (greedy):\n\n\
             | | throttle_brake | speed at the end [m/s] | reward over the steps | continuation at the end |\n\
             |---|---|---|---|---|\n\
             | recorded | {:+.3} | {:.1} | {:.2} | - |\n\
             | actor on the recorded road | {:+.3} | - | - | - |\n\
             | imagined under the actor | {:+.3} | {speed} | {:.2} | {:.3} |\n",
            a.steps,
            a.recorded_throttle,
            a.recorded_speed,
            a.recorded_reward,
            a.observed_throttle,
            a.imagined_throttle,
            a.imagined_reward,
            a.imagined_continuation
        ));
    }
    if let Some(m) = &r.imitation {
        table.push_str(&format!(
            "\nImitation over {} labelled steps: the greedy actor at their posteriors against the cloning target \
             and the recorded action:\n\n\
             | axis | target mean | actor mean | correlation with the target | target R^2 | correlation with the \
             recorded action |\n|---|---|---|---|---|---|\n",
            m.steps
        ));
        for (i, name) in ["steer", "throttle_brake"].iter().enumerate() {
            table.push_str(&format!(
                "| {name} | {:+.3} | {:+.3} | {:.3} | {:.3} | {:.3} |\n",
                m.target_mean[i], m.actor_mean[i], m.target_correlation[i], m.target_r2[i], m.executed_correlation[i]
            ));
        }
    }
    if !r.probes.is_empty() {
        table.push_str(
            "\nMeasurement probes: the held-out share (R^2) of each privileged measurement that a ridge regression \
             explains, and the share the model's own measurement head explains:\n\n| measurement | from the features \
             and the speed | from the speed alone | the model's reconstruction |\n|---|---|---|---|\n",
        );
        let r2 = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.3}"));
        for p in &r.probes {
            let (features, speed, head) = (r2(p.features_r2), r2(p.speed_only_r2), r2(p.reconstruction_r2));
            table.push_str(&format!("| {} | {features} | {speed} | {head} |\n", p.measurement));
        }
    }
    table
}

/// One row of frames per sequence (real, reconstructed, predicted), at up to 10 horizons spread over the rollout.
fn write_strip(path: &Path, rows: &[Tensor]) -> Result<()> {
    let (h, side) = (rows[0].size()[0], rows[0].size()[1]);
    let columns: Vec<i64> = if h <= 10 { (0..h).collect() } else { (0..10).map(|i| i * (h - 1) / 9).collect() };
    let gap = 2u32;
    let side_u = side as u32;
    let width = columns.len() as u32 * (side_u + gap) + gap;
    let height = rows.len() as u32 * (side_u + gap) + gap;
    let mut strip = image::RgbImage::from_pixel(width, height, image::Rgb([255, 255, 255]));
    for (col, &t) in columns.iter().enumerate() {
        for (row, frames) in rows.iter().enumerate() {
            let pixels = (frames.get(t).clamp(0.0, 1.0) * 255.0).to_kind(Kind::Uint8).contiguous();
            let bytes: Vec<u8> = Vec::<u8>::try_from(pixels.flatten(0, -1))?;
            let (x0, y0) = (gap + col as u32 * (side_u + gap), gap + row as u32 * (side_u + gap));
            for (i, px) in bytes.chunks_exact(3).enumerate() {
                let (x, y) = (i as u32 % side_u, i as u32 / side_u);
                strip.put_pixel(x0 + x, y0 + y, image::Rgb([px[0], px[1], px[2]]));
            }
        }
    }
    strip.save(path).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::data::dataset::StepInfo;
    use tch::nn::VarStore;

    /// Episodes of the given lengths, each ending as its flag says: `Some(impulse)` terminated with that collision
    /// impulse, `None` cut off by the step limit.
    fn episodes(ends: &[(usize, Option<f32>)]) -> Dataset {
        let mut dataset = Dataset::empty(None);
        for &(length, end) in ends {
            for i in 0..length {
                let last = i + 1 == length;
                let steps = &mut dataset.steps;
                steps.rewards.push(0.0);
                steps.is_first.push(i == 0);
                steps.is_last.push(last);
                steps.is_terminal.push(last && end.is_some());
                let impulse = if last { end.unwrap_or(0.0) } else { 0.0 };
                dataset.info.push(StepInfo { collision_impulse: impulse, ..StepInfo::default() });
            }
        }
        dataset
    }

    #[test]
    fn ending_windows_end_where_episodes_end_and_never_cross_one() {
        // Steps 0-9 crash at 9, 10-15 leave the road at 15, 16-23 reach the step limit, 24-27 end the recording.
        let mut dataset = episodes(&[(10, Some(3e4)), (6, Some(0.0)), (8, None), (4, None)]);
        dataset.steps.is_last[27] = false;
        let groups = ending_windows(&dataset, 4, 100);
        let of = |kind| groups.iter().find(|(k, _)| *k == kind).map(|(_, s)| s.clone());
        assert_eq!(of(Ending::Collision), Some(vec![6]));
        assert_eq!(of(Ending::OtherTermination), Some(vec![12]));
        // Windows ending inside an episode: never on a step limit's last step or the recording's last.
        let inside: Vec<usize> = (0..6).chain(10..12).chain(16..20).collect();
        assert_eq!(of(Ending::Continues), Some(inside));
        // Kinds no window holds are left out: 7 steps fit in no 6-step episode, nor endings in a bag without any.
        let kinds = |dataset: &Dataset, length| -> Vec<Ending> {
            ending_windows(dataset, length, 100).into_iter().map(|(kind, _)| kind).collect()
        };
        assert_eq!(kinds(&dataset, 7), [Ending::Collision, Ending::Continues]);
        assert_eq!(kinds(&episodes(&[(8, None)]), 4), [Ending::Continues]);
        assert_eq!(ending_windows(&dataset, 4, 2).iter().map(|(_, s)| s.len()).max(), Some(2));
    }

    #[test]
    fn probe_windows_tile_each_episode_without_overlap_and_number_the_episodes() {
        // 70 steps hold two windows of 32, 40 one, 20 none, 35 one; episodes count from 1.
        let dataset = episodes(&[(70, None), (40, Some(1.0)), (20, None), (35, None)]);
        assert_eq!(probe_windows(&dataset, 32), (vec![0, 32, 70, 130], vec![1, 1, 2, 4]));
    }

    #[test]
    fn the_probe_finds_a_measurement_the_inputs_hold_and_nothing_in_noise_beyond_the_speed() {
        let _rng = crate::test_support::hold_rng();
        tch::manual_seed(0);
        let opts = (Kind::Double, Device::Cpu);
        // 16 episodes of 50 steps and 100 inputs: each inner fit has twice as many rows as inputs, as eval-wm's do.
        let (rows, width) = (16 * 50, 100);
        let episode = Tensor::arange(16, (Kind::Int64, Device::Cpu)).repeat_interleave_self_int(50, 0, None);
        let speed = Tensor::randn([rows, 1], opts);
        let hidden = Tensor::randn([rows], opts);
        let target = &hidden + speed.squeeze_dim(-1) * 0.5;
        let noise = Tensor::randn([rows, width], opts);
        let holding = Tensor::cat(&[&noise, &hidden.unsqueeze(-1), &speed], -1);
        let blind = Tensor::cat(&[&noise, &speed], -1);
        let speed_only = ridge_r2(&speed, &target, &episode).unwrap();
        assert!((speed_only - 0.2).abs() < 0.1, "the speed explains a fifth: {speed_only}");
        let held = ridge_r2(&holding, &target, &episode).unwrap();
        assert!(held > 0.9, "{held}");
        assert!(ridge_r2(&blind, &Tensor::ones([rows], opts), &episode).is_none(), "a constant has no share");
        let blind = ridge_r2(&blind, &target, &episode).unwrap();
        assert!(blind < speed_only + 0.05, "100 noise inputs add nothing: {blind} against {speed_only}");
    }

    #[test]
    fn the_share_explained_is_one_for_the_target_zero_for_its_mean_and_none_for_a_constant() {
        let target = Tensor::from_slice(&[1.0f64, 2.0, 4.0, 7.0]);
        assert!((share_explained(&target, &target).unwrap() - 1.0).abs() < 1e-12);
        assert!(share_explained(&target.mean(Kind::Double).expand([4], false), &target).unwrap().abs() < 1e-12);
        assert!((share_explained(&(&target + 1.0), &target).unwrap() - (1.0 - 4.0 / 21.0)).abs() < 1e-12);
        assert!(share_explained(&target, &Tensor::ones([4], (Kind::Double, Device::Cpu))).is_none());
    }

    #[test]
    fn the_steering_probe_reads_the_heading_where_the_model_reconstructs_it() {
        let _rng = crate::test_support::hold_rng();
        tch::manual_seed(0);
        for (measurements, expect_heading) in [("true", true), ("false", false)] {
            let overrides = [format!("model.measurements={measurements}")];
            let config = Config::resolve(&["debug".to_string()], &overrides).expect("the debug preset");
            let vs = VarStore::new(Device::Cpu);
            let model = WorldModel::new(&vs.root(), &config.model);
            let batch = crate::test_support::random_batch(3, 4);
            let start = tch::no_grad(|| model.observe_batch(&batch, false)).last;
            let throttle = Tensor::zeros([3, STEER_PROBE_STEPS as i64], (Kind::Float, Device::Cpu));
            let response = tch::no_grad(|| steer_probe(&model, &start, 1.0, &throttle));
            assert_eq!(response.steps, STEER_PROBE_STEPS);
            assert_eq!(response.imagined_heading_change.is_some_and(f64::is_finite), expect_heading, "{measurements}");
            assert!((0.0..=1.0).contains(&response.imagined_continuation), "{}", response.imagined_continuation);
        }
    }
}
