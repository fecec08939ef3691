# Every setting of the world model and its training, with DreamerV3 (2023) values where it has them.
# Presets (the other files here) override parts of this; `--set a.b=value` overrides after them.
action:
  # The steering angle [rad] of a normalised steer of 1: the same for every policy, so bags stay comparable.
  # 0.1 rad on highways (lane keeping needs about 0.01 rad, and the actor's std floor is 0.1 of the range);
  # urban corners need more: the `wide_steer` preset (urban grid, racetrack) sets 0.6.
  max_steer: 0.1
model:
  image_size: 64
  action_dim: 2
  deter: 512
  hidden: 512
  stoch: 32
  classes: 32
  depth: 32
  head_layers: 2
  unimix: 0.01
  reward_bins: 255
  # Fast branch transition: residual (SF-RSSM), no_residual (ablation), gru (DreamerV3).
  transition: residual
  # The slow branch and how often it ticks (steps, counted from the episode start).
  slow: true
  slow_k: 4
  slow_transition: gru
  # The ego's speed, lane offset and heading error (odometry and /sim/status) in the embedding beside the camera,
  # with a head that reconstructs them. Off: the camera alone, as in the paper.
  measurements: false
  # With measurements: also the privileged lane offset, heading error and radar of /sim/status (true), or the
  # ego's speed from odometry alone (false: what any car has; the `camera` preset).
  privileged: true
  # With measurements, what the actor reads beside the features: their reconstruction by the model
  # (reconstructed: on the road, in cloning and in imagination alike), or the observed ones on the road and in
  # cloning (observed: imagination, which has none, then reads the reconstruction).
  actor_measurements: reconstructed
  # Each measurement's typical size, divided out before symlog so all weigh alike in the reconstruction loss:
  # 10 m/s of speed, a metre of lane offset, 0.05 rad of heading error (lane keeping lives in hundredths of a
  # radian, which would otherwise be lost under the speed's error), a 20 m radar gap and 5 m/s of closing speed.
  # A 2 m gap, which tells a collision's gap of 0 from the tick before it (1-3 m; 0.07 apart at 20 m in symlog
  # space), left the continue head nearly as blind to collisions (0.86 against 0.96 at held-out ones) and drove
  # worse (README "Behaviour and driving").
  measurement_scales: [10.0, 1.0, 0.05, 20.0, 5.0]
  # Camera pixels as the encoder reads them and the decoder reconstructs them: centred (pixel / 255 - 0.5,
  # DreamerV3's) or per_frame (each frame's channels standardised over its pixels: a light's colour and haze's
  # contrast divide away).
  image_norm: centred
loss:
  # Weights inside each KL pair (DreamerV3 2023: dyn 0.5, rep 0.1; 2024 uses dyn 1.0).
  dyn: 0.5
  rep: 0.1
  free_bits: 1.0
  # Eq. 14: L_fast + L_slow + L_cross replace DreamerV3's KL term.
  fast: 1.0
  slow: 1.0
  cross: 0.1
  image: 1.0
  reward: 1.0
  cont: 1.0
  # Reconstruction from the slow branch's features at its ticks (what gives the slow state content).
  slow_image: 1.0
  # Reconstruction of the measurements (symlog squared error), with model.measurements.
  measurements: 1.0
  # Behaviour cloning's negative log-likelihood inside the world model's loss (the end_to_end preset); 0: the
  # actor's losses never reach the world model, as in DreamerV3.
  cloning: 0.0
  # Focal reconstruction: each pixel's squared error weighted by its own error to this power (normalised to mean 1
  # per frame), for the few pixels a car takes in a bird's-eye frame; 0: plain squared error. Off: at 1 and 2 the
  # development world model reconstructed worse and still drew no car (README "What the camera student cannot see").
  image_focus: 0.0
curiosity:
  # Eq. 15-16, used by behaviour learning: r_i = scale exp(-decay t) D (r_e_max / r_i_max), D the branches'
  # disagreement (enabled: false drops the reward; the node still publishes the novelty).
  enabled: true
  scale: 0.1
  decay: 1.0e-6
  # D: prior_kl, the symmetric KL between the fast and the slow prior over the same step's latent at the slow ticks
  # (the node publishes it over its training mean: about 1 on familiar scenes); deter_l2, Eq. 15's
  # ||h_slow - h_fast|| (the curiosity_l2 preset).
  form: prior_kl
train:
  batch: 16
  length: 64
  lr: 1.0e-4
  eps: 1.0e-8
  clip: 1000.0
  steps: 10000
  log_every: 10
  checkpoint_every: 1000
  seed: 0
  # Fraction of each batch's windows drawn to hold an episode's termination (collisions are 1-2% of the steps);
  # 0: DreamerV3's uniform replay.
  ending_fraction: 0.0
behavior:
  # Actor-critic in imagination after every world-model update (off: world model only).
  enabled: true
  # World-model updates before behaviour learning starts (0: from the first update).
  start_after: 0
  # Updates from start_after on in which the critic and the return scale learn before the actor takes the imagined
  # gradient (a zero critic and a unit scale would hand it raw returns as advantages).
  critic_warmup: 100
  # reinforce (DreamerV3 2024) or dynamics (backpropagation through the imagined dynamics, DreamerV3 2023).
  actor_grad: reinforce
  # Behaviour cloning of demonstration steps in replay (bags recorded by the lane keeper or the expert), added to
  # the actor loss with this weight. 0 is DreamerV3's actor alone.
  bc_weight: 0.0
  # Cloning also imitates the expert's label (in /sim/status) on the learned driver's own steps (DAgger); off,
  # only the demonstration bags' steps.
  dagger: true
  # The actor's initial std; DreamerV3's 0.9 sigmoid(s + 2) + 0.1 at s = 0.
  init_std: 0.8927
  horizon: 15
  gamma: 0.997
  lambda: 0.95
  entropy: 3.0e-4
  actor_lr: 3.0e-5
  critic_lr: 3.0e-5
  eps: 1.0e-5
  clip: 100.0
  slow_critic_rate: 0.02
  slow_critic_weight: 1.0
  return_decay: 0.99
  # The critic also learns the recorded returns of the replayed sequences at this weight (DreamerV3 2024's repval,
  # 0.3 there; the replay_value preset); 0: imagined returns alone.
  replay_value: 0.0
