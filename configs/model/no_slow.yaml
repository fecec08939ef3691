# Table 4 ablation: no slow branch (so no cross-timescale loss and no curiosity); the fast branch keeps its residual.
model: {transition: residual, slow: false}
loss: {slow: 0.0, cross: 0.0, slow_image: 0.0}
curiosity: {enabled: false}
