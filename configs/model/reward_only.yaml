# Learning from reward alone (DreamerV3's regime): no expert label anywhere in training (bc_weight 0); the actor
# reads the measurements as the world model reconstructs them, in imagination and on the road alike. Combine with a
# size preset: --configs cpu,reward_only.
behavior: {bc_weight: 0.0}
model: {actor_measurements: reconstructed}
