# The camera student's world model learns to reconstruct the privileged measurements it does not read (lane
# offset, heading error, the radar's gap and closing speed: training targets from the bags, like the expert's
# label), so that its features hold the lane and the car ahead; its actor reads those reconstructions, made from
# the camera and the speed. Combine over the camera preset: --configs cpu,camera,privileged_targets.
# The measurements weigh 300: at 1 their symlog error (about 0.3 a step) is lost beside the image's (about 250), and
# the head, trained on 28500 frames, reconstructed a held-out bag's radar gap worse than its mean (eval-wm's probes,
# R^2 -0.16); at 300 it explained 0.74 of it, the lane offset 0.74 and the heading 0.78, for 6% more image error
# (README "What the camera student cannot see").
model: {privileged_targets: true}
loss: {measurements: 300.0}
