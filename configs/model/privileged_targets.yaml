# The camera student's world model learns to reconstruct the privileged measurements it does not read (lane
# offset, heading error, the radar's gap and closing speed: training targets from the bags, like the expert's
# label), so that its features hold the lane and the car ahead; its actor reads those reconstructions, made from
# the camera and the speed. Combine over the camera preset: --configs cpu,camera,privileged_targets.
model: {privileged_targets: true}
