//! Behaviour learning in imagination: actor, critic with its slow EMA copy, and their losses.
//!
//! Imagination starts from every posterior state of the batch (detached), rolls `horizon` steps with the fast
//! branch's prior (the slow branch's prior ticks every k imagined steps), under no-grad for REINFORCE: the world
//! model is never updated here, so no actor or critic gradient can change it. The actor learns by REINFORCE on
//! normalised advantages, or by backpropagating the normalised lambda-returns through the imagined dynamics
//! (`behavior.actor_grad`), with an entropy bonus; the critic regresses the lambda-returns (two-hot) and is
//! regularised toward its slow copy, and with `behavior.replay_value` also on the replayed sequence's recorded returns
//! (DreamerV3 2024's `repval`). Curiosity (Eq. 15-16) is added to the predicted reward inside the returns only.
use tch::nn;
use tch::{Kind, Tensor};

use super::dists::{bins, twohot_mean, twohot_nll};
use super::nets::{HeadSizes, Mlp};
use super::returns::{
    CuriosityMaxima, NoveltyNorm, ReturnNorm, curiosity, curiosity_reward, lambda_returns, replay_lambda_returns,
};
use super::world_model::{SequenceBatch, WorldModel};
use crate::config::{ActorGradient, BehaviorConfig, CuriosityConfig, CuriosityForm, ModelConfig};

/// The weight of each imagined step: the probability of still being in the episode, discounted.
/// `weight_0 = start_cont`, `weight_t = start_cont prod_{i=1..t} gamma c_i` (DreamerV3's cumprod of discount
/// times continuation, the start's continuation from the data). `conts` `[n, H + 1]` -> `[n, H]`.
pub fn imagination_weights(start_cont: &Tensor, conts: &Tensor, gamma: f64) -> Tensor {
    let horizon = conts.size()[1] - 1;
    let first = start_cont.view([-1, 1]).to_kind(Kind::Float);
    let later = conts.narrow(1, 1, horizon - 1) * gamma;
    Tensor::cat(&[&first, &later], 1).cumprod(1, Kind::Float)
}

/// A squashed-mean Gaussian policy over `[steer, throttle_brake]`: mean tanh, std `0.9 sigmoid(s + offset) + 0.1`.
///
/// The output layer starts at 0.01 of tch's init (DreamerV3's small `outscale`), so the initial mean is about
/// zero (wheels straight, keep speed) and the initial std is `behavior.init_std`, whatever the network's width.
pub struct Actor {
    net: Mlp,
    action_dim: i64,
    std_offset: f64,
}

impl Actor {
    pub fn new(p: nn::Path, features: i64, head: HeadSizes, action_dim: i64, init_std: f64) -> Self {
        let unit = (init_std - 0.1) / 0.9;
        Actor {
            net: Mlp::new(p, features, head.units, head.layers, 2 * action_dim, 0.01),
            action_dim,
            std_offset: (unit / (1.0 - unit)).ln(),
        }
    }

    /// The network (outputs: the mean before tanh, then the std parameter, `action_dim` each) and the std offset.
    pub fn head(&self) -> (&Mlp, f64) {
        (&self.net, self.std_offset)
    }

    /// Mean and standard deviation `[n, action_dim]` each.
    pub fn distribution(&self, features: &Tensor) -> (Tensor, Tensor) {
        let out = features.apply(&self.net);
        let parts = out.split(self.action_dim, -1);
        (parts[0].tanh(), (&parts[1] + self.std_offset).sigmoid() * 0.9 + 0.1)
    }

    /// A reparameterised sample, unclamped: imagination feeds it to the model (which bounds actions itself)
    /// and scores its log-density as drawn.
    pub fn sample(&self, features: &Tensor) -> Tensor {
        let (mean, std) = self.distribution(features);
        Self::sample_of(&mean, &std)
    }

    /// A reparameterised sample of the distribution with `mean` and `std`.
    pub fn sample_of(mean: &Tensor, std: &Tensor) -> Tensor {
        mean + std * mean.randn_like()
    }

    /// The action to command: a sample (greedy: the mean), clamped to [-1, 1].
    pub fn act(&self, features: &Tensor, greedy: bool) -> Tensor {
        let action = if greedy { self.distribution(features).0 } else { self.sample(features) };
        action.clamp(-1.0, 1.0)
    }

    /// Log-density and entropy of `action` under the policy at `features`, summed over action dimensions.
    pub fn log_prob_entropy(&self, features: &Tensor, action: &Tensor) -> (Tensor, Tensor) {
        let (mean, std) = self.distribution(features);
        Self::log_prob_entropy_of(&mean, &std, action)
    }

    /// [`Self::log_prob_entropy`] of the distribution with `mean` and `std` (from [`Self::distribution`]).
    pub fn log_prob_entropy_of(mean: &Tensor, std: &Tensor, action: &Tensor) -> (Tensor, Tensor) {
        let z = (action - mean) / std;
        let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
        let log_prob = (z.square() * -0.5 - std.log() - half_log_2pi).sum_dim_intlist(-1, false, Kind::Float);
        let entropy = (std.log() + 0.5 + half_log_2pi).sum_dim_intlist(-1, false, Kind::Float);
        (log_prob, entropy)
    }
}

/// A two-hot value head over symlog returns, zero-initialised.
pub struct Critic {
    net: Mlp,
    bins: Tensor,
}

impl Critic {
    /// A two-hot critic over `bin_count` values from -20 to 20 (symlog space).
    pub fn new(p: nn::Path, features: i64, head: HeadSizes, bin_count: i64) -> Self {
        Critic {
            net: Mlp::new(p, features, head.units, head.layers, bin_count, 0.0),
            bins: bins(bin_count, -20.0, 20.0),
        }
    }

    pub fn logits(&self, features: &Tensor) -> Tensor {
        features.apply(&self.net)
    }

    pub fn value(&self, features: &Tensor) -> Tensor {
        self.value_of(&self.logits(features))
    }

    /// The value of the distribution with `logits` (from [`Self::logits`]).
    pub fn value_of(&self, logits: &Tensor) -> Tensor {
        twohot_mean(logits, &self.bins)
    }

    /// The negative log-likelihood of `target` under the distribution with `logits`.
    pub fn nll(&self, logits: &Tensor, target: &Tensor) -> Tensor {
        twohot_nll(logits, target, &self.bins)
    }
}

/// Runs `f` under no-grad unless gradients must pass through the world model (`behavior.actor_grad: dynamics`).
fn through_model<T>(dynamics: bool, f: impl FnOnce() -> T) -> T {
    if dynamics { f() } else { tch::no_grad(f) }
}

pub struct Behavior {
    pub actor: Actor,
    pub critic: Critic,
    pub slow_critic: Critic,
}

/// The behaviour losses and what to log.
pub struct BehaviorLosses {
    pub actor: Tensor,
    pub critic: Tensor,
    pub terms: Vec<(&'static str, f64)>,
}

/// Running state of behaviour learning that checkpoints keep.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct BehaviorState {
    pub returns: ReturnNorm,
    pub maxima: CuriosityMaxima,
    /// The training mean of the branches' prior disagreement (`curiosity.form: prior_kl`), which the node divides
    /// by; updated on every world-model batch. Runs saved before it have none.
    #[serde(default)]
    pub novelty: NoveltyNorm,
}

impl BehaviorState {
    /// Folds an observed training batch's prior disagreement at its slow ticks into the novelty normaliser (the
    /// node's "familiar" is the training data's, never an evaluation's).
    pub fn observe(&mut self, observed: &super::world_model::Observed) {
        if let Some(slow) = &observed.slow {
            tch::no_grad(|| {
                let disagreement = super::returns::prior_disagreement(&observed.fast_prior, &slow.prior);
                self.novelty.update(&disagreement, &slow.tick);
            });
        }
    }
}

/// The `prior_kl` disagreement of imagined states `[n]` that the slow branch ticked into (0 on the others), from
/// the fast prior at `h_fast` and the slow prior at the new `h_slow`: both predict the latent of that step.
fn tick_disagreement(world: &WorldModel, state: &super::rssm::State) -> Option<Tensor> {
    let slow = state.slow.as_ref()?;
    let ticked = (&state.counter - 1).remainder(world.rssm.k).eq(0).to_kind(Kind::Float);
    Some(world.rssm.prior_disagreement(&state.fast.h, &slow.h)? * ticked)
}

impl Behavior {
    pub fn new(p: &nn::Path, config: &ModelConfig, behavior: &BehaviorConfig) -> Self {
        let features = config.deter + config.stoch * config.classes;
        let head = HeadSizes { units: config.hidden, layers: config.head_layers };
        let actor_inputs = features + config.actor_measurement_inputs();
        Behavior {
            actor: Actor::new(p / "actor", actor_inputs, head, config.action_dim, behavior.init_std),
            critic: Critic::new(p / "critic", features, head, config.reward_bins),
            slow_critic: Critic::new(p / "slow_critic", features, head, config.reward_bins),
        }
    }

    /// Imagines from every posterior state of `batch` (`starts`, its `[b, t]` steps flattened) and returns the actor
    /// and critic losses. A terminal start has no future and carries no weight. The world model
    /// is never updated here; with `reinforce` it runs under no-grad, with `dynamics` gradients pass through
    /// it to the actions only (the caller trains nothing else with them).
    #[allow(clippy::too_many_arguments)]
    pub fn losses(
        &self,
        world: &WorldModel,
        starts: super::rssm::State,
        batch: &SequenceBatch,
        config: &BehaviorConfig,
        curiosity_config: &CuriosityConfig,
        state: &mut BehaviorState,
        env_steps: f64,
    ) -> BehaviorLosses {
        let horizon = config.horizon;
        let start_cont = batch.is_terminal.logical_not().flatten(0, 1);
        let dynamics = config.actor_grad == ActorGradient::Dynamics;
        // With REINFORCE the world model runs under no-grad; the actor's distributions keep their graph either
        // way, for the log-densities and the entropy, so the actor is not run again over the rollout.
        let prior_kl = curiosity_config.enabled && curiosity_config.form == CuriosityForm::PriorKl;
        let (features, actions, (means, stds), rewards, conts, fast_h, slow_h, disagreement) = {
            let mut s = starts;
            let mut features = vec![s.fast.features()];
            let mut fast_h = vec![s.fast.h.detach()];
            let mut slow_h = s.slow.as_ref().map(|b| vec![b.h.detach()]);
            // The start is an observed state: its step's priors are not at hand, and index 0 is unused by the returns.
            let mut disagreement =
                (prior_kl && s.slow.is_some()).then(|| vec![s.fast.h.select(-1, 0).zeros_like().detach()]);
            let (mut actions, mut means, mut stds) = (Vec::new(), Vec::new(), Vec::new());
            for _ in 0..horizon {
                // The actor reads sg(features): its own gradient comes only through the actions it takes.
                let input = through_model(dynamics, || world.actor_input(&s.fast.features().detach(), None));
                let (mean, std) = self.actor.distribution(&input);
                let action = Actor::sample_of(&mean, &std);
                let fed = if dynamics { action.shallow_clone() } else { action.detach() };
                s = through_model(dynamics, || world.rssm.imagine_step(&s, &fed, true));
                actions.push(action);
                means.push(mean);
                stds.push(std);
                features.push(s.fast.features());
                fast_h.push(s.fast.h.detach());
                if let (Some(list), Some(b)) = (slow_h.as_mut(), s.slow.as_ref()) {
                    list.push(b.h.detach());
                }
                if let Some(list) = disagreement.as_mut() {
                    list.extend(tch::no_grad(|| tick_disagreement(world, &s)));
                }
            }
            let features = Tensor::stack(&features, 1); // [n, H + 1, feat]
            let (rewards, conts) =
                through_model(dynamics, || (world.reward_mean(&features), world.continuation(&features)));
            let policy = (Tensor::stack(&means, 1), Tensor::stack(&stds, 1));
            (features, Tensor::stack(&actions, 1), policy, rewards, conts, fast_h, slow_h, disagreement)
        };
        let (c, maxima) = (curiosity_config, &mut state.maxima);
        let intrinsic = match (&slow_h, &disagreement, c.enabled, c.form) {
            (Some(slow), _, true, CuriosityForm::DeterL2) => Some(tch::no_grad(|| {
                let (fast, slow) = (Tensor::stack(&fast_h, 1), Tensor::stack(slow, 1));
                curiosity(&fast, &slow, &rewards, maxima, c.scale, c.decay, env_steps)
            })),
            (_, Some(d), true, CuriosityForm::PriorKl) => Some(tch::no_grad(|| {
                curiosity_reward(&Tensor::stack(d, 1), &rewards, maxima, c.scale, c.decay, env_steps)
            })),
            _ => None,
        };
        let total_reward = match &intrinsic {
            Some(r_i) => &rewards + r_i,
            None => rewards.shallow_clone(),
        };
        // With REINFORCE the imagined features carry no gradient: one critic pass gives the values of all H + 1
        // states and the logits its loss reads at the first H. With dynamics the values are part of the
        // differentiable target while the critic's loss reads detached features: two passes.
        let shared_logits = (!dynamics).then(|| self.critic.logits(&features));
        let values = match &shared_logits {
            Some(logits) => self.critic.value_of(&logits.detach()),
            None => self.critic.value(&features),
        };
        let returns = lambda_returns(&total_reward, &conts, &values, config.gamma, config.lambda); // [n, H]
        let weights = tch::no_grad(|| imagination_weights(&start_cont, &conts, config.gamma));
        let scale = state.returns.update(&returns, &weights);
        let start_features = features.narrow(1, 0, horizon).detach();
        let baseline = values.narrow(1, 0, horizon).detach();
        let (log_prob, entropy) = Actor::log_prob_entropy_of(&means, &stds, &actions.detach());
        let objective = if dynamics {
            (&returns - &baseline) / scale
        } else {
            log_prob * ((&returns - &baseline) / scale).detach()
        };
        let actor = -((objective + entropy.shallow_clone() * config.entropy) * &weights).mean(Kind::Float);
        let returns = returns.detach();
        let slow_values = tch::no_grad(|| self.slow_critic.value(&start_features));
        let start_logits = match shared_logits {
            Some(logits) => logits.narrow(1, 0, horizon),
            None => self.critic.logits(&start_features),
        };
        let critic_nll = |logits: &Tensor, targets: &Tensor, slow: &Tensor, weights: &Tensor| {
            ((self.critic.nll(logits, targets) + self.critic.nll(logits, slow) * config.slow_critic_weight) * weights)
                .mean(Kind::Float)
        };
        let mut critic = critic_nll(&start_logits, &returns, &slow_values, &weights);
        let mut replay_terms = Vec::new();
        if config.replay_value > 0.0 {
            // Index 0 of every rollout is a replayed step's posterior state: the critic there also learns the
            // recorded returns, which see the collisions that imagination may not.
            let [b, t] = batch.rewards.size()[..] else { unreachable!("assert_shapes holds rewards [b, t]") };
            let per_step = |x: &Tensor| x.select(1, 0).view([b, t, -1]).narrow(1, 0, t - 1).squeeze_dim(-1);
            let boot = returns.select(1, 0).view([b, t]);
            let (targets, replay_weights) = replay_lambda_returns(
                &batch.rewards,
                &batch.is_terminal,
                &batch.is_first,
                &boot,
                config.gamma,
                config.lambda,
            );
            let replay = critic_nll(&per_step(&start_logits), &targets, &per_step(&slow_values), &replay_weights);
            replay_terms.push(("replay_critic_loss", replay.double_value(&[])));
            replay_terms.push(("replay_return", targets.mean(Kind::Float).double_value(&[])));
            critic += replay * config.replay_value;
        }
        let mut terms = vec![
            ("actor_loss", actor.double_value(&[])),
            ("critic_loss", critic.double_value(&[])),
            ("imagined_return", returns.mean(Kind::Float).double_value(&[])),
            // Beside the returns, the critic's values of the same states: a gap is what the advantages are made of.
            ("imagined_value", baseline.mean(Kind::Float).double_value(&[])),
            ("imagined_reward", rewards.mean(Kind::Float).double_value(&[])),
            ("return_scale", scale),
            ("actor_entropy", entropy.mean(Kind::Float).double_value(&[])),
            ("actor_std", stds.select(1, 0).mean(Kind::Float).double_value(&[])),
        ];
        if let Some(r_i) = &intrinsic {
            terms.push(("curiosity", r_i.mean(Kind::Float).double_value(&[])));
        }
        terms.extend(replay_terms);
        BehaviorLosses { actor, critic, terms }
    }

    /// Behaviour cloning: the negative log-density of each target action under the actor at the posterior
    /// features (and observed `measurements`) of the step it belongs to (step t pairs o_t with a_t), averaged over
    /// the steps that have a target (`is_demo` `[n]`; 0 when there are none). The gradient reaches whatever made
    /// `features`: the actor's step passes them detached, the world model's (`loss.cloning`) live.
    pub fn cloning_loss(
        &self,
        world: &WorldModel,
        features: &Tensor,
        measurements: &Tensor,
        actions: &Tensor,
        is_demo: &Tensor,
    ) -> Tensor {
        let (log_prob, _) = self.actor.log_prob_entropy(&world.actor_input(features, Some(measurements)), actions);
        let demo = is_demo.to_kind(Kind::Float);
        -(log_prob * &demo).sum(Kind::Float) / demo.sum(Kind::Float).clamp_min(1.0)
    }

    /// Moves the slow critic `rate` of the way toward the critic (an EMA of the weights).
    pub fn update_slow_critic(vs: &nn::VarStore, rate: f64) {
        let vars = vs.variables();
        tch::no_grad(|| {
            for (name, slow) in vars.iter().filter(|(n, _)| n.starts_with("slow_critic.")) {
                let fast = &vars[&name.replacen("slow_critic.", "critic.", 1)];
                let mut slow = slow.shallow_clone();
                let _ = slow.g_mul_scalar_(1.0 - rate).g_add_(&(fast * rate));
            }
        });
    }
}
