# DreamerV3 "small" (2023): deter 512, hidden 512, 32x32 latents, depth 32, batch 16 x 64.
model: {deter: 512, hidden: 512, stoch: 32, classes: 32, depth: 32, head_layers: 2}
train: {batch: 16, length: 64}
