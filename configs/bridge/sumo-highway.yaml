# SUMO's motorway with an on-ramp (libsumo), the bird's-eye camera at 2 px/m, the CARLA-style reward with its weights.
backend: sumo
scenario: highway-ramp
condition: default
episode_steps: 150
density: 1.0
policy_hz: 5.0
image_width: 64
image_height: 64
pixels_per_metre: 2.0
spawn_clearance_m: 10.0
reward: carla
reward_progress_weight: 1.0
reward_impulse_weight: 0.0001
reward_steer_weight: 1.0
