# Sized so that one update takes well under a second on a 2-core CPU.
model: {deter: 128, hidden: 128, stoch: 16, classes: 16, depth: 8, head_layers: 1}
train: {batch: 8, length: 32, lr: 3.0e-4, steps: 5000, log_every: 10, checkpoint_every: 500}
