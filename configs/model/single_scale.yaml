# Plain DreamerV3: one branch with DreamerV3's convex GRU update, no slow branch, no curiosity.
model: {transition: gru, slow: false}
loss: {slow: 0.0, cross: 0.0, slow_image: 0.0}
curiosity: {enabled: false}
