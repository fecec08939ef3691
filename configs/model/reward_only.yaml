# Learning from reward alone (DreamerV3's regime): no expert label anywhere in training (bc_weight 0); the actor
# reads the measurements as the world model reconstructs them, in imagination and on the road alike. Combine with a
# size preset: --configs cpu,reward_only.
# So that the model sees collisions, which only the continue head can charge (a crash ends the episode): the radar
# gap at a 2 m scale (contact and the tick before it apart in symlog space), ten times the measurements'
# reconstruction (beside the image's 12288 values the features otherwise drop the gap), and a quarter of each
# batch's windows around an episode's end (README "The world model does not see collisions").
behavior: {bc_weight: 0.0}
model: {actor_measurements: reconstructed, measurement_scales: [10.0, 1.0, 0.05, 2.0, 5.0]}
loss: {measurements: 10.0}
train: {ending_fraction: 0.25}
