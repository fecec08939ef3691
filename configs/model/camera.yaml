# The camera student: the world model and the actor read the camera and the ego's own speed (odometry, which
# every car has), none of the privileged lane offset, heading error or radar of /sim/status; the expert's label
# (DAgger) is the only privileged thing in training, and nothing privileged reaches the road.
# The actor reads the model's reconstruction of the speed, as imagination does. Combine with a size preset:
# --configs cpu,camera.
model: {measurements: true, privileged: false, actor_measurements: reconstructed}
