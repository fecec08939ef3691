# The imagination ablation (issue 32's imagination_gain): imagination runs and the critic learns its returns, but
# the actor never takes the imagined gradient, so it learns by cloning alone at the same updates and cost as the
# run it is compared with. Combine with a preset that clones: --configs cpu,camera,cloning_only.
behavior: {critic_warmup: 1000000000}
