//! The learned driver: the world model's fast branch and the actor, from a training run.
//!
//! On the control path, per step, in plain Rust at batch one (`model::plain`): encode the camera and the
//! measurements, the fast branch's posterior on its already advanced state, the actor (mean or sample). After the
//! command is out (`after_act`), in libtorch: the slow branch's step at its ticks, the fast branch's
//! deterministic step into the next observation (it needs only the state and the action), the online curiosity
//! from the distance between the branches, and the decoded one-step prior prediction. `act` hands its half-done
//! step to `after_act` explicitly (`Pending`); a caller that never calls `after_act` gets the slow branch's step
//! done at the start of the next `act`, so the recurrent state advances either way. Every second it looks at
//! the run's progress file; a newer checkpoint is loaded on a background thread and swapped in between steps,
//! starting from the initial state at its first step.
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Result, anyhow};
use rand::SeedableRng;
use rand::rngs::StdRng;
use tch::{Device, Kind, Tensor};

use super::{Insight, Policy};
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
    /// The state after the last complete step, advanced with the action taken there.
    next: Option<Advanced>,
    /// The control path's samples (latents and actions).
    rng: StdRng,
    pending: Option<Pending>,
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
            next: None,
            rng: StdRng::from_os_rng(),
            pending: None,
            episode_start: true,
            steps: 0,
            loaded_mtime: progress_mtime(run),
            last_check: Instant::now(),
            reloading: None,
        };
        policy.warm_up();
        Ok(policy)
    }

    /// Runs one step on a blank frame and forgets it: libtorch's first calls allocate and pick kernels, a cost the
    /// first real step would otherwise pay on the control path (behind a free-running bridge, ticks go by).
    fn warm_up(&mut self) {
        let started = Instant::now();
        let size = self.image_size();
        let blank = Step::blank(size, size);
        self.act(&blank);
        self.after_act();
        (self.next, self.pending, self.episode_start, self.steps) = (None, None, true, 0);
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
    /// next observation with the action taken, which the next `act` starts from. Returns the distance between
    /// the branches.
    fn complete(&mut self, pending: &Pending) -> Option<f64> {
        let rssm = &self.brain.model.rssm;
        let (next, ..) = tch::no_grad(|| {
            let evidence = rssm.slow.as_ref().map(|branch| branch.evidence(&pending.embed));
            rssm.update_slow(&pending.mid, evidence.as_ref(), true)
        });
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
        self.pending = Some(Pending {
            mid: SfRssm::observed_fast(advanced, Tensor::from_slice(&fast.z).view([1, -1])),
            embed: Tensor::from_slice(&fast.embed).view([1, -1]),
            action: Tensor::from_slice(&fast.action).view([1, 2]),
        });
        self.episode_start = false;
        self.steps += 1;
        Action::new(fast.action[0], fast.action[1])
    }

    fn after_act(&mut self) -> Option<Insight> {
        let pending = self.pending.take()?;
        let distance = self.complete(&pending);
        let insight = tch::no_grad(|| {
            let model = &self.brain.model;
            let config = &self.brain.config.curiosity;
            let curiosity = match (distance, self.brain.progress.behavior) {
                (Some(d), Some(state)) if config.enabled => {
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
    use crate::model::behavior::Behavior;
    use crate::model::world_model::WorldModel;
    use crate::observation::tests::{GOOD_STATUS, status_array};
    use crate::observation::{EgoOdometry, validate_status};
    use crate::run::{Progress, save};
    use msgs::builtin_interfaces::Time;
    use tch::nn::VarStore;

    /// A run folder holding an untrained debug world model and actor.
    fn untrained_run(dir: &Path) {
        let config = Config::resolve(&["debug".to_string()], &[]).expect("the debug preset");
        tch::manual_seed(0);
        let vs = VarStore::new(Device::Cpu);
        let _model = WorldModel::new(&vs.root(), &config.model);
        let _behavior = Behavior::new(&vs.root(), &config.model, &config.behavior);
        save(
            &RunDir(dir.to_path_buf()),
            &vs,
            &[],
            &config,
            &Progress { step: 0, bags: vec![], behavior: None, env_steps: 0 },
            false,
        )
        .expect("saved");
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
    fn the_state_advances_whether_or_not_the_caller_runs_after_act() {
        let _rng = crate::test_support::hold_rng();
        let dir = tempfile::tempdir().expect("a temp dir");
        untrained_run(dir.path());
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
