//! The learned driver: the world model's fast branch and the actor, from a training run.
//!
//! On the control path, per step, in plain Rust at batch one (`model::plain`): encode the camera and the measurements,
//! the fast branch's posterior on its already advanced state, the actor (mean or sample). After the command is out
//! (`after_act`), in libtorch: the slow branch's step at its ticks, the fast branch's deterministic step into the next
//! observation (it needs only the state and the action), the online curiosity (`curiosity.form`: the fast and the slow
//! prior's disagreement at the slow ticks over its training mean, held between ticks; or Eq. 15-16 on the branches'
//! distance), and the decoded one-step prior prediction. `act` hands its half-done step to `after_act` explicitly
//! (`Pending`); a caller that never calls `after_act` gets the slow branch's step done at the start of the next `act`,
//! so the recurrent state advances either way. Every second it looks at the run's progress file; a newer checkpoint is
//! loaded on a background thread and swapped in between steps, starting from the initial state at its first step.
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Result, anyhow};
use rand::SeedableRng;
use rand::rngs::StdRng;
use tch::{Device, Kind, Tensor};

use super::{ActionNoise, Insight, Policy};
use crate::config::CuriosityForm;
use crate::model::dists::mode_onehot;
use crate::model::plain::PlainFastPath;
use crate::model::rssm::{Advanced, SfRssm, State};
use crate::model::world_model::measurements_of;
use crate::observation::{CameraFrame, Step};
use crate::run::{LoadedModel, RunDir, load_run};
use crate::vehicle::Action;

/// Seconds between looks at the run for a newer checkpoint.
const RELOAD_CHECK: Duration = Duration::from_secs(1);

/// What `act` leaves for `after_act`: the step with its fast branch done and its slow branch still to do, and
/// the action `act` took.
struct Pending {
    mid: State,
    /// The observation's embedding: the slow branch's evidence is computed from it off the control path.
    embed: Tensor,
    action: Tensor,
}

pub struct LearnedPolicy {
    run: PathBuf,
    brain: LoadedModel,
    prepared: Prepared,
    greedy: bool,
    /// Exploration noise for recording (`with_action_noise`).
    noise: Option<ActionNoise>,
    /// The state after the last complete step, advanced with the action taken there.
    next: Option<Advanced>,
    /// The control path's samples (latents and actions).
    rng: StdRng,
    pending: Option<Pending>,
    /// The fast and the slow prior's disagreement at the last slow tick (`curiosity.form: prior_kl`).
    disagreement: f64,
    episode_start: bool,
    steps: u64,
    loaded_mtime: Option<SystemTime>,
    last_check: Instant,
    reloading: Option<Receiver<Result<LoadedModel>>>,
}

/// What the control path computes once per loaded model: the first step's advanced state (the initial state and
/// the zero action, as a reset at an episode start gives) and the plain-Rust copy of the encoders, the fast
/// posterior and the actor.
struct Prepared {
    first_step: Advanced,
    path: PlainFastPath,
}

impl Prepared {
    fn of(brain: &LoadedModel) -> Result<Self> {
        let rssm = &brain.model.rssm;
        let first_step = tch::no_grad(|| {
            let zero_action = Tensor::zeros([1, 2], (Kind::Float, Device::Cpu));
            rssm.advance_fast(rssm.initial(1), &zero_action)
        });
        let actor = &brain.behavior.as_ref().ok_or_else(|| anyhow!("the run trained no actor"))?.actor;
        Ok(Prepared { first_step, path: PlainFastPath::of(&brain.model, actor)? })
    }
}

fn progress_mtime(run: &Path) -> Option<SystemTime> {
    std::fs::metadata(RunDir(run.to_path_buf()).progress()).and_then(|m| m.modified()).ok()
}

impl LearnedPolicy {
    pub fn load(run: &Path, greedy: bool) -> Result<Self> {
        // One intra-op thread: a batch of one gains nothing from more, and the simulator needs the other core.
        tch::set_num_threads(1);
        let brain = load_run(run, Device::Cpu)?;
        if brain.behavior.is_none() {
            return Err(anyhow!("{}: this run trained no actor (behavior.enabled was false)", run.display()));
        }
        let mut policy = LearnedPolicy {
            run: run.to_path_buf(),
            prepared: Prepared::of(&brain)?,
            brain,
            greedy,
            noise: None,
            next: None,
            rng: StdRng::from_os_rng(),
            pending: None,
            disagreement: 0.0,
            episode_start: true,
            steps: 0,
            loaded_mtime: progress_mtime(run),
            last_check: Instant::now(),
            reloading: None,
        };
        policy.warm_up();
        Ok(policy)
    }

    /// Records training data (`drive --checkpoint RUN --action-noise SIGMA`): the actor's action gets
    /// [`ActionNoise`] (a level per episode in [0, SIGMA]), and the fast branch advances with the noisy action, the
    /// one executed and recorded. With `--greedy`, DAgger's rounds visit the states of the driver that is evaluated,
    /// explored around it by the noise instead of by the actor's own spread.
    pub fn with_action_noise(mut self, max_level: f64, seed: u64) -> Self {
        self.noise = (max_level > 0.0).then(|| ActionNoise::new(max_level, seed));
        self
    }

    /// Runs one step on a blank frame and forgets it: libtorch's first calls allocate and pick kernels, a cost the
    /// first real step would otherwise pay on the control path (behind a free-running bridge, ticks go by).
    fn warm_up(&mut self) {
        let started = Instant::now();
        let size = self.image_size();
        let blank = Step::blank(size, size);
        self.act(&blank);
        self.after_act();
        (self.next, self.pending, self.episode_start, self.steps, self.disagreement) = (None, None, true, 0, 0.0);
        eprintln!("[sf-rssm] model warmed up in {:.0} ms", started.elapsed().as_secs_f64() * 1e3);
    }

    pub fn image_size(&self) -> u32 {
        self.brain.config.model.image_size as u32
    }

    /// The steering range the run was trained with [rad].
    pub fn max_steer(&self) -> f64 {
        self.brain.config.action.max_steer
    }

    /// Starts a background load when the run has a newer checkpoint; swaps one in when it is ready.
    fn poll_reload(&mut self) {
        if let Some(rx) = &self.reloading {
            match rx.try_recv() {
                Ok(Ok(brain)) => {
                    match Prepared::of(&brain) {
                        Ok(prepared) => {
                            eprintln!("[sf-rssm] switched to model {} (was {})", brain.id, self.brain.id);
                            self.prepared = prepared;
                            self.brain = brain;
                            self.next = None;
                        }
                        Err(e) => {
                            eprintln!("[sf-rssm] keeping model {}: the new one does not fit: {e:#}", self.brain.id)
                        }
                    }
                    self.reloading = None;
                }
                Ok(Err(e)) => {
                    eprintln!("[sf-rssm] keeping model {}: the new checkpoint did not load: {e:#}", self.brain.id);
                    self.reloading = None;
                }
                Err(mpsc::TryRecvError::Empty) => {}
                Err(mpsc::TryRecvError::Disconnected) => self.reloading = None,
            }
            return;
        }
        if self.last_check.elapsed() < RELOAD_CHECK {
            return;
        }
        self.last_check = Instant::now();
        let mtime = progress_mtime(&self.run);
        if mtime.is_some() && mtime != self.loaded_mtime {
            self.loaded_mtime = mtime;
            let (tx, rx) = mpsc::channel();
            let run = self.run.clone();
            std::thread::spawn(move || {
                // Loading must not preempt the simulator when the control thread runs under SCHED_FIFO.
                crate::realtime::leave();
                let _ = tx.send(load_run(&run, Device::Cpu));
            });
            self.reloading = Some(rx);
        }
    }

    /// Completes a pending step: the slow branch's update, then the fast branch's deterministic step into the
    /// next observation with the action taken, which the next `act` starts from. At a slow tick it also takes the
    /// two priors' disagreement. Returns the distance between the branches.
    fn complete(&mut self, pending: &Pending) -> Option<f64> {
        let rssm = &self.brain.model.rssm;
        let (next, _, tick) = tch::no_grad(|| {
            let evidence = rssm.slow.as_ref().map(|branch| branch.evidence(&pending.embed));
            rssm.update_slow(&pending.mid, evidence.as_ref(), true)
        });
        let ticked = tick.is_some_and(|t| t.int64_value(&[0]) != 0);
        if let (true, CuriosityForm::PriorKl, Some(slow)) = (ticked, self.brain.config.curiosity.form, &next.slow)
            && let Some(d) = tch::no_grad(|| rssm.prior_disagreement(&pending.mid.fast.h, &slow.h))
        {
            self.disagreement = d.double_value(&[0]);
        }
        let distance = next.slow.as_ref().map(|s| (&s.h - &next.fast.h).norm().double_value(&[]));
        self.next = Some(tch::no_grad(|| rssm.advance_fast(next, &pending.action)));
        distance
    }
}

impl Policy for LearnedPolicy {
    fn name(&self) -> &str {
        "sf_rssm"
    }

    fn reset(&mut self) {
        self.episode_start = true;
        if let Some(noise) = &mut self.noise {
            noise.reset();
        }
    }

    fn model_id(&self) -> String {
        self.brain.id.clone()
    }

    fn act(&mut self, step: &Step) -> Action {
        let size = self.image_size();
        if step.camera.width != size || step.camera.height != size {
            eprintln!(
                "[sf-rssm] camera is {}x{}, the model wants {size}x{size}: braking",
                step.camera.width, step.camera.height
            );
            return Action::BRAKE;
        }
        if let Some(pending) = self.pending.take() {
            self.complete(&pending);
        }
        let advanced = match self.next.take() {
            Some(next) if !self.episode_start => next,
            _ => self.prepared.first_step.shallow_clone(),
        };
        let h = Vec::<f32>::try_from(advanced.h().flatten(0, -1)).unwrap_or_default();
        let measurements = measurements_of(&step.odometry, &step.status);
        let fast = self.prepared.path.step(&step.camera.rgb, &measurements, &h, self.greedy, &mut self.rng);
        let mut action = Action::new(fast.action[0], fast.action[1]);
        if let Some(noise) = &mut self.noise {
            action = noise.apply(action);
        }
        self.pending = Some(Pending {
            mid: SfRssm::observed_fast(advanced, Tensor::from_slice(&fast.z).view([1, -1])),
            embed: Tensor::from_slice(&fast.embed).view([1, -1]),
            action: Tensor::from_slice(&action.axes()).view([1, 2]),
        });
        self.episode_start = false;
        self.steps += 1;
        action
    }

    fn after_act(&mut self) -> Option<Insight> {
        let pending = self.pending.take()?;
        let distance = self.complete(&pending);
        let insight = tch::no_grad(|| {
            let model = &self.brain.model;
            let config = &self.brain.config.curiosity;
            let curiosity = match (distance, self.brain.progress.behavior, config.form) {
                // Novelty: the disagreement over its training mean, whether or not imagination is rewarded with it.
                (Some(_), Some(state), CuriosityForm::PriorKl) => state.novelty.normalise(self.disagreement),
                (Some(d), Some(state), CuriosityForm::DeterL2) if config.enabled => {
                    let t = (self.brain.progress.env_steps + self.steps) as f64;
                    d * state.maxima.weight(config.scale, config.decay, t)
                }
                _ => 0.0,
            };
            // What the model expected this step to look like before seeing it: the fast prior's mode.
            let prior_z = mode_onehot(&model.rssm.fast.prior_logits(&pending.mid.fast.h)).flatten(1, -1);
            let features = Tensor::cat(&[&pending.mid.fast.h, &prior_z], -1);
            let frame = (model.decode(&features).clamp(0.0, 1.0) * 255.0).to_kind(Kind::Uint8).contiguous();
            let size = self.brain.config.model.image_size as u32;
            let rgb = Vec::<u8>::try_from(frame.flatten(0, -1)).unwrap_or_default();
            Insight {
                curiosity: curiosity as f32,
                branch_distance: distance.unwrap_or(0.0) as f32,
                prediction: Some(CameraFrame { width: size, height: size, rgb }),
            }
        });
        self.poll_reload();
        Some(insight)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::model::behavior::{Behavior, BehaviorState};
    use crate::model::returns::{CuriosityMaxima, NoveltyNorm, ReturnNorm};
    use crate::model::world_model::WorldModel;
    use crate::observation::tests::{GOOD_STATUS, status_array};
    use crate::observation::{EgoOdometry, validate_status};
    use crate::run::{Progress, save};
    use msgs::builtin_interfaces::Time;
    use tch::nn::VarStore;

    /// A run folder holding an untrained debug world model and actor with the given presets on top, and `behavior`
    /// as the saved behaviour state.
    fn run_with(dir: &Path, presets: &[&str], behavior: Option<BehaviorState>, env_steps: u64) -> Config {
        let layers: Vec<String> = ["debug"].iter().chain(presets).map(|s| s.to_string()).collect();
        let config = Config::resolve(&layers, &[]).expect("the presets");
        tch::manual_seed(0);
        let vs = VarStore::new(Device::Cpu);
        let _model = WorldModel::new(&vs.root(), &config.model);
        let _behavior = Behavior::new(&vs.root(), &config.model, &config.behavior);
        let progress = Progress { step: 0, bags: vec![], behavior, env_steps };
        save(&RunDir(dir.to_path_buf()), &vs, &[], &config, &progress, false).expect("saved");
        config
    }

    fn behavior_state(novelty: NoveltyNorm) -> BehaviorState {
        let maxima = CuriosityMaxima { extrinsic: 2.0, intrinsic: 4.0 };
        BehaviorState { returns: ReturnNorm::new(0.99), maxima, novelty }
    }

    /// The curiosity and the branch distance `after_act` gives at steps 0..n, and the raw disagreement behind each.
    fn drive(policy: &mut LearnedPolicy, n: u8) -> Vec<(f32, f32, f64)> {
        (0..n)
            .map(|i| {
                policy.act(&step(i));
                let insight = policy.after_act().expect("a learned policy has insights");
                (insight.curiosity, insight.branch_distance, policy.disagreement)
            })
            .collect()
    }

    #[test]
    fn the_curiosity_is_the_priors_disagreement_over_the_training_mean_the_checkpoint_keeps() {
        let _rng = crate::test_support::hold_rng();
        // The normaliser comes from the trainer's batches and goes into the checkpoint.
        let config = Config::resolve(&["debug".to_string()], &[]).expect("the debug preset");
        assert_eq!(config.curiosity.form, CuriosityForm::PriorKl, "the default form");
        let mut learner = crate::train::trainer::Learner::new(&config, Device::Cpu);
        let batch = crate::test_support::random_batch(2, 12);
        learner.update(&batch, None, 100.0, 0).expect("an update");
        let trained = learner.behavior_state.novelty;
        assert!(trained.count == 1 && trained.mean > 0.0, "the update folded in its batch: {trained:?}");
        let dir = tempfile::tempdir().expect("a temp dir");
        run_with(dir.path(), &[], Some(behavior_state(trained)), 0);
        let loaded = load_run(dir.path(), Device::Cpu).expect("loads").progress.behavior.expect("a behaviour state");
        assert_eq!(loaded.novelty, trained, "saved and loaded");

        // The node publishes the disagreement at the last tick (k = 4) over the saved mean, held between ticks.
        let mut policy = LearnedPolicy::load(dir.path(), true).expect("loads");
        let steps = drive(&mut policy, 9);
        for (i, &(curiosity, _, raw)) in steps.iter().enumerate() {
            assert!(raw > 0.0, "step {i}: an untrained model's priors disagree");
            assert!((f64::from(curiosity) - raw / trained.mean).abs() < 1e-5 * raw / trained.mean, "step {i}");
            let tick = i - i % 4;
            assert_eq!(raw, steps[tick].2, "step {i} holds tick {tick}'s disagreement");
        }
        assert_ne!(steps[0].2, steps[4].2, "each tick takes its own");

        // Another training mean scales it; a run saved before the normaliser existed publishes 0.
        for (novelty, expected) in
            [(NoveltyNorm { mean: 2.0 * trained.mean, count: 7 }, 0.5), (NoveltyNorm::default(), 0.0)]
        {
            let dir = tempfile::tempdir().expect("a temp dir");
            run_with(dir.path(), &[], Some(behavior_state(novelty)), 0);
            let mut policy = LearnedPolicy::load(dir.path(), true).expect("loads");
            for (i, (curiosity, _, raw)) in drive(&mut policy, 5).into_iter().enumerate() {
                let want = expected * raw / trained.mean;
                assert!((f64::from(curiosity) - want).abs() <= 1e-5 * want, "step {i}: {curiosity} vs {want}");
            }
        }
        let old: Progress = serde_json::from_str(
            r#"{"step": 3, "bags": [], "env_steps": 9,
                "behavior": {"returns": {"lo": 0.0, "hi": 1.0, "decay": 0.99}, "maxima": {"extrinsic": 1.0, "intrinsic": 2.0}}}"#,
        )
        .expect("a progress.json from before the normaliser loads");
        assert_eq!(old.behavior.expect("its behaviour state").novelty, NoveltyNorm::default());
    }

    #[test]
    fn the_curiosity_l2_preset_publishes_eq_15_as_before() {
        let _rng = crate::test_support::hold_rng();
        let dir = tempfile::tempdir().expect("a temp dir");
        let novelty = NoveltyNorm { mean: 0.25, count: 9 };
        let config = run_with(dir.path(), &["curiosity_l2"], Some(behavior_state(novelty)), 1000);
        let c = &config.curiosity;
        assert_eq!(c.form, CuriosityForm::DeterL2);
        let mut policy = LearnedPolicy::load(dir.path(), true).expect("loads");
        for (i, (curiosity, distance, raw)) in drive(&mut policy, 6).into_iter().enumerate() {
            // Eq. 15-16 as the node published it before curiosity.form: scale exp(-decay t) d (r_e_max / r_i_max).
            let t = 1000.0 + (i + 1) as f64;
            let want = f64::from(distance) * c.scale * (-c.decay * t).exp() * (2.0 / 4.0);
            assert!(
                distance > 0.0 && (f64::from(curiosity) - want).abs() <= 1e-6 * want,
                "step {i}: {curiosity} vs {want}"
            );
            assert_eq!(raw, 0.0, "the priors are not compared under deter_l2");
        }
        // A config saved before curiosity.form had it: it reads as deter_l2.
        let mut yaml: serde_yaml::Value = serde_yaml::from_str(&config.to_yaml().unwrap()).unwrap();
        yaml["curiosity"].as_mapping_mut().unwrap().remove("form");
        let old: Config = serde_yaml::from_value(yaml).expect("an old config loads");
        assert_eq!(old.curiosity.form, CuriosityForm::DeterL2);
    }

    /// Step `i` of one episode: a camera and a speed of its own.
    fn step(i: u8) -> Step {
        let status = validate_status(&status_array(GOOD_STATUS)).expect("valid");
        let camera = CameraFrame { width: 64, height: 64, rgb: vec![i.wrapping_mul(37); 64 * 64 * 3] };
        let odometry = EgoOdometry { x: 0.0, y: 0.0, yaw: 0.0, speed: 10.0 + f64::from(i), yaw_rate: 0.0 };
        Step { stamp: Time::from_nanos(i64::from(i)), camera, odometry, status }
    }

    fn max_difference(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    #[test]
    fn recording_noise_moves_the_greedy_action_and_the_state_advances_with_the_noisy_one() {
        let _rng = crate::test_support::hold_rng();
        let dir = tempfile::tempdir().expect("a temp dir");
        run_with(dir.path(), &[], None, 0);
        let mut greedy = LearnedPolicy::load(dir.path(), true).expect("loads");
        // Levels up to 50 push most actions to the range's ends, where an untrained actor's mean never is.
        let mut noisy = LearnedPolicy::load(dir.path(), true).expect("loads").with_action_noise(50.0, 3);
        let at_the_ends = |a: Action| a.axes().iter().filter(|x| x.abs() == 1.0).count();
        let (mut clean_ends, mut noisy_ends) = (0, 0);
        for episode in 0..4 {
            greedy.reset();
            noisy.reset();
            for i in 0..5 {
                clean_ends += at_the_ends(greedy.act(&step(i)));
                let taken = noisy.act(&step(i));
                noisy_ends += at_the_ends(taken);
                let pending = &noisy.pending.as_ref().expect("the step is pending").action;
                let advanced_with = Vec::<f32>::try_from(pending.flatten(0, -1)).expect("two axes");
                assert_eq!(advanced_with, taken.axes(), "episode {episode} step {i}: the action taken");
                greedy.after_act();
                noisy.after_act();
            }
        }
        assert_eq!(clean_ends, 0, "the greedy actor alone");
        assert!(noisy_ends >= 20, "{noisy_ends} of 40 axes at an end");
        let quiet = LearnedPolicy::load(dir.path(), true).expect("loads").with_action_noise(0.0, 3);
        assert!(quiet.noise.is_none(), "no noise asked, none drawn");
    }

    #[test]
    fn the_state_advances_whether_or_not_the_caller_runs_after_act() {
        let _rng = crate::test_support::hold_rng();
        let dir = tempfile::tempdir().expect("a temp dir");
        run_with(dir.path(), &[], None, 0);
        let mut split = LearnedPolicy::load(dir.path(), true).expect("loads");
        let mut act_only = LearnedPolicy::load(dir.path(), true).expect("loads");
        for i in 0..10 {
            split.act(&step(i));
            assert!(split.after_act().is_some(), "after_act finishes the step act began");
            act_only.act(&step(i));
        }
        split.act(&step(10));
        act_only.act(&step(10));
        // Both now hold step 10 half done on top of steps 0-9 complete (act_only's each completed by the next act).
        // The latents are sampled, so the two differ in value; what must agree is how far each has advanced.
        for policy in [&split, &act_only] {
            let mid = &policy.pending.as_ref().expect("step 10 is pending").mid;
            assert_eq!(i64::try_from(&mid.counter).ok(), Some(10), "ten steps completed");
            let initial = policy.brain.model.rssm.initial(1);
            assert!(max_difference(&mid.fast.h, &initial.fast.h) > 1e-4, "the fast branch moved");
            let (slow, initial) = (mid.slow.as_ref().expect("full model"), initial.slow.as_ref().expect("full"));
            assert!(max_difference(&slow.h, &initial.h) > 1e-4, "the slow branch ticked");
        }
    }
}
