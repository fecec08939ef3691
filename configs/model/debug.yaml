# Runs the whole loop on a CPU in seconds.
model: {deter: 32, hidden: 32, stoch: 4, classes: 4, depth: 4, head_layers: 1, reward_bins: 31}
train: {batch: 4, length: 16, lr: 1.0e-3, steps: 40, log_every: 5, checkpoint_every: 20}
behavior: {horizon: 5}
