# The camera student: the world model and the actor read the camera and the ego's own speed (odometry, which
# every car has), none of the privileged lane offset, heading error or radar of /sim/status; the expert's label
# (DAgger) is the only privileged thing it is told, and nothing privileged reaches the road.
# The measurement decoder reconstructs all five measurements, the privileged ones as training targets from the bags
# (like the label), so that the features hold the lane and the car ahead that the camera shows; the actor reads
# those reconstructions, made from the camera and the speed, as imagination does.
# The measurements weigh 300: at 1 their symlog error (about 0.3 a step) is lost beside the image's (about 250), and
# the head, trained on 28500 frames, reconstructed a held-out bag's radar gap worse than its mean (eval-wm's probes,
# R^2 -0.16); at 300 it explained 0.74 of it, the lane offset 0.74 and the heading 0.78, for 6% more image error
# (README "What the camera student cannot see"). configs/model/no_privileged_targets.yaml is the run without them.
# Combine with a size preset: --configs cpu,camera.
model: {measurements: true, privileged: false, privileged_targets: true, actor_measurements: reconstructed}
loss: {measurements: 300.0}
