# The far heading-up camera of birdseye-far.yaml under the variable weather: rain, wet road, cloud and sun drift on
# seeded cycles of 150-250 ticks, so that a camera student trained through it meets every mix of the four effects
# (README "The camera student across the six conditions").
birdseye: true
birdseye_forward_ppm: 1.0
birdseye_ego_row: 0.85
condition: variable
