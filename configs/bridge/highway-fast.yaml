# The embedded default scenario (scripts/run.sh): highway-fast-v0, 3 lanes, 20 cars, 5 ticks per sim second,
# 30 s episodes, a 64x64 top-down rgb8 camera at 2 px/m.
backend: highway
scenario: highway-fast-v0
episode_steps: 150
density: 1.0
vehicles: 20
policy_hz: 5.0
image_width: 64
image_height: 64
pixels_per_metre: 2.0
