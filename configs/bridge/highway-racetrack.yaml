# highway-env's racetrack-v0: a curved 2-lane circuit of about 350 m (arcs of 15-30 m radius) at 10 m/s, up to
# `vehicles` other cars (a random number of them, at least 20 m apart), 5 ticks per sim second, 30 s episodes,
# a 64x64 top-down rgb8 camera at 2 px/m centred on the ego.
backend: highway
scenario: racetrack-v0
episode_steps: 150
vehicles: 10
policy_hz: 5.0
image_width: 64
image_height: 64
pixels_per_metre: 2.0
