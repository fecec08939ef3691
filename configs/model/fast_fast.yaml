# Figure 4 variant: two branches both at k = 1 (the "slow" branch ticks every step).
model: {slow: true, slow_k: 1}
