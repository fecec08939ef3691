# The camera student without the privileged training targets (over the camera preset: --configs cpu,camera,
# no_privileged_targets): its measurement decoder reconstructs the speed alone, at the default weight, as the camera
# preset did before 2026-12-25; the ablation that says what the targets add.
model: {privileged_targets: false}
loss: {measurements: 1.0}
