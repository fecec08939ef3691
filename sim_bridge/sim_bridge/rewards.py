"""The selectable rewards. highway-env's own comes from the environment; the CARLA-style one is computed here.

The CARLA reward of the Dreamer family (DreamerV3's and SF-RSSM's CARLA setups) pays the distance driven along
the lane and charges collisions and steering: r = w_p (v . u_lane) dt - w_i impulse - w_s |steer|.
"""
from dataclasses import dataclass, replace


@dataclass(frozen=True)
class CarlaReward:
    progress_weight: float = 1.0
    impulse_weight: float = 1e-4
    steer_weight: float = 1.0

    @classmethod
    def from_config(cls, config):
        return cls(config.reward_progress_weight, config.reward_impulse_weight, config.reward_steer_weight)

    def __call__(self, progress, collision_impulse, steer):
        """`progress` [m along the lane this tick], `collision_impulse` [N s], `steer` normalised to [-1, 1]."""
        return (self.progress_weight * progress - self.impulse_weight * collision_impulse
                - self.steer_weight * abs(steer))


def rewarder(config, limits):
    """A function (state, steer [rad]) -> state with the configured reward; highway-env's is left as it is."""
    if config.reward == "highway":
        return lambda state, steer: state
    carla = CarlaReward.from_config(config)
    return lambda state, steer: replace(
        state, reward=carla(state.progress, state.collision_impulse, steer / limits.max_steer))
