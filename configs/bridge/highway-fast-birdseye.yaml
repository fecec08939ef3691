# highway-fast-v0 as configs/bridge/highway-fast.yaml, seen through the heading-up bird's-eye camera (the SUMO
# backend's renderer): the road turns with the ego, so a heading error tilts every lane line across the frame.
backend: highway
scenario: highway-fast-v0
episode_steps: 150
density: 1.0
vehicles: 20
policy_hz: 5.0
image_width: 64
image_height: 64
pixels_per_metre: 2.0
birdseye: true
