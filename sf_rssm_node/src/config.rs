//! One typed configuration, built in layers: `configs/model/defaults.yaml`, then each named preset or YAML
//! file in order, then dotted overrides (`train.batch=8`). Unknown keys are errors. The resolved config is
//! saved beside every checkpoint, and the node reads model sizes from there, never from ROS parameters.
use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_yaml::Value;

/// The presets shipped in `configs/model/`, embedded so the binary needs no files beside it.
pub const PRESETS: &[(&str, &str)] = &[
    ("defaults", include_str!("../../configs/model/defaults.yaml")),
    ("debug", include_str!("../../configs/model/debug.yaml")),
    ("cpu", include_str!("../../configs/model/cpu.yaml")),
    ("small", include_str!("../../configs/model/small.yaml")),
    ("full", include_str!("../../configs/model/full.yaml")),
    ("no_slow", include_str!("../../configs/model/no_slow.yaml")),
    ("no_residual", include_str!("../../configs/model/no_residual.yaml")),
    ("no_cross", include_str!("../../configs/model/no_cross.yaml")),
    ("no_curiosity", include_str!("../../configs/model/no_curiosity.yaml")),
    ("curiosity_l2", include_str!("../../configs/model/curiosity_l2.yaml")),
    ("single_scale", include_str!("../../configs/model/single_scale.yaml")),
    ("fast_fast", include_str!("../../configs/model/fast_fast.yaml")),
    ("wide_steer", include_str!("../../configs/model/wide_steer.yaml")),
    ("dynamics", include_str!("../../configs/model/dynamics.yaml")),
    ("camera", include_str!("../../configs/model/camera.yaml")),
    ("reward_only", include_str!("../../configs/model/reward_only.yaml")),
    ("cloning_only", include_str!("../../configs/model/cloning_only.yaml")),
    ("pessimism", include_str!("../../configs/model/pessimism.yaml")),
    ("per_frame", include_str!("../../configs/model/per_frame.yaml")),
    ("end_to_end", include_str!("../../configs/model/end_to_end.yaml")),
    ("no_privileged_targets", include_str!("../../configs/model/no_privileged_targets.yaml")),
    ("replay_value", include_str!("../../configs/model/replay_value.yaml")),
];

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Runs saved before the steering range was a setting drove with highway-env's full range.
    #[serde(default = "ActionConfig::legacy")]
    pub action: ActionConfig,
    pub model: ModelConfig,
    pub loss: LossConfig,
    pub curiosity: CuriosityConfig,
    pub train: TrainConfig,
    pub behavior: BehaviorConfig,
}

/// What the normalised action means physically: the same for every policy of a run and its bags.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionConfig {
    /// The steering angle [rad] that a normalised steer of 1 commands.
    pub max_steer: f64,
}

impl ActionConfig {
    fn legacy() -> Self {
        ActionConfig { max_steer: crate::vehicle::LEGACY_MAX_STEER }
    }
}

/// How a branch's deterministic state steps (`model::rssm` explains each): DreamerV3's GRU, SF-RSSM's residual
/// fast update, or the residual ablation's plain candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transition {
    Gru,
    Residual,
    NoResidual,
}

/// How the actor's gradient is estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActorGradient {
    /// Score function on normalised advantages (DreamerV3 2024's choice).
    Reinforce,
    /// Backpropagation of the lambda-returns through the imagined dynamics (DreamerV3 2023's for continuous actions).
    Dynamics,
}

/// The largest model a config may ask for (4 GB of weights): a mistyped or corrupt size must be an error, not an
/// allocation that the kernel's OOM killer answers (tests/fuzz.rs found such a checkpoint config).
pub const MAX_PARAMETERS: f64 = 1e9;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub image_size: i64,
    pub action_dim: i64,
    pub deter: i64,
    pub hidden: i64,
    pub stoch: i64,
    pub classes: i64,
    pub depth: i64,
    pub head_layers: usize,
    pub unimix: f64,
    pub reward_bins: i64,
    pub transition: Transition,
    pub slow: bool,
    pub slow_k: i64,
    pub slow_transition: Transition,
    /// The ego's measurements (speed, lane offset, heading error) in the embedding beside the camera.
    #[serde(default)]
    pub measurements: bool,
    /// With `measurements`, whether they include the privileged ones from `/sim/status` (lane offset, heading
    /// error, the radar's gap and closing speed) beside the ego's speed from odometry, which every car has. Off:
    /// the camera and the speed alone (the `camera` preset). Runs saved before the setting read all five.
    #[serde(default = "privileged_by_default")]
    pub privileged: bool,
    /// With `measurements`, the measurement decoder reconstructs all five, the privileged ones included, as
    /// training targets (the bags record them), whatever the encoder reads: the features then have to hold the
    /// lane geometry and the leader's gap and closing speed that the camera shows, which pixel reconstruction of a
    /// few hundred updates leaves out (MILE's world model decodes a privileged bird's-eye segmentation the same
    /// way). An actor that reads the reconstruction reads them as estimated from its camera and speed, never the
    /// status fields. Runs saved before the setting reconstruct what they read.
    #[serde(default)]
    pub privileged_targets: bool,
    /// With `measurements`, what the actor reads beside the features. Runs saved before the setting read them
    /// observed.
    #[serde(default = "ActorMeasurements::observed")]
    pub actor_measurements: ActorMeasurements,
    /// Each measurement's typical size (speed m/s, lane offset m, heading error rad, radar gap m, closing speed
    /// m/s), divided out before symlog. Runs saved before the setting read today's defaults.
    #[serde(default = "measurement_scales_before_the_setting")]
    pub measurement_scales: [f32; crate::model::world_model::MEASUREMENTS as usize],
    /// How camera pixels are scaled before the encoder, and so what the decoder reconstructs. Runs saved before
    /// the setting centred them.
    #[serde(default)]
    pub image_norm: ImageNorm,
}

fn privileged_by_default() -> bool {
    true
}

fn measurement_scales_before_the_setting() -> [f32; crate::model::world_model::MEASUREMENTS as usize] {
    [10.0, 1.0, 0.05, 20.0, 5.0]
}

/// The camera frame as the encoder reads it and the decoder reconstructs it (`nets::normalised_pixels`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageNorm {
    /// `pixel / 255 - 0.5`, DreamerV3's.
    #[default]
    Centred,
    /// Each frame's channels standardised over its own pixels, then scaled to a clear frame's spread: a light's
    /// colour (sunset is a per-channel gain) and haze's loss of contrast divide away, so a model trained in
    /// clear weather reads a weathered frame closer to what it learnt (on real far-camera frames, the mean
    /// distance from clear in units of a frame's spread falls from 0.85 to 0.33 in mid_rain_sunset and from 1.11
    /// to 0.29 in wet_cloudy_sunset). The latent no longer carries brightness; the reconstruction shows the
    /// standardised frame.
    PerFrame,
}

/// The measurements the actor reads beside the latent features (`WorldModel::actor_input`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActorMeasurements {
    /// The model's reconstruction at the features, on the road, in cloning and in imagination alike: a function of
    /// the model state, so imagination trains the actor on the inputs the road gives it.
    Reconstructed,
    /// The exact observed ones on the road and in cloning; imagination, which has no observation, reads the
    /// reconstruction. For a cloned privileged driver (the `cpu` preset): its lane keeping turns on centimetres
    /// that a few hundred updates do not make the latent carry (reconstructed, its round 0 returned 133, every
    /// episode ended early, against 631 observed).
    Observed,
}

impl ActorMeasurements {
    fn observed() -> Self {
        ActorMeasurements::Observed
    }
}

impl ModelConfig {
    /// How many of a step's measurements (`world_model::measurements_of`, speed first) the model reads.
    pub fn measurement_inputs(&self) -> i64 {
        match (self.measurements, self.privileged) {
            (false, _) => 0,
            (true, false) => 1,
            (true, true) => crate::model::world_model::MEASUREMENTS,
        }
    }

    /// How many of them (the first) the measurement decoder reconstructs.
    pub fn measurement_outputs(&self) -> i64 {
        if self.measurements && self.privileged_targets {
            crate::model::world_model::MEASUREMENTS
        } else {
            self.measurement_inputs()
        }
    }

    /// How many measurements the actor reads beside the features (`WorldModel::actor_input`).
    pub fn actor_measurement_inputs(&self) -> i64 {
        match self.actor_measurements {
            ActorMeasurements::Reconstructed => self.measurement_outputs(),
            ActorMeasurements::Observed => self.measurement_inputs(),
        }
    }

    /// The parameter count of the world model, actor and critics from the sizes alone, within a fifth (the weight
    /// matrices; norms and biases left out), so an oversized config is refused before it allocates.
    pub fn approximate_parameters(&self) -> f64 {
        let f = |v: i64| v.max(0) as f64;
        let (deter, hidden, latent, depth) =
            (f(self.deter), f(self.hidden), f(self.stoch) * f(self.classes), f(self.depth));
        let pixels = (f(self.image_size) / 16.0).powi(2);
        let embed = 8.0 * depth * pixels + if self.measurements { hidden } else { 0.0 };
        let features = deter + latent;
        let branch = |action_inputs: f64| {
            (latent + action_inputs) * hidden
                + (deter + 2.0 * hidden) * 3.0 * deter
                + (2.0 * deter + embed) * hidden
                + 2.0 * hidden * latent
        };
        let convs = 16.0 * (3.0 * depth + 42.0 * depth * depth);
        let head =
            |outputs: f64| features * hidden + f(self.head_layers as i64 - 1) * hidden * hidden + hidden * outputs;
        let slow = if self.slow { branch(f(self.action_dim) * f(self.slow_k)) } else { 0.0 };
        branch(f(self.action_dim))
            + slow
            + 2.0 * convs
            + features * 8.0 * depth * pixels
            + 3.0 * head(f(self.reward_bins))
            + head(2.0 * f(self.action_dim))
            + head(1.0)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossConfig {
    #[serde(rename = "dyn")]
    pub dynamics: f64,
    pub rep: f64,
    pub free_bits: f64,
    pub fast: f64,
    pub slow: f64,
    pub cross: f64,
    pub image: f64,
    pub reward: f64,
    pub cont: f64,
    pub slow_image: f64,
    /// Reconstruction of the measurements (with `model.measurements`).
    #[serde(default = "LossConfig::one")]
    pub measurements: f64,
    /// Behaviour cloning's loss inside the world model's (with `behavior.bc_weight`): the labels shape the
    /// representation too, end to end, as the camera students of privileged experts train (MILE, Roach's student).
    /// 0: DreamerV3's world model, which the actor's losses never reach.
    #[serde(default)]
    pub cloning: f64,
    /// Focal reconstruction: each pixel's squared error is weighted by its own (stop-gradient) error to this power,
    /// the weights normalised to mean 1 per image, so the few pixels the model blurs away (a car in a bird's-eye
    /// frame is 20 of 4096) pull as much as the road it already draws. 0: DreamerV3's plain squared error.
    #[serde(default)]
    pub image_focus: f64,
}

impl LossConfig {
    fn one() -> f64 {
        1.0
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CuriosityConfig {
    pub enabled: bool,
    pub scale: f64,
    pub decay: f64,
    /// What the branches' disagreement is measured on. Runs saved before the setting used Eq. 15's distance.
    #[serde(default = "CuriosityForm::legacy")]
    pub form: CuriosityForm,
}

/// The disagreement between the branches that curiosity reads (`model::returns` explains each).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CuriosityForm {
    /// The symmetric KL between the fast and the slow branch's priors over the latent of the same step, at the slow
    /// ticks: two predictions of one observation, in one space. The node divides it by its training mean.
    PriorKl,
    /// Eq. 15 as the paper writes it: the L2 distance between the two deterministic states (the `curiosity_l2`
    /// preset, for the ablation).
    DeterL2,
}

impl CuriosityForm {
    fn legacy() -> Self {
        CuriosityForm::DeterL2
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BehaviorConfig {
    pub enabled: bool,
    /// World-model updates before behaviour learning starts (pretraining on recorded driving).
    #[serde(default)]
    pub start_after: u64,
    /// Updates from `start_after` on in which only the critic and the return scale learn the imagined returns; the
    /// actor takes their gradient after. Started with the actor, a zero critic and a unit scale make the first
    /// advantages raw returns (tens, once pretraining has taught the reward head).
    #[serde(default)]
    pub critic_warmup: u64,
    #[serde(default = "BehaviorConfig::reinforce")]
    pub actor_grad: ActorGradient,
    /// Weight of behaviour cloning on demonstration steps in replay (0: DreamerV3's actor alone).
    #[serde(default)]
    pub bc_weight: f64,
    /// Cloning also imitates the privileged expert's label on the steps other drivers recorded (the learned
    /// one's, as in DAgger); off, it imitates the demonstration bags' steps only.
    #[serde(default = "BehaviorConfig::yes")]
    pub dagger: bool,
    /// The actor's standard deviation before training, in (0.1, 1).
    #[serde(default = "BehaviorConfig::dreamer_init_std")]
    pub init_std: f64,
    pub horizon: i64,
    pub gamma: f64,
    pub lambda: f64,
    pub entropy: f64,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub eps: f64,
    pub clip: f64,
    pub slow_critic_rate: f64,
    pub slow_critic_weight: f64,
    pub return_decay: f64,
    /// Weight of the critic's loss on the replayed sequences' lambda-returns (recorded rewards and terminations,
    /// bootstrapped with the imagined returns; DreamerV3 2024's `repval`, 0.3 there). 0: imagined returns only.
    #[serde(default)]
    pub replay_value: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub batch: usize,
    pub length: usize,
    pub lr: f64,
    pub eps: f64,
    pub clip: f64,
    pub steps: u64,
    pub log_every: u64,
    pub checkpoint_every: u64,
    pub seed: u64,
    /// Fraction of each batch's windows drawn to hold an episode's termination (a collision, leaving the road)
    /// instead of uniformly. Terminations are 1-2% of the steps, so under uniform replay the continue head sees
    /// too few collisions to learn them. 0 is DreamerV3's uniform replay (and runs saved before the setting).
    #[serde(default)]
    pub ending_fraction: f64,
}

impl BehaviorConfig {
    fn yes() -> bool {
        true
    }
    fn reinforce() -> ActorGradient {
        ActorGradient::Reinforce
    }
    /// DreamerV3's `0.9 sigmoid(s + 2) + 0.1` at `s = 0`.
    fn dreamer_init_std() -> f64 {
        0.9 / (1.0 + (-2.0f64).exp()) + 0.1
    }
}

fn preset(name: &str) -> Option<&'static str> {
    PRESETS.iter().find(|(n, _)| *n == name).map(|(_, text)| *text)
}

/// Deep-merges `over` into `base`: mappings merge key by key, anything else replaces.
fn merge(base: &mut Value, over: Value) {
    match (base, over) {
        (Value::Mapping(b), Value::Mapping(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(existing) => merge(existing, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

/// Why a config cannot be built: the layer, override or value at fault, in the user's words.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("unknown config {layer:?}: neither a preset ({presets}) nor a YAML file")]
    UnknownLayer { layer: String, presets: String },
    #[error("reading config {}: {source}", path.display())]
    Read { path: std::path::PathBuf, source: std::io::Error },
    #[error("{context}: {source}")]
    Yaml { context: String, source: serde_yaml::Error },
    #[error("override {0:?} must look like train.batch=8")]
    BadOverride(String),
    /// A value out of its range, e.g. `model.image_size 60 must be a multiple of 16`.
    #[error("{0}")]
    OutOfRange(String),
}

fn yaml(context: impl Into<String>) -> impl FnOnce(serde_yaml::Error) -> ConfigError {
    let context = context.into();
    move |source| ConfigError::Yaml { context, source }
}

fn read(path: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })
}

impl Config {
    /// Builds the config from presets or YAML paths (in order) and `key.path=value` overrides.
    pub fn resolve(layers: &[String], overrides: &[String]) -> Result<Config, ConfigError> {
        let mut value: Value =
            serde_yaml::from_str(preset("defaults").expect("defaults preset")).map_err(yaml("the defaults preset"))?;
        for layer in layers {
            let text = match preset(layer) {
                Some(text) => text.to_string(),
                None if Path::new(layer).is_file() => read(Path::new(layer))?,
                None => {
                    let presets = PRESETS.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ");
                    return Err(ConfigError::UnknownLayer { layer: layer.clone(), presets });
                }
            };
            let layer_value: Value = serde_yaml::from_str(&text).map_err(yaml(format!("parsing config {layer}")))?;
            merge(&mut value, layer_value);
        }
        Self::finish(value, overrides)
    }

    /// This config with `key.path=value` overrides applied (a resumed run's `--set`).
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Config, ConfigError> {
        Self::finish(serde_yaml::to_value(self).map_err(yaml("the run's config"))?, overrides)
    }

    fn finish(mut value: Value, overrides: &[String]) -> Result<Config, ConfigError> {
        for item in overrides {
            let (path, raw) = item.split_once('=').ok_or_else(|| ConfigError::BadOverride(item.clone()))?;
            let parsed: Value = serde_yaml::from_str(raw).map_err(yaml(format!("override {item:?}: bad value")))?;
            let mut nested = parsed;
            for key in path.rsplit('.') {
                let mut m = serde_yaml::Mapping::new();
                m.insert(Value::String(key.to_string()), nested);
                nested = Value::Mapping(m);
            }
            merge(&mut value, nested);
        }
        let config: Config = serde_yaml::from_value(value).map_err(yaml("invalid config"))?;
        config.validate()?;
        Ok(config)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let out_of_range = |message: String| Err(ConfigError::OutOfRange(message));
        let m = &self.model;
        if m.image_size % 16 != 0 || m.image_size < 16 {
            return out_of_range(format!(
                "model.image_size {} must be a multiple of 16 (four stride-2 stages)",
                m.image_size
            ));
        }
        for (name, v) in [
            ("deter", m.deter),
            ("hidden", m.hidden),
            ("stoch", m.stoch),
            ("classes", m.classes),
            ("depth", m.depth),
            ("slow_k", m.slow_k),
        ] {
            if v < 1 {
                return out_of_range(format!("model.{name} must be at least 1, got {v}"));
            }
        }
        if m.reward_bins < 3 {
            return out_of_range("model.reward_bins must be at least 3".into());
        }
        if !(self.action.max_steer > 0.0 && self.action.max_steer <= std::f64::consts::FRAC_PI_4) {
            return out_of_range(format!(
                "action.max_steer must be in (0, pi/4] rad (the car's physical limit), got {}",
                self.action.max_steer
            ));
        }
        if !(self.behavior.init_std > 0.1 && self.behavior.init_std < 1.0) {
            return out_of_range(format!(
                "behavior.init_std must be in (0.1, 1) (the actor's std range), got {}",
                self.behavior.init_std
            ));
        }
        if self.behavior.horizon < 2 {
            return out_of_range("behavior.horizon must be at least 2".into());
        }
        if self.train.batch == 0 || self.train.length < 2 {
            return out_of_range("train.batch must be at least 1 and train.length at least 2".into());
        }
        if !(0.0..=1.0).contains(&self.train.ending_fraction) {
            return out_of_range(format!("train.ending_fraction {} must be within [0, 1]", self.train.ending_fraction));
        }
        let parameters = m.approximate_parameters();
        if parameters > MAX_PARAMETERS {
            return out_of_range(format!(
                "the model would have about {parameters:.1e} parameters, more than {MAX_PARAMETERS:.0e}: check the \
                 model sizes"
            ));
        }
        Ok(())
    }

    pub fn to_yaml(&self) -> Result<String, ConfigError> {
        serde_yaml::to_string(self).map_err(yaml("writing the config"))
    }

    pub fn from_yaml_file(path: &Path) -> Result<Config, ConfigError> {
        let config: Config =
            serde_yaml::from_str(&read(path)?).map_err(yaml(format!("{}: invalid config", path.display())))?;
        config.validate()?;
        Ok(config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_parameter_estimate_is_within_a_fifth_of_the_built_model_and_refuses_huge_sizes() {
        let _rng = crate::test_support::hold_rng();
        for preset in ["debug", "cpu", "full", "single_scale", "small"] {
            let config = Config::resolve(&[preset.to_string()], &[]).unwrap();
            let vs = tch::nn::VarStore::new(tch::Device::Cpu);
            let _model = crate::model::world_model::WorldModel::new(&vs.root(), &config.model);
            let _behavior = crate::model::behavior::Behavior::new(&vs.root(), &config.model, &config.behavior);
            let built: usize = vs.variables().values().map(|t| t.numel()).sum();
            let ratio = config.model.approximate_parameters() / built as f64;
            assert!((0.8..1.2).contains(&ratio), "{preset}: estimate over built {ratio}");
        }
        let error = Config::resolve(&["cpu".into()], &["model.deter=99999".into()]).unwrap_err().to_string();
        assert!(error.contains("parameters"), "{error}");
    }

    #[test]
    fn presets_layer_in_order_and_overrides_come_last() {
        let c =
            Config::resolve(&["debug".into(), "no_cross".into()], &["train.batch=2".into(), "model.slow_k=8".into()])
                .unwrap();
        assert_eq!((c.model.deter, c.loss.cross, c.train.batch, c.model.slow_k), (32, 0.0, 2, 8));
        assert_eq!(c.loss.dynamics, 0.5, "untouched defaults stay");
    }

    #[test]
    fn every_preset_resolves() {
        for (name, _) in PRESETS {
            Config::resolve(&[name.to_string()], &[]).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
        let single = Config::resolve(&["single_scale".into()], &[]).unwrap();
        assert!(!single.model.slow && single.model.transition == Transition::Gru && !single.curiosity.enabled);
        assert_eq!(Config::resolve(&["fast_fast".into()], &[]).unwrap().model.slow_k, 1);
        let reward_only = Config::resolve(&["cpu".into(), "reward_only".into()], &[]).unwrap();
        assert_eq!(reward_only.behavior.bc_weight, 0.0, "no expert label over the cpu preset's cloning");
        assert_eq!(reward_only.model.actor_measurements, ActorMeasurements::Reconstructed);
        assert_eq!((reward_only.model.measurement_scales[3], reward_only.loss.measurements), (2.0, 10.0));
        assert_eq!(reward_only.train.ending_fraction, 0.25);
        let camera = Config::resolve(&["cpu".into(), "camera".into()], &[]).unwrap();
        assert!(camera.model.measurements && !camera.model.privileged && camera.model.privileged_targets);
        assert_eq!(
            (camera.model.measurement_inputs(), camera.model.actor_measurement_inputs(), camera.loss.measurements),
            (1, 5, 300.0)
        );
        let without = Config::resolve(&["cpu".into(), "camera".into(), "no_privileged_targets".into()], &[]).unwrap();
        assert_eq!((without.model.actor_measurement_inputs(), without.loss.measurements), (1, 1.0), "the speed alone");
        let cloning = Config::resolve(&["cpu".into(), "camera".into(), "cloning_only".into()], &[]).unwrap();
        assert!(cloning.behavior.bc_weight > 0.0 && cloning.behavior.critic_warmup >= 1_000_000_000);
        let pessimism = Config::resolve(&["cpu".into(), "reward_only".into(), "pessimism".into()], &[]).unwrap();
        assert!(pessimism.curiosity.enabled && pessimism.curiosity.scale < 0.0, "the disagreement is charged");
    }

    #[test]
    fn unknown_keys_and_presets_are_errors() {
        let err = Config::resolve(&[], &["model.deeper=3".into()]).unwrap_err();
        assert!(matches!(err, ConfigError::Yaml { .. }) && err.to_string().contains("unknown field `deeper`"), "{err}");
        let err = Config::resolve(&["huge".into()], &[]).unwrap_err();
        assert!(
            matches!(&err, ConfigError::UnknownLayer { layer, presets } if layer == "huge" && presets.contains("cpu"))
        );
        assert!(matches!(Config::resolve(&[], &["train.batch".into()]), Err(ConfigError::BadOverride(_))));
        let err = Config::resolve(&[], &["model.image_size=60".into()]).unwrap_err();
        assert!(matches!(&err, ConfigError::OutOfRange(m) if m.contains("multiple of 16")), "{err}");
        let err = Config::resolve(&[], &["train.ending_fraction=1.5".into()]).unwrap_err();
        assert!(matches!(&err, ConfigError::OutOfRange(m) if m.contains("within [0, 1]")), "{err}");
    }

    #[test]
    fn a_run_saved_before_the_measurement_scales_setting_reads_the_scales_it_was_trained_with() {
        let c = Config::resolve(&["cpu".into()], &["model.measurement_scales=[1, 2, 3, 4, 5]".into()]).unwrap();
        assert_eq!(c.model.measurement_scales, [1.0, 2.0, 3.0, 4.0, 5.0]);
        let mut saved: serde_yaml::Value = serde_yaml::from_str(&c.to_yaml().unwrap()).unwrap();
        saved["model"].as_mapping_mut().unwrap().remove("measurement_scales").expect("the key is saved");
        let old: Config = serde_yaml::from_value(saved).unwrap();
        assert_eq!(old.model.measurement_scales, [10.0, 1.0, 0.05, 20.0, 5.0]);
    }

    #[test]
    fn resolved_config_round_trips_through_yaml() {
        let c = Config::resolve(&["cpu".into()], &[]).unwrap();
        let back: Config = serde_yaml::from_str(&c.to_yaml().unwrap()).unwrap();
        assert_eq!(back, c);
    }
}
