"""The bridge's configuration, validated up front so a bad value fails with one clear line."""
from dataclasses import dataclass, field, fields

HIGHWAY_SCENARIOS = ("highway-v0", "highway-fast-v0", "merge-v0")
MIN_IMAGE_SIDE, MAX_IMAGE_SIDE = 16, 512


class ConfigError(ValueError):
    """A configuration value that cannot work; the message says which and why."""


@dataclass
class BridgeConfig:
    backend: str = "highway"
    scenario: str = "highway-fast-v0"
    seed: int = 0
    # Ticks per episode before the time limit (is_last, not terminal).
    episode_steps: int = 150
    # highway-env's vehicles_density (traffic per lane length) and vehicles_count.
    density: float = 1.0
    vehicles: int = 20
    policy_hz: float = 5.0
    image_width: int = 64
    image_height: int = 64
    # Metres per pixel inverse: highway-env's `scaling` (pixels per metre) for the top-down camera.
    pixels_per_metre: float = 2.0
    role: str = "ego"
    lockstep: bool = True
    command_timeout_s: float = 1.0
    # Free-running tick rate multiplier: 1.0 steps at policy_hz in wall-clock time.
    realtime_factor: float = 1.0
    # Stop after this many ticks (0 = run until interrupted) or episodes (0 = unlimited).
    max_steps: int = 0
    max_episodes: int = 0
    wait_for_node_s: float = 30.0
    summary: str = ""
    # Write the applied "accel steer" of every tick here (benchmarks replay it without ROS).
    controls_log: str = ""
    # Save every published tick (image, reward, flags, applied controls) to this .npz (tests compare bags with it).
    dump_steps: str = ""
    extra: dict = field(default_factory=dict)

    def validate(self):
        if self.backend != "highway":
            raise ConfigError(f"unknown backend {self.backend!r}; available: highway")
        if self.scenario not in HIGHWAY_SCENARIOS:
            raise ConfigError(f"unknown scenario {self.scenario!r}; available: {', '.join(HIGHWAY_SCENARIOS)}")
        for name in ("image_width", "image_height"):
            side = getattr(self, name)
            if not MIN_IMAGE_SIDE <= side <= MAX_IMAGE_SIDE:
                raise ConfigError(
                    f"{name.replace('_', ' ')} {side} is impossible: it must be between {MIN_IMAGE_SIDE} and "
                    f"{MAX_IMAGE_SIDE} pixels (larger frames are silently lost by DDS)")
        positive = ("episode_steps", "policy_hz", "command_timeout_s", "realtime_factor", "pixels_per_metre")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if self.density < 0 or self.vehicles < 0:
            raise ConfigError(f"traffic must be non-negative, got density {self.density}, vehicles {self.vehicles}")
        if not self.role.isidentifier():
            raise ConfigError(f"role {self.role!r} must be a plain ROS name segment (letters, digits, _)")
        return self

    @classmethod
    def field_names(cls):
        return [f.name for f in fields(cls) if f.name != "extra"]
