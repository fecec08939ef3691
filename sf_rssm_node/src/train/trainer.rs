//! `sf-rssm train`: the world-model training loop over sequences sampled from bags.
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand::rngs::StdRng;
use tch::{Device, Tensor, nn::VarStore};

use super::adam::Adam;
use super::bag_watch::BagWatch;
use super::metrics::{self, MetricsLog};
use crate::config::Config;
use crate::data::dataset::Dataset;
use crate::model::behavior::{Behavior, BehaviorState};
use crate::model::precision::{self, Precision};
use crate::model::returns::ReturnNorm;
use crate::model::world_model::{Losses, SequenceBatch, WorldModel, fast_features};
use crate::run::{self, Progress, RunDir};
use crate::threads::ThreadGovernor;

/// Actor, critic and slow critic variables: trained by their own optimisers, never by the world model's.
pub fn is_behavior(name: &str) -> bool {
    name.starts_with("actor.") || name.starts_with("critic.") || name.starts_with("slow_critic.")
}

/// Makes the world model's variables (not) require gradients. Behaviour learning freezes them, so that
/// backpropagation through the imagined dynamics reaches the actions and no world-model parameter.
pub fn set_world_model_trainable(vs: &VarStore, trainable: bool) {
    for (name, var) in vs.variables() {
        if !is_behavior(&name) {
            let _ = var.set_requires_grad(trainable);
        }
    }
}

/// The curves drawn into `losses.png`.
pub const PLOTTED: &[&str] = &[
    "loss",
    "image",
    "measurements",
    "reward",
    "cont",
    "dyn_fast",
    "rep_fast",
    "dyn_slow",
    "cross",
    "slow_image",
    "h_fast_norm",
    "grad_norm",
    "updates_per_s",
    "actor_loss",
    "critic_loss",
    "imagined_return",
    "imagined_value",
    "curiosity",
    "return_scale",
    "actor_entropy",
    "cloning_loss",
    "replay_critic_loss",
];

#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub bags: Vec<PathBuf>,
    pub configs: Vec<String>,
    pub overrides: Vec<String>,
    pub out: PathBuf,
    /// Continue the run in `out` from its last checkpoint.
    pub resume: bool,
    pub device: Device,
    pub role: String,
    pub quiet: bool,
    /// Replayed steps per environment step (DreamerV3's train ratio): when given, train until
    /// `updates x batch x length >= ratio x steps in the bags` instead of `train.steps`, after the
    /// `behavior.start_after` pretraining updates.
    pub train_ratio: Option<f64>,
    /// Intra-op threads; `None` follows the machine's load (`threads`).
    pub threads: Option<usize>,
    /// Keep reading new complete bag files from `bags` as collectors write them, training at the train ratio
    /// (see `train_while`).
    pub follow: bool,
    /// What the update's batched products compute in (`model::precision`); `Auto` is decided for the device.
    pub precision: Precision,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct TrainSummary {
    pub steps: u64,
    pub first_loss: f64,
    pub last_loss: f64,
    pub updates_per_s: f64,
}

/// The models and optimisers of a run, and one update of them all (what `train` repeats and
/// `cargo bench --bench update` times).
pub struct Learner {
    pub vs: VarStore,
    pub model: WorldModel,
    pub behavior: Option<Behavior>,
    adam: Adam,
    actor_adam: Adam,
    critic_adam: Adam,
    pub behavior_state: BehaviorState,
    config: Config,
}

/// What one update measured.
pub struct Update {
    pub loss: f64,
    pub grad_norm: f64,
    /// The world model's loss terms (detached scalars) and the observed sequence.
    pub losses: Losses,
    pub behavior_terms: Vec<(&'static str, f64)>,
}

impl Learner {
    /// Fresh models (seeded by `train.seed`) and optimisers on `device`.
    pub fn new(config: &Config, device: Device) -> Learner {
        tch::manual_seed(config.train.seed as i64);
        let vs = VarStore::new(device);
        let model = WorldModel::new(&vs.root(), &config.model);
        let behavior = config.behavior.enabled.then(|| Behavior::new(&vs.root(), &config.model, &config.behavior));
        let (t, b) = (&config.train, &config.behavior);
        let adam = Adam::over(&vs, |n| !is_behavior(n), t.lr, t.eps, t.clip);
        let actor_adam = Adam::over(&vs, |n| n.starts_with("actor."), b.actor_lr, b.eps, b.clip);
        let critic_adam = Adam::over(&vs, |n| n.starts_with("critic."), b.critic_lr, b.eps, b.clip);
        if behavior.is_some() {
            // The slow critic starts as a copy of the critic.
            Behavior::update_slow_critic(&vs, 1.0);
        }
        let behavior_state = BehaviorState {
            returns: ReturnNorm::new(b.return_decay),
            maxima: Default::default(),
            novelty: Default::default(),
        };
        Learner { vs, model, behavior, adam, actor_adam, critic_adam, behavior_state, config: config.clone() }
    }

    /// One update at `step`: the world model on `tensors`, then (with behaviour learning) the actor and critic
    /// in imagination from its posterior states, and behaviour cloning of `cloning` (`[n, 2]` target actions
    /// and `[n]` which steps have one) when `behavior.bc_weight` is positive. `env_steps` is the replay's size
    /// (curiosity decays with it). Fails on a non-finite world-model loss before any weight changes.
    pub fn update(
        &mut self,
        tensors: &SequenceBatch,
        cloning: Option<(Tensor, Tensor)>,
        env_steps: f64,
        step: u64,
    ) -> Result<Update> {
        let config = &self.config;
        let b = &config.behavior;
        let losses = self.model.loss(tensors, &config.loss);
        // Cloning behind a live world model: the labels' gradient reaches the encoder and the RSSM (loss.cloning).
        let end_to_end = match (&self.behavior, &cloning) {
            (Some(behavior), Some((targets, labelled))) if config.loss.cloning > 0.0 && b.bc_weight > 0.0 => {
                let (features, measurements) = cloning_inputs(&losses, tensors);
                Some(behavior.cloning_loss(&self.model, &features, &measurements, targets, labelled))
            }
            _ => None,
        };
        let total = match &end_to_end {
            Some(cloning) => &losses.total + cloning * config.loss.cloning,
            None => losses.total.shallow_clone(),
        };
        let loss = total.double_value(&[]);
        if !loss.is_finite() {
            bail!("the loss became {loss} at step {step}");
        }
        let grad_norm = self.adam.step(&total);
        self.behavior_state.observe(&losses.observed);
        let mut behavior_terms = Vec::new();
        if let Some(behavior) = &self.behavior {
            // Imagination starts after `start_after` pretraining updates, the actor's part of it `critic_warmup`
            // updates later; cloning the demonstrations in replay needs no trained dynamics, so it runs from the
            // first update.
            let imagine = step >= b.start_after;
            set_world_model_trainable(&self.vs, false);
            let mut actor_loss = None;
            let mut critic_loss = None;
            if imagine {
                let starts = losses.observed.starts();
                let state = &mut self.behavior_state;
                let bl = behavior.losses(&self.model, starts, tensors, b, &config.curiosity, state, env_steps);
                critic_loss = Some(bl.critic);
                actor_loss = (step >= b.start_after + b.critic_warmup).then_some(bl.actor);
                behavior_terms = bl.terms;
            }
            if let (Some((targets, labelled)), true) = (cloning, b.bc_weight > 0.0) {
                let (features, measurements) = cloning_inputs(&losses, tensors);
                let cloning =
                    behavior.cloning_loss(&self.model, &features.detach(), &measurements, &targets, &labelled)
                        * b.bc_weight;
                behavior_terms.push(("cloning_loss", cloning.double_value(&[]) / b.bc_weight));
                actor_loss = Some(match actor_loss {
                    Some(imagined) => imagined + cloning,
                    None => cloning,
                });
            }
            // The actor steps first: backpropagating through the imagined dynamics reads the critic's values, whose
            // weights the critic's in-place step would change under the actor's graph. The critic's loss is on
            // detached features and returns, so the actor's step leaves it intact.
            if let Some(loss) = actor_loss {
                self.actor_adam.step(&loss);
            }
            if let Some(loss) = critic_loss {
                self.critic_adam.step(&loss);
            }
            set_world_model_trainable(&self.vs, true);
            if imagine {
                Behavior::update_slow_critic(&self.vs, b.slow_critic_rate);
            }
        }
        Ok(Update { loss, grad_norm, losses, behavior_terms })
    }
}

/// What cloning reads of an update: the posterior fast features of every replayed step `[n, feat]` (live: detach
/// them to leave the world model alone) and its observed measurements `[n, MEASUREMENTS]`.
fn cloning_inputs(losses: &Losses, tensors: &SequenceBatch) -> (Tensor, Tensor) {
    (fast_features(&losses.observed).flatten(0, 1), tensors.measurements.flatten(0, 1))
}

/// How long a following learner waits when it is ahead of the data, and how often it saves while it trains (the
/// collectors' nodes drive the latest save).
const FOLLOW_WAIT: Duration = Duration::from_millis(200);
const FOLLOW_SAVE: Duration = Duration::from_secs(10);

/// The updates the data allows: `train.steps`, or with a train ratio `behavior.start_after` pretraining updates
/// plus enough that `updates x batch x length >= ratio x steps`.
fn updates_for(config: &Config, train_ratio: Option<f64>, steps: usize) -> u64 {
    match train_ratio {
        Some(ratio) => {
            let replayed_per_update = (config.train.batch * config.train.length) as f64;
            let pretraining = if config.behavior.enabled { config.behavior.start_after } else { 0 };
            pretraining + (ratio * steps as f64 / replayed_per_update).ceil() as u64
        }
        None => config.train.steps,
    }
}

/// Writes the run's latest state (and a numbered snapshot with `snapshot`) and redraws its loss plot.
fn save_checkpoint(
    run: &RunDir,
    learner: &Learner,
    config: &Config,
    bags: &[PathBuf],
    env_steps: usize,
    step: u64,
    snapshot: bool,
) -> Result<()> {
    let progress = Progress {
        step,
        bags: bags.iter().map(|b| b.display().to_string()).collect(),
        behavior: learner.behavior.is_some().then_some(learner.behavior_state),
        env_steps: env_steps as u64,
    };
    let optimizers: [(&str, &dyn run::OptimizerState); 3] =
        [("world_model", &learner.adam), ("actor", &learner.actor_adam), ("critic", &learner.critic_adam)];
    run::save(run, &learner.vs, &optimizers, config, &progress, snapshot)?;
    metrics::plot(&run.metrics(), &run.plot(), PLOTTED)
}

/// The config a run trains with and the update it starts at: the saved config (with `--set` overrides) and the
/// saved progress of a resumed run, after finishing an interrupted save; the presets' config at 0 for a new one.
fn open_run(options: &TrainOptions, run: &RunDir) -> Result<(Config, u64)> {
    if options.resume {
        let (finished, dropped) = run::recover(run).with_context(|| format!("resuming {}", run.0.display()))?;
        if finished + dropped > 0 {
            eprintln!(
                "[sf-rssm train] {}: the last save was interrupted: {finished} files of its committed checkpoint \
                 moved into place, {dropped} of an uncommitted one removed",
                run.0.display()
            );
        }
        let mut config =
            Config::from_yaml_file(&run.config()).with_context(|| format!("resuming {}", run.0.display()))?;
        if !options.configs.is_empty() {
            bail!("--resume continues with the run's saved config; give only --set overrides (e.g. train.steps=2000)");
        }
        config = config.with_overrides(&options.overrides)?;
        Ok((config, run::load_progress(run)?.step))
    } else {
        if run.progress().exists() {
            bail!("{} already holds a run: use --resume to continue it, or another --out", run.0.display());
        }
        Ok((Config::resolve(&options.configs, &options.overrides)?, 0))
    }
}

/// The replay: every step in `options.bags`, or with `options.follow` the complete files there so far and the
/// watch that picks up the next ones.
fn open_replay(options: &TrainOptions, config: &Config) -> Result<(Dataset, Option<BagWatch>)> {
    let image_size = Some((config.model.image_size as u32, config.model.image_size as u32));
    let mut watch = options.follow.then(|| BagWatch::new(&options.bags));
    let dataset = match &mut watch {
        Some(watch) => {
            let mut dataset = Dataset::empty(image_size);
            dataset.add_files(&watch.new_files()?, &options.role)?;
            dataset
        }
        None => Dataset::load(&options.bags, &options.role, image_size)?,
    };
    dataset.check_max_steer(config.action.max_steer)?;
    if watch.is_none() && dataset.len() < config.train.length {
        bail!("the bags hold {} aligned steps, fewer than one sequence of {}", dataset.len(), config.train.length);
    }
    Ok((dataset, watch))
}

impl Learner {
    /// Loads the weights, optimiser states and return statistics of the run saved at update `start_step`.
    fn resume(&mut self, run: &RunDir, start_step: u64) -> Result<()> {
        let Learner { vs, behavior, adam, actor_adam, critic_adam, behavior_state, .. } = self;
        // A world-model-only run resumed with behaviour switched on has no actor or critic yet: they start fresh.
        let fresh = run::load_weights_except(vs, &run.model(), is_behavior)?;
        adam.load(&run.optimizer("world_model"))?;
        if behavior.is_some() && fresh.is_empty() {
            actor_adam.load(&run.optimizer("actor"))?;
            critic_adam.load(&run.optimizer("critic"))?;
        } else if behavior.is_some() {
            eprintln!(
                "[sf-rssm train] {} has no actor or critic yet: behaviour learning starts from scratch",
                run.0.display()
            );
        }
        let progress = run::load_progress(run)?;
        if let Some(state) = progress.behavior {
            *behavior_state = state;
        }
        if adam.step as u64 != start_step {
            bail!("{}: optimizer is at step {}, progress at {start_step}", run.0.display(), adam.step);
        }
        Ok(())
    }
}

fn progress_bar(quiet: bool, total: u64, start_step: u64) -> ProgressBar {
    let bar = if quiet { ProgressBar::hidden() } else { ProgressBar::new(total) };
    bar.set_style(
        ProgressStyle::with_template("train {bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_position(start_step);
    bar
}

pub fn train(options: &TrainOptions, stop: &AtomicBool) -> Result<TrainSummary> {
    train_while(options, stop, &AtomicBool::new(options.follow))
}

/// Updates the run to the train ratio of the data (or `train.steps`). While `following` is set (with
/// `options.follow`), it also picks up the bag files that appear complete in the bag folders and waits for
/// more data when it is ahead of the ratio; once `following` is cleared it catches up with all the data
/// there and returns. This is DreamerV3's loop with the collectors in other processes.
pub fn train_while(options: &TrainOptions, stop: &AtomicBool, following: &AtomicBool) -> Result<TrainSummary> {
    super::allocator::keep_buffers();
    let mut training = Training::open(options)?;
    let mut stopping = stop.load(Ordering::Relaxed);
    while !stopping {
        match training.next_move(following)? {
            Next::Update => {}
            Next::LookAgain => continue,
            Next::Waited => {
                stopping = stop.load(Ordering::Relaxed);
                continue;
            }
            Next::Finish => break,
        }
        training.update()?;
        stopping = training.save_if_due(stop)?;
    }
    training.finish()
}

/// `bf16 (auto)`: what the products compute in and whether the user chose it.
fn describe_precision(asked: Precision, resolved: Precision) -> String {
    let name = if resolved == Precision::Bf16 { "bf16" } else { "fp32" };
    if asked == Precision::Auto { format!("{name} (auto)") } else { name.to_string() }
}

/// What the training loop does next, as `Training::next_move` decides from the data.
enum Next {
    /// Updates on the data there.
    Update,
    /// New bag files came in: looks again before updating.
    LookAgain,
    /// Ahead of the data while collectors still record: waited for more.
    Waited,
    /// The updates the data allows are done.
    Finish,
}

/// A run while `train_while` updates it: the learner, its replay, and what the loop counts between updates.
struct Training<'a> {
    options: &'a TrainOptions,
    run: RunDir,
    config: Config,
    threads: Option<ThreadGovernor>,
    /// `options.precision` decided for the device.
    precision: Precision,
    dataset: Dataset,
    /// With `options.follow`: the bag files still to come.
    watch: Option<BagWatch>,
    learner: Learner,
    log: MetricsLog,
    bar: ProgressBar,
    /// The updates the data allows so far.
    total: u64,
    start_step: u64,
    step: u64,
    first_loss: f64,
    last_loss: f64,
    started: Instant,
    /// The updates since the last logged rate, and since when.
    window_start: Instant,
    window_steps: u64,
    /// What the run on disk holds: its update and the data it has counted.
    saved: (u64, usize),
    last_save: Instant,
}

impl<'a> Training<'a> {
    /// Opens (or resumes) the run in `options.out`, loads its replay and builds its learner.
    fn open(options: &'a TrainOptions) -> Result<Training<'a>> {
        let threads = ThreadGovernor::new(options.threads);
        let run = RunDir(options.out.clone());
        let (config, start_step) = open_run(options, &run)?;
        let (dataset, watch) = open_replay(options, &config)?;
        let mut learner = Learner::new(&config, options.device);
        let precision = options.precision.resolve(options.device);
        if options.resume {
            learner.resume(&run, start_step)?;
        }
        std::fs::create_dir_all(&run.0).with_context(|| format!("creating {}", run.0.display()))?;
        let log = MetricsLog::open(&run.metrics())?;
        let total = updates_for(&config, options.train_ratio, dataset.len());
        let bar = progress_bar(options.quiet, total, start_step);
        eprintln!(
            "[sf-rssm train] {} steps in {} episodes from {} bags; {} parameters; {}; {} products; {} -> {}",
            dataset.len(),
            dataset.stats.episodes,
            dataset.stats.files,
            learner.vs.variables().values().map(|t| t.numel()).sum::<usize>(),
            crate::threads::describe(threads.as_ref()),
            describe_precision(options.precision, precision),
            run.0.display(),
            if options.resume { format!("resuming at step {start_step}") } else { "new run".into() }
        );
        let saved = (start_step, dataset.len());
        Ok(Training {
            options,
            run,
            config,
            threads,
            precision,
            dataset,
            watch,
            learner,
            log,
            bar,
            total,
            start_step,
            step: start_step,
            first_loss: f64::NAN,
            last_loss: f64::NAN,
            started: Instant::now(),
            window_start: Instant::now(),
            window_steps: 0,
            saved,
            last_save: Instant::now(),
        })
    }

    /// Whether to update now. A following learner first takes the bag files that have come (at the scan period,
    /// or at once when it has caught up and `following` is cleared); ahead of the data it saves, so the
    /// collectors drive the latest, and waits; caught up with `following` cleared, it is done.
    fn next_move(&mut self, following: &AtomicBool) -> Result<Next> {
        let Some(watch) = &mut self.watch else {
            return Ok(if self.step >= self.total { Next::Finish } else { Next::Update });
        };
        let caught_up = self.step >= self.total || self.dataset.len() < self.config.train.length;
        let still_following = following.load(Ordering::Relaxed);
        if watch.due() || (caught_up && !still_following) {
            let files = watch.new_files()?;
            if !files.is_empty() {
                self.add_files(&files)?;
                return Ok(Next::LookAgain);
            }
        }
        if !caught_up {
            return Ok(Next::Update);
        }
        if !still_following {
            // The recordings whose last file never came (a collector killed, a recorder cut off) settle now.
            if self.dataset.finish_recordings() > 0 {
                self.total = updates_for(&self.config, self.options.train_ratio, self.dataset.len());
                self.bar.set_length(self.total);
                return Ok(Next::LookAgain);
            }
            return Ok(Next::Finish);
        }
        if self.saved != (self.step, self.dataset.len()) {
            // Ahead of the data: the collectors' nodes reload what is written here.
            self.save(false)?;
        }
        std::thread::sleep(FOLLOW_WAIT);
        Ok(Next::Waited)
    }

    /// Adds a following learner's new bag files to the replay, and the updates they allow to the target.
    fn add_files(&mut self, files: &[PathBuf]) -> Result<()> {
        let dataset = &mut self.dataset;
        dataset.add_files(files, &self.options.role)?;
        dataset.check_max_steer(self.config.action.max_steer)?;
        self.total = updates_for(&self.config, self.options.train_ratio, dataset.len());
        self.bar.set_length(self.total);
        self.bar.suspend(|| {
            eprintln!(
                "[sf-rssm train] {} new bag files: {} steps in {} episodes, training to update {}",
                files.len(),
                dataset.len(),
                dataset.stats.episodes,
                self.total
            )
        });
        Ok(())
    }

    /// One update on a sampled batch, logged every `train.log_every` updates and at the target.
    fn update(&mut self) -> Result<()> {
        let (config, options) = (&self.config, self.options);
        let intra_op_threads = self.threads.as_mut().map(ThreadGovernor::adjust);
        // Every update draws from generators seeded by (seed, step), so a resumed run continues exactly
        // as an uninterrupted one would.
        let step_seed = config.train.seed.wrapping_mul(1_000_003).wrapping_add(self.step);
        tch::manual_seed(step_seed as i64);
        let mut rng = StdRng::seed_from_u64(step_seed);
        let batch =
            self.dataset.sample(config.train.batch, config.train.length, config.train.ending_fraction, &mut rng)?;
        let tensors = batch.to_tensors(self.dataset.height, self.dataset.width, options.device);
        let cloning = (config.behavior.bc_weight > 0.0).then(|| {
            let (targets, labelled) = batch.cloning_targets(config.action.max_steer, config.behavior.dagger);
            let targets = Tensor::from_slice(&targets).view([-1, 2]).to_device(options.device);
            (targets, Tensor::from_slice(&labelled).to_device(options.device))
        });
        let (learner, env_steps, step) = (&mut self.learner, self.dataset.len() as f64, self.step);
        let update = precision::with_precision(self.precision, || learner.update(&tensors, cloning, env_steps, step))
            .with_context(|| format!("the last checkpoint in {} is intact", self.run.0.display()))?;
        self.step += 1;
        self.window_steps += 1;
        if self.first_loss.is_nan() {
            self.first_loss = update.loss;
        }
        self.last_loss = update.loss;
        self.bar.set_position(self.step);
        #[expect(clippy::manual_is_multiple_of, reason = "a zero `train.log_every` panics, as it always has")]
        let log_due = self.step % config.train.log_every == 0 || self.step == self.total;
        if log_due {
            self.log(&update, intra_op_threads)?;
        }
        Ok(())
    }

    /// Writes an update's losses, gradient norm, behaviour terms and the update rate since the last log.
    fn log(&mut self, update: &Update, intra_op_threads: Option<usize>) -> Result<()> {
        let rate = self.window_steps as f64 / self.window_start.elapsed().as_secs_f64();
        let mut values: BTreeMap<String, f64> =
            update.losses.terms.iter().map(|(n, v)| (n.to_string(), v.double_value(&[]))).collect();
        values.insert("grad_norm".into(), update.grad_norm);
        values.extend(update.behavior_terms.iter().map(|(n, v)| (n.to_string(), *v)));
        values.insert("updates_per_s".into(), rate);
        if let Some(n) = intra_op_threads {
            values.insert("threads".into(), n as f64);
        }
        self.log.write(self.step, &values)?;
        self.bar.set_message(format!(
            "loss {:.2} image {:.2} dyn {:.3} | {rate:.2} upd/s",
            update.loss, values["image"], values["dyn_fast"]
        ));
        self.window_start = Instant::now();
        self.window_steps = 0;
        Ok(())
    }

    /// Saves at a checkpoint, at the refresh period of a following learner, and on a stop request; returns
    /// whether the stop was requested.
    fn save_if_due(&mut self, stop: &AtomicBool) -> Result<bool> {
        // A following learner reaches `total` many times; it snapshots on the period only.
        #[expect(clippy::manual_is_multiple_of, reason = "a zero `train.checkpoint_every` panics, as it always has")]
        let at_checkpoint =
            self.step % self.config.train.checkpoint_every == 0 || (self.watch.is_none() && self.step == self.total);
        let refresh = self.watch.is_some() && self.last_save.elapsed() >= FOLLOW_SAVE;
        // A stop request ends the loop: keep what was done, without a numbered snapshot.
        let stopping = stop.load(Ordering::Relaxed);
        if at_checkpoint || refresh || stopping {
            self.save(at_checkpoint)?;
        }
        Ok(stopping)
    }

    fn save(&mut self, snapshot: bool) -> Result<()> {
        let (options, dataset) = (self.options, &self.dataset);
        save_checkpoint(&self.run, &self.learner, &self.config, &options.bags, dataset.len(), self.step, snapshot)?;
        self.saved = (self.step, dataset.len());
        self.last_save = Instant::now();
        Ok(())
    }

    /// Saves what a following learner did since its last save (a snapshot when it updated since), and sums up.
    fn finish(mut self) -> Result<TrainSummary> {
        if self.watch.is_some() && self.saved != (self.step, self.dataset.len()) {
            let snapshot = self.saved.0 != self.step;
            self.save(snapshot)?;
        }
        self.bar.finish_and_clear();
        let done = self.step - self.start_step;
        Ok(TrainSummary {
            steps: self.step,
            first_loss: self.first_loss,
            last_loss: self.last_loss,
            updates_per_s: done as f64 / self.started.elapsed().as_secs_f64().max(1e-9),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The weights whose names `select` accepts, flattened into one vector.
    fn weights(learner: &Learner, select: impl Fn(&str) -> bool) -> Tensor {
        let vars = learner.vs.variables();
        let mut names: Vec<_> = vars.keys().filter(|n| select(n)).collect();
        names.sort();
        Tensor::cat(&names.iter().map(|n| vars[*n].detach().flatten(0, -1)).collect::<Vec<_>>(), 0)
    }

    fn actor_weights(learner: &Learner) -> Tensor {
        weights(learner, |n| n.starts_with("actor."))
    }

    /// `loss.cloning` decides whether the labels reach the world model: one update from the same weights and draws
    /// with two different sets of labels leaves the world model identical at 0 (DreamerV3's detached actor), and
    /// different at 1 (end to end).
    #[test]
    fn the_labels_shape_the_world_model_only_end_to_end() {
        let _rng = crate::test_support::hold_rng();
        let batch = crate::test_support::random_batch(2, 12);
        let labelled = Tensor::ones([24], (tch::Kind::Bool, Device::Cpu));
        let world_after = |cloning: f64, label: f64| {
            let overrides = ["behavior.bc_weight=1".to_string(), format!("loss.cloning={cloning}")];
            let config = Config::resolve(&["debug".to_string()], &overrides).expect("the debug preset");
            let mut learner = Learner::new(&config, Device::Cpu);
            tch::manual_seed(5);
            let targets = Tensor::full([24, 2], label, (tch::Kind::Float, Device::Cpu));
            learner.update(&batch, Some((targets, labelled.shallow_clone())), 100.0, 0).expect("an update");
            weights(&learner, |n| !is_behavior(n))
        };
        let moved =
            |cloning: f64| (world_after(cloning, -0.9) - world_after(cloning, 0.9)).abs().max().double_value(&[]);
        assert_eq!(moved(0.0), 0.0, "detached, the labels leave the world model alone");
        assert!(moved(1.0) > 0.0, "end to end, the labels move the world model");
    }

    /// `behavior.replay_value` has the critic learn the replayed sequences' recorded returns: with the world model
    /// held still (lr 0, so imagination is the same), two batches that differ only in their recorded rewards leave
    /// the critic identical at 0 and different at 0.3.
    #[test]
    fn the_critic_learns_the_recorded_returns_only_with_a_replay_value() {
        let _rng = crate::test_support::hold_rng();
        let batch = crate::test_support::random_batch(2, 12);
        let critic_after = |replay_value: f64, reward_scale: f64| {
            let overrides = ["train.lr=0".to_string(), format!("behavior.replay_value={replay_value}")];
            let config = Config::resolve(&["debug".to_string()], &overrides).expect("the debug preset");
            let mut learner = Learner::new(&config, Device::Cpu);
            let scaled = SequenceBatch { rewards: &batch.rewards * reward_scale, ..batch.narrow(0, 12) };
            learner.update(&scaled, None, 100.0, 0).expect("an update");
            weights(&learner, |n| n.starts_with("critic."))
        };
        let moved = |replay_value: f64| {
            (critic_after(replay_value, 1.0) - critic_after(replay_value, 50.0)).abs().max().double_value(&[])
        };
        assert_eq!(moved(0.0), 0.0, "imagined returns alone: the recorded rewards do not reach the critic");
        assert!(moved(0.3) > 0.0, "with a replay value the recorded rewards train the critic");
    }

    #[test]
    fn the_actor_takes_the_imagined_gradient_only_after_the_critic_has_warmed_up() {
        let _rng = crate::test_support::hold_rng();
        let overrides = ["behavior.start_after=1".to_string(), "behavior.critic_warmup=2".to_string()];
        let config = Config::resolve(&["debug".to_string()], &overrides).expect("the debug preset");
        assert_eq!(config.behavior.bc_weight, 0.0, "imagination is the actor's only teacher");
        let mut learner = Learner::new(&config, Device::Cpu);
        let batch = crate::test_support::random_batch(2, 12);
        let mut critic_trained = false;
        for step in 0..4 {
            let before = actor_weights(&learner);
            let update = learner.update(&batch, None, 100.0, step).expect("an update");
            let moved = (actor_weights(&learner) - before).abs().max().double_value(&[]) > 0.0;
            critic_trained |= update.behavior_terms.iter().any(|(name, _)| *name == "critic_loss");
            // Pretraining (step 0) and the warm-up (steps 1, 2) leave the actor alone; step 3 moves it.
            assert_eq!(moved, step >= 3, "step {step}: the actor moved {moved}");
        }
        assert!(critic_trained, "the critic learned during the warm-up");
    }

    /// Issue 31's check of mixed precision: 100 updates of the debug model (world model and behaviour) on one batch,
    /// from the same weights and draws, in fp32 and in bf16. bf16 really runs (the first losses differ by its
    /// rounding), and both learn the batch to losses within 5% of each other (here 7323 -> 2208 and 2196).
    #[test]
    fn bf16_and_fp32_learn_the_same_batch_to_losses_within_five_percent() {
        let _rng = crate::test_support::hold_rng();
        let config = Config::resolve(&["debug".to_string()], &[]).expect("the debug preset");
        tch::manual_seed(11);
        let batch = crate::test_support::random_batch(2, 12);
        let losses = |chosen: Precision| {
            let mut learner = Learner::new(&config, Device::Cpu);
            precision::with_precision(chosen, || {
                (0..100).map(|step| learner.update(&batch, None, 100.0, step).expect("an update").loss).collect()
            })
        };
        let (fp32, bf16): (Vec<f64>, Vec<f64>) = (losses(Precision::Fp32), losses(Precision::Bf16));
        assert_ne!(fp32[0], bf16[0], "the bf16 products ran");
        assert!((fp32[0] - bf16[0]).abs() < 0.01 * fp32[0], "first losses {} and {}", fp32[0], bf16[0]);
        let tail = |l: &[f64]| l[90..].iter().sum::<f64>() / 10.0;
        let (a, b) = (tail(&fp32), tail(&bf16));
        assert!(a < 0.5 * fp32[0], "fp32 learns the batch: {} -> {a}", fp32[0]);
        assert!((a - b).abs() < 0.05 * a, "the last 10 losses average {a} in fp32 and {b} in bf16");
    }
}
