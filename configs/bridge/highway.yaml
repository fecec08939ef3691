# highway-v0: 4 lanes, 50 cars, 15 Hz physics with 3 sim steps per tick, 40 s episodes. Slower than highway-fast.
backend: highway
scenario: highway-v0
episode_steps: 200
density: 1.0
vehicles: 50
policy_hz: 5.0
image_width: 64
image_height: 64
pixels_per_metre: 2.0
