# Pessimism instead of curiosity, for learning from reward alone (over reward_only): the fast and slow priors'
# disagreement, which reads about 3.4x on scenes the model has not seen (BENCHMARKS.md curiosity_novelty), is
# charged instead of paid, as offline model-based RL charges model uncertainty (MOPO, Yu et al. 2020), so that the
# actor does not learn to drive where the world model has no data and its imagined returns are guesses (README
# "Why a round that crashes is followed by one that crawls"). At most 0.3 of the largest extrinsic reward a step.
curiosity: {scale: -0.3}
