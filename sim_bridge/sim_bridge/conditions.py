"""Visual driving conditions: stand-ins for the six CARLA weathers of the SF-RSSM paper's Table 1, applied by the
bridge to the bird's-eye camera of either backend, so that robustness to weather can be studied with simulators that
have none. Each weather is a mix of four small image effects (lighting, cloud, wet road, rain) on the RGB frame;
everything is pure numpy and deterministic in (seed, step), so an episode replays bit for bit.
"""
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

CONDITIONS = ("default", "hard_rain_noon", "mid_rain_sunset", "wet_cloudy_noon", "wet_cloudy_sunset", "variable")
# Not one of Table 1's six but a condition to train under (domain randomisation): every episode draws its own fixed
# weather, each effect's strength uniform in [0, 1], and a share of episodes stay clear so the default is seen too.
RANDOMIZED = "randomized"
BRIDGE_CONDITIONS = (*CONDITIONS, RANDOMIZED)
RANDOMIZED_CLEAR_SHARE = 0.25


def _rgb(r, g, b):
    """A colour shaped (3, 1, 1): the effects work on (3, H, W) channel planes, so that per-pixel masks broadcast
    over whole rows instead of over a length-3 last axis, which numpy does several times slower."""
    return np.array([r, g, b], np.float32)[:, None, None]


# Sunset light: warmer (blue falls off most) and about 15% darker overall.
SUNSET_GAIN = _rgb(0.95, 0.75, 0.55) * 0.85
LUMA = _rgb(0.299, 0.587, 0.114)
ROAD_GREY = 90.0  # asphalt in the renderers is about (90, 90, 90)
PUDDLE_SKY = _rgb(185, 192, 205)  # what a puddle reflects: an overcast sky
HAZE_GREY = _rgb(150, 152, 158)
STREAK_WHITE = _rgb(215, 220, 230)
PUDDLES = 5
STREAKS_PER_PIXEL = 1 / 60  # at rain intensity 1: about 68 streaks on a 64x64 frame
# Period range of the variable weather's cycles, in ticks: slow enough to read as weather, and no shorter than a
# default episode (150 ticks, 30 s at 5 Hz), so the weather never comes back round to where it began within one.
CYCLE_STEPS = (150, 250)


@dataclass(frozen=True)
class Weather:
    """Strength of each effect in [0, 1]; sun 0 is noon, 1 is sunset."""
    sun: float = 0.0
    cloud: float = 0.0
    wetness: float = 0.0
    rain: float = 0.0


# No effect at all: the frame passes through as a copy (the default, and a share of the randomized episodes).
CLEAR = Weather()
WEATHERS = {
    "default": CLEAR,
    "hard_rain_noon": Weather(sun=0.0, cloud=0.8, wetness=1.0, rain=1.0),
    "mid_rain_sunset": Weather(sun=1.0, cloud=0.5, wetness=0.6, rain=0.45),
    "wet_cloudy_noon": Weather(sun=0.0, cloud=0.7, wetness=0.8),
    "wet_cloudy_sunset": Weather(sun=1.0, cloud=0.7, wetness=0.8),
}


@dataclass(frozen=True)
class _Episode:
    """What stays fixed through an episode: the puddle layout (in units of the frame) and the variable weather's
    rain and sun cycles."""
    puddle_yx: np.ndarray  # (PUDDLES, 2), fractions of height and width
    puddle_radius: np.ndarray  # (PUDDLES,), fractions of the shorter side
    rain_omega: float
    rain_phase: float
    sun_omega: float
    sun_phase: float


@lru_cache(maxsize=16)
def _episode(seed):
    """Draws the episode's fixed layout from the seed alone. The key [seed, 0, 1] can never equal a frame's
    [seed, step] (which SeedSequence pads with zeros), so episode and per-frame randomness stay independent."""
    rng = np.random.default_rng([seed, 0, 1])
    return _Episode(puddle_yx=rng.uniform(0, 1, (PUDDLES, 2)), puddle_radius=rng.uniform(0.04, 0.1, PUDDLES),
                    rain_omega=2 * np.pi / rng.uniform(*CYCLE_STEPS), rain_phase=rng.uniform(0, 2 * np.pi),
                    sun_omega=2 * np.pi / rng.uniform(*CYCLE_STEPS), sun_phase=rng.uniform(0, 2 * np.pi))


@lru_cache(maxsize=16)
def _puddle_field(seed, h, w):
    """(h, w) puddle strength in [0, 1]: soft Gaussian blobs, cached since it is the same every tick."""
    ep = _episode(seed)
    r = (ep.puddle_radius * min(h, w))[:, None]
    gy = np.exp(-0.5 * ((np.arange(h) - ep.puddle_yx[:, :1] * h) / r) ** 2)  # (PUDDLES, h), separable in y and x
    gx = np.exp(-0.5 * ((np.arange(w) - ep.puddle_yx[:, 1:] * w) / r) ** 2)
    field = (gy[:, :, None] * gx[:, None, :]).max(axis=0).astype(np.float32)
    field.setflags(write=False)
    return field


def _variable_weather(seed, step):
    """The variable condition's weather at this tick: rain follows a slow seeded cycle, the road's wetness lags it
    by a quarter period (it dries after the rain stops), and the sun drifts between noon and sunset on its own
    cycle. With rain and wetness in quadrature, one of them is always changing fast when the other turns."""
    ep = _episode(seed)
    rain_angle = ep.rain_omega * step + ep.rain_phase
    rain = 0.5 - 0.5 * np.cos(rain_angle)
    # Python floats, so that the float32 image is never promoted to float64 by a numpy scalar.
    return Weather(sun=float(0.5 - 0.5 * np.cos(ep.sun_omega * step + ep.sun_phase)),
                   cloud=float(0.2 + 0.6 * rain), wetness=float(0.5 - 0.5 * np.cos(rain_angle - np.pi / 2)),
                   rain=float(rain))


@lru_cache(maxsize=16)
def _randomized_weather(seed):
    """The randomized condition's weather of the episode `seed`, from a key of its own ([seed, 0, 2]), so that it
    is independent of the puddles and of the per-frame rain."""
    rng = np.random.default_rng([seed, 0, 2])
    if rng.uniform() < RANDOMIZED_CLEAR_SHARE:
        return CLEAR
    sun, cloud, wetness, rain = (float(x) for x in rng.uniform(0, 1, 4))
    return Weather(sun=sun, cloud=cloud, wetness=wetness, rain=rain)


def _luma(img):
    """(H, W) brightness of (3, H, W) planes."""
    return (img * LUMA).sum(axis=0)


def _wet_road(img, wetness, puddles):
    """Darkens the asphalt (grey, road-coloured pixels; markings, grass and cars keep their colour) and adds
    bright puddles that reflect the sky where the puddle field meets the road."""
    r, g, b = img
    sat = np.maximum(np.maximum(r, g), b) - np.minimum(np.minimum(r, g), b)
    road = np.clip(1 - sat / 24, 0, 1) * np.clip(1 - np.abs(_luma(img) - ROAD_GREY) / 40, 0, 1)
    img = img * (1 - 0.35 * wetness * road)
    return img + (PUDDLE_SKY - img) * (0.6 * wetness * road * puddles)


def _cloud(img, amount):
    """Overcast light: colours desaturate toward grey, contrast falls toward the frame's mean, a little darker."""
    lum = _luma(img)
    img = img + (lum - img) * (0.6 * amount)
    mean = lum.mean()
    return (mean + (img - mean) * (1 - 0.4 * amount)) * (1 - 0.1 * amount)


def _box_blur(img):
    """3x3 box blur (edges repeated), done separably with shifted in-place sums, which beat np.pad here."""
    rows = img.copy()
    rows[:, 1:] += img[:, :-1]
    rows[:, :-1] += img[:, 1:]
    rows[:, 0] += img[:, 0]
    rows[:, -1] += img[:, -1]
    out = rows.copy()
    out[:, :, 1:] += rows[:, :, :-1]
    out[:, :, :-1] += rows[:, :, 1:]
    out[:, :, 0] += rows[:, :, 0]
    out[:, :, -1] += rows[:, :, -1]
    return out / 9


def _rain(img, intensity, rng):
    """Falling rain: a slight blur and a grey haze (both scale with intensity), then thin bright streaks slanted
    by the wind, their number proportional to intensity and their positions new every tick."""
    img = img + (_box_blur(img) - img) * intensity
    img = img + (HAZE_GREY - img) * (0.4 * intensity)
    h, w = img.shape[1:]
    n = int(round(intensity * STREAKS_PER_PIXEL * h * w))
    length = max(2, round(min(h, w) / 16))
    k = np.arange(length)
    ys = (rng.integers(0, h, n)[:, None] + k) % h  # wrapping round the edges keeps the cover uniform
    xs = (rng.integers(0, w, n)[:, None] + k // 2) % w
    img[:, ys, xs] += (STREAK_WHITE - img[:, ys, xs]) * 0.7
    return img


def _lighting(img, sun):
    """Sun position: neutral at noon (sun 0), warm and darker at sunset (sun 1), linear in between."""
    return img * (1 + (SUNSET_GAIN - 1) * sun)


def _render(frame, weather, seed, step):
    """Applies the effects in physical order: the wet road under cloud light, rain in the air, all of it lit by
    the sun."""
    img = np.ascontiguousarray(frame.transpose(2, 0, 1), np.float32)
    if weather.wetness > 0:
        img = _wet_road(img, weather.wetness, _puddle_field(seed, *frame.shape[:2]))
    if weather.cloud > 0:
        img = _cloud(img, weather.cloud)
    if weather.rain > 0:
        img = _rain(img, weather.rain, np.random.default_rng([seed, step]))
    if weather.sun > 0:
        img = _lighting(img, weather.sun)
    return np.ascontiguousarray(np.clip(img + 0.5, 0, 255).astype(np.uint8).transpose(1, 2, 0))


class Condition:
    """One named driving condition; apply() gives the camera frame as seen in that weather."""

    def __init__(self, name: str):
        if name not in BRIDGE_CONDITIONS:
            raise ValueError(f"unknown condition {name!r}; available: {', '.join(BRIDGE_CONDITIONS)}")
        self.name = name

    def apply(self, frame: np.ndarray, seed: int, step: int) -> np.ndarray:
        """A new (H, W, 3) uint8 frame; the same (frame, seed, step) always gives the same output. seed is the
        episode's seed (fixes puddles and the variable cycles), step the tick within it (rain streaks)."""
        frame = np.asarray(frame)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"expected an (H, W, 3) uint8 frame, got {frame.dtype} {frame.shape}")
        if self.name == "variable":
            weather = _variable_weather(seed, step)
        elif self.name == RANDOMIZED:
            weather = _randomized_weather(seed)
        else:
            weather = WEATHERS[self.name]
        return frame.copy() if weather == CLEAR else _render(frame, weather, seed, step)
