# The full SF-RSSM: residual fast branch, slow branch every 4 steps, cross-timescale loss, curiosity.
model: {transition: residual, slow: true, slow_k: 4}
loss: {cross: 0.1}
curiosity: {enabled: true}
