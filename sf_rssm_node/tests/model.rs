//! The world model's contracts: causality, resets, the slow tick schedule, stop-gradients, ablation switches,
//! stable parameter names, and checkpoint errors.
use rand::SeedableRng;
use rand::rngs::StdRng;
use sf_rssm_node::config::Config;
use sf_rssm_node::model::behavior::Behavior;
use sf_rssm_node::model::plain::PlainFastPath;
use sf_rssm_node::model::rssm::State;
use sf_rssm_node::model::world_model::{MEASUREMENTS, SequenceBatch, WorldModel, measurements_of};
use sf_rssm_node::observation::{EgoOdometry, SimStatus};
use sf_rssm_node::run::{self as checkpoint, CheckpointError};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

const B: i64 = 2;
const T: i64 = 12;

/// libtorch's random generator is one per process and the harness runs tests on several threads, while these tests
/// seed it (`manual_seed`) and expect the same draws: each holds this for its whole run.
static RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn hold_rng() -> std::sync::MutexGuard<'static, ()> {
    RNG.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn debug_config(layers: &[&str]) -> Config {
    let mut names = vec!["debug".to_string()];
    names.extend(layers.iter().map(|l| l.to_string()));
    Config::resolve(&names, &[]).unwrap()
}

fn model(config: &Config) -> (VarStore, WorldModel) {
    tch::manual_seed(0);
    let vs = VarStore::new(Device::Cpu);
    let model = WorldModel::new(&vs.root(), &config.model);
    (vs, model)
}

/// Random images and actions, with episodes starting at t = 0 and, in the second sequence, at t = 6.
fn inputs() -> (Tensor, Tensor, Tensor) {
    tch::manual_seed(1);
    let images = Tensor::randint(256, [B, T, 64, 64, 3], (Kind::Uint8, Device::Cpu));
    let actions = Tensor::rand([B, T, 2], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    let is_first = Tensor::zeros([B, T], (Kind::Bool, Device::Cpu));
    let _ = is_first.get(0).get(0).fill_(1);
    let _ = is_first.get(1).get(0).fill_(1);
    let _ = is_first.get(1).get(6).fill_(1);
    (images, actions, is_first)
}

fn assert_same(a: &Tensor, b: &Tensor, what: &str) {
    let diff = (a - b).abs().max().double_value(&[]);
    assert!(diff < 1e-5, "{what}: max difference {diff}");
}

#[test]
fn online_stepping_matches_the_batched_pass() {
    let _rng = hold_rng();
    let (_vs, wm) = model(&debug_config(&[]));
    let (images, actions, is_first) = inputs();
    let batched = tch::no_grad(|| wm.observe(&images, &actions, &is_first, None, false));
    let slow = batched.slow.as_ref().unwrap();
    // The node's way: one step at a time, each frame encoded on its own, the state carried explicitly.
    let initial = wm.rssm.initial(B);
    let mut state: State = initial.shallow_clone();
    let mut prev_action = Tensor::zeros([B, 2], (Kind::Float, Device::Cpu));
    for t in 0..T {
        let embed = tch::no_grad(|| wm.encoder.encode(&images.select(1, t)));
        let (next, _) = tch::no_grad(|| {
            let evidence = wm.rssm.evidence(&embed);
            wm.rssm.observe_step(&initial, &state, &prev_action, &evidence, &is_first.select(1, t), false)
        });
        assert_same(&next.fast.h, &batched.fast_h.select(1, t), &format!("fast h at {t}"));
        assert_same(&next.fast.z, &batched.fast_z.select(1, t), &format!("fast z at {t}"));
        let s = next.slow.as_ref().unwrap();
        assert_same(&s.h, &slow.h.select(1, t), &format!("slow h at {t}"));
        assert_same(&s.z, &slow.z.select(1, t), &format!("slow z at {t}"));
        prev_action = actions.select(1, t);
        state = next;
    }
}

#[test]
fn changing_later_inputs_changes_no_earlier_state() {
    let _rng = hold_rng();
    let (_vs, wm) = model(&debug_config(&[]));
    let (images, actions, is_first) = inputs();
    let a = tch::no_grad(|| wm.observe(&images, &actions, &is_first, None, false));
    let images2 = images.copy();
    let _ = images2.narrow(1, 5, T - 5).fill_(7);
    let actions2 = actions.copy();
    let _ = actions2.narrow(1, 5, T - 5).fill_(-0.3);
    let b = tch::no_grad(|| wm.observe(&images2, &actions2, &is_first, None, false));
    for t in 0..5 {
        assert_same(&a.fast_h.select(1, t), &b.fast_h.select(1, t), "fast h before the change");
        assert_same(&a.slow.as_ref().unwrap().h.select(1, t), &b.slow.as_ref().unwrap().h.select(1, t), "slow h");
    }
    // h_6 is the first deterministic state to see o_5 (through z_5) and a_5.
    let later = (a.fast_h.select(1, 6) - b.fast_h.select(1, 6)).abs().max().double_value(&[]);
    assert!(later > 1e-4, "the changed inputs must matter right after");
}

#[test]
fn a_new_episode_inside_a_sequence_starts_from_the_initial_state_in_both_branches() {
    let _rng = hold_rng();
    let (_vs, wm) = model(&debug_config(&[]));
    let (images, actions, is_first) = inputs();
    let whole = tch::no_grad(|| wm.observe(&images, &actions, &is_first, None, false));
    // Sequence 1 restarts at t = 6: its states from 6 on equal those of a fresh run on the tail alone.
    let tail = |x: &Tensor| x.narrow(0, 1, 1).narrow(1, 6, T - 6).contiguous();
    let fresh = tch::no_grad(|| wm.observe(&tail(&images), &tail(&actions), &tail(&is_first), None, false));
    assert_same(&whole.fast_h.narrow(0, 1, 1).narrow(1, 6, T - 6), &fresh.fast_h, "fast h after the reset");
    let (w, f) = (whole.slow.as_ref().unwrap(), fresh.slow.as_ref().unwrap());
    assert_same(&w.h.narrow(0, 1, 1).narrow(1, 6, T - 6), &f.h, "slow h after the reset");
    assert_same(&w.z.narrow(0, 1, 1).narrow(1, 6, T - 6), &f.z, "slow z after the reset");
}

#[test]
fn the_slow_branch_ticks_every_k_steps_from_the_episode_start() {
    let _rng = hold_rng();
    let (_vs, wm) = model(&debug_config(&[]));
    let (images, actions, is_first) = inputs();
    let obs = tch::no_grad(|| wm.observe(&images, &actions, &is_first, None, false));
    let ticks: Vec<Vec<bool>> =
        (0..B).map(|b| Vec::<bool>::try_from(obs.slow.as_ref().unwrap().tick.get(b)).unwrap()).collect();
    let at = |row: &Vec<bool>| row.iter().enumerate().filter(|(_, t)| **t).map(|(i, _)| i).collect::<Vec<_>>();
    assert_eq!(at(&ticks[0]), vec![0, 4, 8], "k = 4 from t = 0");
    assert_eq!(at(&ticks[1]), vec![0, 4, 6, 10], "counted again from the new episode at t = 6");
    let eight = debug_config(&[]).with_overrides(&["model.slow_k=8".into()]).unwrap();
    let (_vs8, wm8) = model(&eight);
    let obs8 = tch::no_grad(|| wm8.observe(&images, &actions, &is_first, None, false));
    assert_eq!(at(&Vec::<bool>::try_from(obs8.slow.as_ref().unwrap().tick.get(0)).unwrap()), vec![0, 8]);
}

#[test]
fn the_slow_branch_never_sees_an_observation_between_its_ticks() {
    let _rng = hold_rng();
    let (_vs, wm) = model(&debug_config(&[]));
    let (images, actions, is_first) = inputs();
    let a = tch::no_grad(|| wm.observe(&images, &actions, &is_first, None, false));
    // Overwrite every observation of sequence 0 that is not a tick (ticks at 0, 4, 8).
    let images2 = images.copy();
    for t in (0..T).filter(|t| t % 4 != 0) {
        let _ = images2.get(0).get(t).fill_(3);
    }
    let b = tch::no_grad(|| wm.observe(&images2, &actions, &is_first, None, false));
    assert_same(&a.slow.as_ref().unwrap().h.get(0), &b.slow.as_ref().unwrap().h.get(0), "slow h");
    assert_same(&a.slow.as_ref().unwrap().z.get(0), &b.slow.as_ref().unwrap().z.get(0), "slow z");
    let fast_moved = (a.fast_h.get(0) - b.fast_h.get(0)).abs().max().double_value(&[]);
    assert!(fast_moved > 1e-4, "the fast branch does see them");
}

fn batch() -> SequenceBatch {
    let (images, actions, is_first) = inputs();
    SequenceBatch {
        images,
        actions,
        rewards: Tensor::rand([B, T], (Kind::Float, Device::Cpu)),
        is_first,
        is_terminal: Tensor::zeros([B, T], (Kind::Bool, Device::Cpu)),
        measurements: Tensor::randn([B, T, MEASUREMENTS], (Kind::Float, Device::Cpu)),
    }
}

/// The gradient norm of `loss` with respect to the variables whose names start with `prefix`.
fn grad_norm(vs: &VarStore, loss: &Tensor, prefix: &str) -> f64 {
    let vars: Vec<Tensor> = vs.variables().into_iter().filter(|(n, _)| n.starts_with(prefix)).map(|(_, t)| t).collect();
    assert!(!vars.is_empty(), "no variables under {prefix}");
    let grads = Tensor::run_backward(&[loss], &vars, true, false);
    grads
        .iter()
        .map(|g| if g.defined() { g.square().sum(Kind::Float).double_value(&[]) } else { 0.0 })
        .sum::<f64>()
        .sqrt()
}

#[test]
fn the_cross_timescale_loss_teaches_only_the_fast_branch() {
    let _rng = hold_rng();
    let config = debug_config(&[]);
    let (vs, wm) = model(&config);
    tch::manual_seed(2);
    let losses = wm.loss(&batch(), &config.loss);
    let obs = wm.observe(&batch().images, &batch().actions, &batch().is_first, None, true);
    let slow = obs.slow.as_ref().unwrap();
    let cross = sf_rssm_node::model::world_model::cross_timescale(
        &obs.fast_h,
        &slow.h,
        &obs.fast_posterior,
        &slow.held_posterior,
    );
    assert!(grad_norm(&vs, &cross, "fast.") > 0.0, "cross must pull the fast branch");
    assert_eq!(grad_norm(&vs, &cross, "slow."), 0.0, "stop-gradient on the slow side");
    assert!(losses.terms.iter().any(|(n, v)| *n == "cross" && v.double_value(&[]) > 0.0));
}

#[test]
fn ablation_switches_change_the_computation() {
    let _rng = hold_rng();
    let full = debug_config(&["full"]);
    let (vs, wm) = model(&full);
    tch::manual_seed(3);
    let with_cross = wm.loss(&batch(), &full.loss);
    let no_cross = debug_config(&["no_cross"]);
    tch::manual_seed(3);
    let without_cross = wm.loss(&batch(), &no_cross.loss);
    // Same model and samples; the only difference is the cross term's weight.
    let term = |l: &sf_rssm_node::model::world_model::Losses, n: &str| {
        l.terms.iter().find(|(k, _)| *k == n).unwrap().1.double_value(&[])
    };
    let expected = term(&with_cross, "loss") - full.loss.cross * term(&with_cross, "cross");
    assert!((term(&without_cross, "loss") - expected).abs() < 1e-2 * expected.abs().max(1.0));
    let g_full = grad_norm(&vs, &with_cross.total, "fast.gru");
    let g_no = grad_norm(&vs, &without_cross.total, "fast.gru");
    assert!((g_full - g_no).abs() > 1e-6, "turning the cross loss off changes the fast branch's gradient");

    let (_vs2, single) = model(&debug_config(&["single_scale"]));
    assert!(single.rssm.slow.is_none());
    let (_vs3, fast_fast) = model(&debug_config(&["fast_fast"]));
    assert_eq!(fast_fast.rssm.k, 1);
    // The fast transitions differ: same parameters, different next state.
    let (vs_r, residual) = model(&debug_config(&[]));
    let mut vs_n = VarStore::new(Device::Cpu);
    let no_residual = WorldModel::new(&vs_n.root(), &debug_config(&["no_residual"]).model);
    vs_n.copy(&vs_r).unwrap();
    let (images, actions, is_first) = inputs();
    let a = tch::no_grad(|| residual.observe(&images, &actions, &is_first, None, false));
    let b = tch::no_grad(|| no_residual.observe(&images, &actions, &is_first, None, false));
    assert!((a.fast_h - b.fast_h).abs().max().double_value(&[]) > 1e-3);
}

#[test]
fn the_residual_fast_state_stays_bounded() {
    let _rng = hold_rng();
    let (_vs, wm) = model(&debug_config(&[]));
    let (images, actions, is_first) = inputs();
    let obs = tch::no_grad(|| wm.observe(&images, &actions, &is_first, None, false));
    let rms = obs.fast_h.square().mean_dim(-1, false, Kind::Float).sqrt().max().double_value(&[]);
    assert!(rms <= 1.0 + 1e-5, "RMS of h is {rms}");
}

#[test]
fn parameter_names_are_pinned() {
    let _rng = hold_rng();
    let (vs, _) = model(&debug_config(&[]));
    let mut names: Vec<String> = vs.variables().into_keys().collect();
    names.sort();
    let expected = [
        "cont.layer0.linear.weight",
        "cont.layer0.norm.bias",
        "cont.layer0.norm.weight",
        "cont.out.bias",
        "cont.out.weight",
        "decoder.deconv0.weight",
        "decoder.deconv1.weight",
        "decoder.deconv2.weight",
        "decoder.deconv3.bias",
        "decoder.deconv3.weight",
        "decoder.input.bias",
        "decoder.input.weight",
        "decoder.norm0.bias",
        "decoder.norm0.weight",
        "decoder.norm1.bias",
        "decoder.norm1.weight",
        "decoder.norm2.bias",
        "decoder.norm2.weight",
        "encoder.conv0.weight",
        "encoder.conv1.weight",
        "encoder.conv2.weight",
        "encoder.conv3.weight",
        "encoder.norm0.bias",
        "encoder.norm0.weight",
        "encoder.norm1.bias",
        "encoder.norm1.weight",
        "encoder.norm2.bias",
        "encoder.norm2.weight",
        "encoder.norm3.bias",
        "encoder.norm3.weight",
        "fast.action_input.linear.bias",
        "fast.action_input.linear.weight",
        "fast.action_input.norm.bias",
        "fast.action_input.norm.weight",
        "fast.gru.linear.weight",
        "fast.gru.norm.bias",
        "fast.gru.norm.weight",
        "fast.init",
        "fast.posterior.layer0.linear.weight",
        "fast.posterior.layer0.norm.bias",
        "fast.posterior.layer0.norm.weight",
        "fast.posterior.out.bias",
        "fast.posterior.out.weight",
        "fast.prior.layer0.linear.weight",
        "fast.prior.layer0.norm.bias",
        "fast.prior.layer0.norm.weight",
        "fast.prior.out.bias",
        "fast.prior.out.weight",
        "fast.stoch_input.linear.weight",
        "fast.stoch_input.norm.bias",
        "fast.stoch_input.norm.weight",
        "reward.layer0.linear.weight",
        "reward.layer0.norm.bias",
        "reward.layer0.norm.weight",
        "reward.out.bias",
        "reward.out.weight",
        "slow.action_input.linear.bias",
        "slow.action_input.linear.weight",
        "slow.action_input.norm.bias",
        "slow.action_input.norm.weight",
        "slow.gru.linear.weight",
        "slow.gru.norm.bias",
        "slow.gru.norm.weight",
        "slow.init",
        "slow.posterior.layer0.linear.weight",
        "slow.posterior.layer0.norm.bias",
        "slow.posterior.layer0.norm.weight",
        "slow.posterior.out.bias",
        "slow.posterior.out.weight",
        "slow.prior.layer0.linear.weight",
        "slow.prior.layer0.norm.bias",
        "slow.prior.layer0.norm.weight",
        "slow.prior.out.bias",
        "slow.prior.out.weight",
        "slow.stoch_input.linear.weight",
        "slow.stoch_input.norm.bias",
        "slow.stoch_input.norm.weight",
    ];
    assert_eq!(names, expected.iter().map(|s| s.to_string()).collect::<Vec<_>>());
}

#[test]
fn the_reward_head_starts_at_zero() {
    let _rng = hold_rng();
    let (_vs, wm) = model(&debug_config(&[]));
    let features = Tensor::randn([5, 32 + 16], (Kind::Float, Device::Cpu));
    let mean = wm.reward_mean(&features).abs().max().double_value(&[]);
    assert!(mean < 1e-6, "a zero-initialised two-hot head predicts 0, got {mean}");
}

#[test]
fn corrupt_and_mismatched_checkpoints_are_clear_errors() {
    let _rng = hold_rng();
    let dir = tempfile::tempdir().unwrap();
    let (vs, _) = model(&debug_config(&[]));
    let good = dir.path().join("good.safetensors");
    vs.save(&good).unwrap();
    let garbage = dir.path().join("garbage.safetensors");
    std::fs::write(&garbage, b"not weights at all").unwrap();
    let mut target = VarStore::new(Device::Cpu);
    let _ = WorldModel::new(&target.root(), &debug_config(&[]).model);
    let err = checkpoint::load_weights(&mut target, &garbage).unwrap_err();
    assert!(matches!(err, CheckpointError::NotSafetensors { .. }), "{err}");
    assert!(err.to_string().contains("not a safetensors checkpoint"), "{err}");
    let err = checkpoint::load_weights(&mut target, &dir.path().join("missing.safetensors")).unwrap_err();
    assert!(matches!(err, CheckpointError::Missing(_)) && err.to_string().contains("no such checkpoint"), "{err}");
    // A checkpoint of another size does not fit.
    let mut bigger = VarStore::new(Device::Cpu);
    let _ =
        WorldModel::new(&bigger.root(), &debug_config(&[]).with_overrides(&["model.deter=48".into()]).unwrap().model);
    let err = checkpoint::load_weights(&mut bigger, &good).unwrap_err();
    assert!(matches!(&err, CheckpointError::WrongShape { file, model, .. } if file != model), "{err}");
    assert!(err.to_string().contains("does not match the config"), "{err}");
    // And a run without the slow branch misses parameters the full one has.
    let (single, _) = model(&debug_config(&["single_scale"]));
    let single_path = dir.path().join("single.safetensors");
    single.save(&single_path).unwrap();
    let err = checkpoint::load_weights(&mut target, &single_path).unwrap_err();
    assert!(matches!(&err, CheckpointError::MissingParameters { first, .. } if first.starts_with("slow.")), "{err}");
    // A run saved before the cell embedded the latent and the action apart names what to do.
    let renamed: Vec<(String, Tensor)> = vs
        .variables()
        .into_iter()
        .map(|(name, t)| (name.replace("stoch_input", "input"), t))
        .filter(|(name, _)| !name.contains("action_input"))
        .collect();
    let joint = dir.path().join("joint.safetensors");
    Tensor::write_safetensors(&renamed, &joint).unwrap();
    let err = checkpoint::load_weights(&mut target, &joint).unwrap_err();
    assert!(matches!(err, CheckpointError::JointCellInput { .. }) && err.to_string().contains("train the run again"));
    // Loading the good one restores every value exactly.
    checkpoint::load_weights(&mut target, &good).unwrap();
    for (name, t) in target.variables() {
        assert_same(&t, &vs.variables()[&name], &name);
    }
}

#[test]
fn no_actor_or_critic_gradient_reaches_the_world_model() {
    let _rng = hold_rng();
    use sf_rssm_node::model::behavior::{Behavior, BehaviorState};
    use sf_rssm_node::model::returns::ReturnNorm;
    // The critic's loss on the recorded returns as well (`replay_value`): posterior features, detached too.
    let config = debug_config(&[]).with_overrides(&["behavior.replay_value=0.3".into()]).unwrap();
    let (vs, wm) = model(&config);
    let behavior = Behavior::new(&vs.root(), &config.model, &config.behavior);
    let batch = batch();
    let losses = wm.loss(&batch, &config.loss);
    let mut state =
        BehaviorState { returns: ReturnNorm::new(0.99), maxima: Default::default(), novelty: Default::default() };
    let bl =
        behavior.losses(&wm, losses.observed.starts(), &batch, &config.behavior, &config.curiosity, &mut state, 1000.0);
    let world: Vec<Tensor> = vs
        .variables()
        .into_iter()
        .filter(|(n, _)| !(n.starts_with("actor.") || n.starts_with("critic.") || n.starts_with("slow_critic.")))
        .map(|(_, t)| t)
        .collect();
    for loss in [&bl.actor, &bl.critic] {
        assert!(!loss.double_value(&[]).is_nan());
        let grads = Tensor::run_backward(&[loss], &world, true, true);
        let leaked: f64 =
            grads.iter().filter(|g| g.defined()).map(|g| g.abs().sum(Kind::Float).double_value(&[])).sum();
        assert_eq!(leaked, 0.0, "behaviour gradients must stop at the world model");
    }
    assert!(grad_norm(&vs, &bl.actor, "actor.") > 0.0, "the actor learns");
    assert!(grad_norm(&vs, &bl.critic, "critic.") > 0.0, "the critic learns");
    assert_eq!(grad_norm(&vs, &bl.critic, "slow_critic."), 0.0, "the slow critic is an EMA, not trained");
    assert!(bl.terms.iter().any(|(n, v)| *n == "curiosity" && *v >= 0.0));
}

#[test]
fn the_actor_starts_near_zero_with_the_configured_spread() {
    let _rng = hold_rng();
    use sf_rssm_node::model::behavior::Behavior;
    for init_std in [0.3, 0.8927] {
        let config = debug_config(&[]).with_overrides(&[format!("behavior.init_std={init_std}")]).unwrap();
        let (vs, _) = model(&config);
        let behavior = Behavior::new(&vs.root(), &config.model, &config.behavior);
        let features = Tensor::randn([256, 32 + 16], (Kind::Float, Device::Cpu)) * 3.0;
        let (mean, std) = behavior.actor.distribution(&features);
        let worst = mean.abs().max().double_value(&[]);
        assert!(worst < 0.05, "initial |mean| {worst}: the first actions are about zero (straight, keep speed)");
        let spread = (std - init_std).abs().max().double_value(&[]);
        assert!(spread < 0.02, "initial std off by {spread} from {init_std}");
    }
}

#[test]
fn imagination_samples_are_scored_unclamped_and_commands_are_clamped() {
    let _rng = hold_rng();
    use sf_rssm_node::model::behavior::Behavior;
    let config = debug_config(&[]).with_overrides(&["behavior.init_std=0.99".into()]).unwrap();
    let (vs, _) = model(&config);
    let behavior = Behavior::new(&vs.root(), &config.model, &config.behavior);
    let features = Tensor::zeros([4096, 32 + 16], (Kind::Float, Device::Cpu));
    tch::manual_seed(3);
    let raw = behavior.actor.sample(&features);
    assert!(raw.abs().max().double_value(&[]) > 1.5, "a std of 0.99 draws beyond the range");
    // The log-density of the raw draw is the Gaussian's; a clamped one would pile mass at +-1.
    let (log_prob, _) = behavior.actor.log_prob_entropy(&features, &raw);
    let (mean, std) = behavior.actor.distribution(&features);
    let z = (&raw - &mean) / &std;
    let expected = (z.square() * -0.5 - std.log() - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(
        -1,
        false,
        Kind::Float,
    );
    assert_same(&log_prob, &expected, "log-prob of the raw sample");
    let commanded = behavior.actor.act(&features, false);
    assert!(commanded.abs().max().double_value(&[]) <= 1.0);
}

#[test]
fn terminal_imagination_starts_carry_no_weight() {
    let _rng = hold_rng();
    use sf_rssm_node::model::behavior::imagination_weights;
    let start_cont = Tensor::from_slice(&[1.0f32, 0.0]);
    let conts = Tensor::from_slice(&[9.0f32, 1.0, 0.5, 1.0, 9.0, 1.0, 1.0, 1.0]).view([2, 4]);
    let w = imagination_weights(&start_cont, &conts, 0.5);
    let w: Vec<f32> = Vec::try_from(w.flatten(0, -1)).unwrap();
    // Row 0: 1, 1 * 0.5 * 1, that * 0.5 * 0.5; row 1 starts terminal: all zero. Index 0 of conts is unused.
    assert_eq!(w, vec![1.0, 0.5, 0.125, 0.0, 0.0, 0.0]);
}

#[test]
fn dynamics_backpropagation_reaches_the_actor_and_no_world_model_parameter() {
    let _rng = hold_rng();
    use sf_rssm_node::model::behavior::{Behavior, BehaviorState};
    use sf_rssm_node::model::returns::ReturnNorm;
    use sf_rssm_node::train::trainer::{is_behavior, set_world_model_trainable};
    let config = debug_config(&[]).with_overrides(&["behavior.actor_grad=dynamics".into()]).unwrap();
    let (vs, wm) = model(&config);
    let behavior = Behavior::new(&vs.root(), &config.model, &config.behavior);
    // A reward head that is not zero, so the returns depend on the actions.
    tch::no_grad(|| {
        for (name, mut t) in vs.variables() {
            if name.starts_with("reward.out") {
                t.copy_(&(t.randn_like() * 0.1));
            }
        }
    });
    let batch = batch();
    let losses = wm.loss(&batch, &config.loss);
    let mut state =
        BehaviorState { returns: ReturnNorm::new(0.99), maxima: Default::default(), novelty: Default::default() };
    set_world_model_trainable(&vs, false);
    let bl =
        behavior.losses(&wm, losses.observed.starts(), &batch, &config.behavior, &config.curiosity, &mut state, 1000.0);
    bl.actor.backward();
    set_world_model_trainable(&vs, true);
    let mut actor_grad = 0.0;
    for (name, t) in vs.variables() {
        let g = t.grad();
        let norm = if g.defined() { g.abs().sum(Kind::Float).double_value(&[]) } else { 0.0 };
        if name.starts_with("actor.") {
            actor_grad += norm;
        } else if !is_behavior(&name) {
            assert_eq!(norm, 0.0, "{name} got a behaviour gradient");
            assert!(t.requires_grad(), "{name} is trainable again");
        }
    }
    assert!(actor_grad > 0.0, "the returns' gradient reaches the actor through the dynamics");
}

#[test]
fn cloning_learns_only_from_demonstration_steps() {
    let _rng = hold_rng();
    use sf_rssm_node::model::behavior::Behavior;
    use sf_rssm_node::train::adam::Adam;
    let config = debug_config(&[]);
    let (vs, wm) = model(&config);
    let behavior = Behavior::new(&vs.root(), &config.model, &config.behavior);
    let features = Tensor::randn([8, 32 + 16], (Kind::Float, Device::Cpu));
    // The demonstrator steers left at half range; the other steps (not demonstrations) steer hard right.
    let actions =
        Tensor::from_slice(&[0.5f32, 0.0, 0.5, 0.0, 0.5, 0.0, 0.5, 0.0, -1.0, 0.0, -1.0, 0.0, -1.0, 0.0, -1.0, 0.0])
            .view([8, 2]);
    let is_demo = Tensor::from_slice(&[true, true, true, true, false, false, false, false]);
    let none = Tensor::zeros([8], (Kind::Bool, Device::Cpu));
    assert_eq!(
        behavior
            .cloning_loss(
                &wm,
                &features,
                &Tensor::zeros([8, MEASUREMENTS], (Kind::Float, Device::Cpu)),
                &actions,
                &none
            )
            .double_value(&[]),
        0.0,
        "no demonstrations, no loss"
    );
    let mut adam = Adam::over(&vs, |n| n.starts_with("actor."), 1e-2, 1e-5, 100.0);
    for _ in 0..100 {
        adam.step(&behavior.cloning_loss(
            &wm,
            &features,
            &Tensor::zeros([8, MEASUREMENTS], (Kind::Float, Device::Cpu)),
            &actions,
            &is_demo,
        ));
    }
    let (mean, _) = behavior.actor.distribution(&features);
    let steer: Vec<f32> = Vec::try_from(mean.select(1, 0)).unwrap();
    assert!(steer[..4].iter().all(|s| (s - 0.5).abs() < 0.1), "cloned the demonstrations: {steer:?}");
}

#[test]
fn measurements_reach_the_posterior_and_are_reconstructed() {
    let _rng = hold_rng();
    let config = debug_config(&[]).with_overrides(&["model.measurements=true".into()]).unwrap();
    let (_vs, wm) = model(&config);
    let b = batch();
    let moved = SequenceBatch { measurements: &b.measurements + 3.0, ..batch() };
    let (one, two) = tch::no_grad(|| (wm.observe_batch(&b, false), wm.observe_batch(&moved, false)));
    let differ = (&one.fast_posterior - &two.fast_posterior).abs().max().double_value(&[]);
    assert!(differ > 1e-3, "the posterior sees the measurements");
    let losses = wm.loss(&b, &config.loss);
    let term = losses.terms.iter().find(|(n, _)| *n == "measurements").expect("a measurement loss").1.double_value(&[]);
    assert!(term > 0.0 && term.is_finite());
}

/// A step's odometry and status, with the privileged fields (lane offset, heading error, radar) set by `shift`.
fn road_at(shift: f64) -> (EgoOdometry, SimStatus) {
    let odometry = EgoOdometry { speed: 22.0, ..EgoOdometry::default() };
    let status = SimStatus {
        lane_offset: 0.3 + shift,
        heading_error: -0.02 + 0.1 * shift,
        radar: Some((35.0 - 20.0 * shift, 2.0 + shift)),
        ..SimStatus::default()
    };
    (odometry, status)
}

/// The debug-sized camera student, or (`privileged`) the same model reading all five measurements; `targets`: its
/// measurement decoder reconstructs all five (`model.privileged_targets`).
fn student_config(privileged: bool, targets: bool) -> Config {
    let layers = ["debug".to_string(), "camera".to_string()];
    let overrides = [format!("model.privileged={privileged}"), format!("model.privileged_targets={targets}")];
    Config::resolve(&layers, &overrides).unwrap()
}

/// The actions a model's control path takes over 8 steps of one camera and speed, the status's privileged fields
/// set by `shift`; its latent draws come from one seed, so only the inputs can tell two runs apart.
fn control_actions(privileged: bool, targets: bool, shift: f64) -> Vec<[f32; 2]> {
    let config = student_config(privileged, targets);
    let (vs, wm) = model(&config);
    let behavior = Behavior::new(&vs.root(), &config.model, &config.behavior);
    let path = PlainFastPath::of(&wm, &behavior.actor).unwrap();
    let (odometry, status) = road_at(shift);
    let measurements = measurements_of(&odometry, &status);
    let rgb: Vec<u8> = (0..64 * 64 * 3).map(|i| (i * 7 % 251) as u8).collect();
    let mut rng = StdRng::seed_from_u64(3);
    let h = vec![0.1f32; config.model.deter as usize];
    (0..8).map(|_| path.step(&rgb, &measurements, &h, false, &mut rng).action).collect()
}

#[test]
fn the_camera_student_reads_no_privileged_field_of_the_status() {
    let _rng = hold_rng();
    // The road path (plain Rust): the same actions whatever the lane, heading and radar fields say, also when the
    // model learnt to reconstruct them (its actor reads those reconstructions, made from the camera and speed).
    for targets in [false, true] {
        assert_eq!(control_actions(false, targets, 0.0), control_actions(false, targets, 1.0), "targets {targets}");
    }
    // The same change moves a model that reads them, so the comparison above can tell.
    assert_ne!(control_actions(true, false, 0.0), control_actions(true, false, 1.0));
    // The training path (libtorch): the embedding and the actor's input the same too.
    let measured = |shift| {
        let (odometry, status) = road_at(shift);
        Tensor::from_slice(&measurements_of(&odometry, &status)).view([1, MEASUREMENTS])
    };
    let images = Tensor::randint(256, [1, 64, 64, 3], (Kind::Uint8, Device::Cpu));
    for (targets, actor_reads) in [(false, 1), (true, MEASUREMENTS)] {
        let config = student_config(false, targets);
        let (_vs, wm) = model(&config);
        let feature_size = config.model.deter + config.model.stoch * config.model.classes;
        let features = Tensor::rand([1, feature_size], (Kind::Float, Device::Cpu));
        tch::no_grad(|| {
            assert_same(&wm.embed(&images, &measured(0.0)), &wm.embed(&images, &measured(1.0)), "embedding");
            let (a, b) =
                (wm.actor_input(&features, Some(&measured(0.0))), wm.actor_input(&features, Some(&measured(1.0))));
            assert_same(&a, &b, "actor input");
            assert_eq!(a.size()[1], feature_size + actor_reads, "the features and {actor_reads} measurement(s)");
        });
    }
}

/// `model.privileged_targets`: the privileged fields are training targets of the camera student, never inputs: its
/// measurement loss sees them change, its embedding does not.
#[test]
fn the_camera_student_learns_to_reconstruct_the_privileged_fields_it_does_not_read() {
    let _rng = hold_rng();
    let b = batch();
    let privileged = Tensor::ones([MEASUREMENTS], (Kind::Float, Device::Cpu)).index_fill(0, &Tensor::from(0i64), 0.0);
    let moved = SequenceBatch { measurements: &b.measurements + privileged * 3.0, ..batch() };
    for targets in [false, true] {
        let config = student_config(false, targets);
        let (_vs, wm) = model(&config);
        let measurement_loss = |batch: &SequenceBatch| {
            tch::manual_seed(1);
            let losses = tch::no_grad(|| wm.loss(batch, &config.loss));
            losses.terms.iter().find(|(n, _)| *n == "measurements").expect("a measurement loss").1.double_value(&[])
        };
        let (before, after) = (measurement_loss(&b), measurement_loss(&moved));
        assert_eq!(before != after, targets, "targets {targets}: measurement loss {before} -> {after}");
        let embed = |batch: &SequenceBatch| {
            tch::no_grad(|| wm.embed(&batch.images.flatten(0, 1), &batch.measurements.flatten(0, 1)))
        };
        assert_same(&embed(&b), &embed(&moved), "the embedding reads the speed alone");
    }
}

/// The actions the road path takes with the model greedy, and the actions imagination's actor input gives at the
/// same states (the road's drawn latents), over two settings of the privileged fields.
fn road_and_imagined_actions(actor_reads: &str) -> Vec<([f32; 2], Vec<f32>)> {
    let layers = ["debug".to_string(), "camera".to_string()];
    let overrides = ["model.privileged=true".to_string(), format!("model.actor_measurements={actor_reads}")];
    let config = Config::resolve(&layers, &overrides).unwrap();
    let (vs, wm) = model(&config);
    let behavior = Behavior::new(&vs.root(), &config.model, &config.behavior);
    let path = PlainFastPath::of(&wm, &behavior.actor).unwrap();
    let rgb: Vec<u8> = (0..64 * 64 * 3).map(|i| (i * 7 % 251) as u8).collect();
    let h = vec![0.1f32; config.model.deter as usize];
    [0.0, 1.0]
        .into_iter()
        .map(|shift| {
            let (odometry, status) = road_at(shift);
            let measurements = measurements_of(&odometry, &status);
            let step = path.step(&rgb, &measurements, &h, true, &mut StdRng::seed_from_u64(3));
            let features = Tensor::from_slice(&[h.as_slice(), &step.z].concat()).view([1, -1]);
            let (mean, _) = tch::no_grad(|| behavior.actor.distribution(&wm.actor_input(&features, None)));
            (step.action, Vec::try_from(mean.clamp(-1.0, 1.0).view([-1])).unwrap())
        })
        .collect()
}

#[test]
fn the_actor_reads_in_imagination_what_it_reads_on_the_road() {
    let _rng = hold_rng();
    // Imagination has no observation: its actor reads the model's reconstruction of the measurements. With
    // `reconstructed`, the road's actor reads the same at the state its observation gave, whatever exact
    // measurements that observation held; with `observed` (the privileged cpu preset's) it reads those, so the
    // two differ and the comparison can tell.
    let gap = |(road, imagined): &([f32; 2], Vec<f32>)| {
        road.iter().zip(imagined).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max)
    };
    for pair in road_and_imagined_actions("reconstructed") {
        assert!(gap(&pair) < 1e-5, "the road's action {:?} against imagination's {:?}", pair.0, pair.1);
    }
    assert!(road_and_imagined_actions("observed").iter().any(|pair| gap(pair) > 1e-3));
}
