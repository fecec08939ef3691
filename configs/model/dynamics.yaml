# The actor learns by backpropagating the normalised lambda-returns through the imagined dynamics (DreamerV3 2023's
# choice for continuous actions) instead of REINFORCE; combine with a size preset: --configs cpu,dynamics.
behavior: {actor_grad: dynamics}
