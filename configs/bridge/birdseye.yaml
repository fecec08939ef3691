# Only the camera: the heading-up bird's-eye renderer on highway-env too (the SUMO backend always has it), for
# benchmarks that pass one bridge config to every scenario (benchmarks/driving.py --bridge-config).
birdseye: true
