# Sized so that one update takes well under a second on a 2-core CPU.
# The measurements give the small model the lane geometry that 64x64 pixels at 2 px/m show only as a pixel or two;
# the actor reads them exact, as observed (a cloned privileged driver; the camera preset reads reconstructions).
model: {deter: 128, hidden: 128, stoch: 16, classes: 16, depth: 8, head_layers: 1, measurements: true,
        actor_measurements: observed}
train: {batch: 8, length: 32, lr: 3.0e-4, steps: 5000, log_every: 10, checkpoint_every: 500}
# A CPU budget is hundreds to thousands of updates, not DreamerV3's 10^5-10^6: the actor and critic take larger
# steps (3e-4, ten times DreamerV3's), and the actor starts with a smaller spread (0.3 of the action range) so the
# cars it collects with stay on the road long enough to show the world model what driving looks like.
# Behaviour cloning of demonstration bags in replay (weight 1) bootstraps the actor from recorded driving: a few
# hundred imagined-return updates cannot find lane keeping from pixels alone.
behavior: {actor_lr: 3.0e-4, critic_lr: 3.0e-4, init_std: 0.3, bc_weight: 1.0}
