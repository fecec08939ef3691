# Table 4 ablation: both branches, no cross-timescale loss.
loss: {cross: 0.0}
