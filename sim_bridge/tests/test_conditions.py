from pathlib import Path

import numpy as np
import pytest
import yaml
from sim_bridge.backends import make_backend
from sim_bridge.conditions import BRIDGE_CONDITIONS, CONDITIONS, RANDOMIZED, Condition
from sim_bridge.config import BridgeConfig

WEATHERS = [c for c in CONDITIONS if c != "default"]
SEEDS = range(10)


def birds_eye_frame(h=64, w=64):
    """A synthetic bird's-eye camera frame: green-grey verge, a grey road band with dashed white lane markings
    and a few coloured cars."""
    frame = np.empty((h, w, 3), np.uint8)
    frame[:] = (96, 112, 88)
    top, bottom = h * 5 // 16, h * 11 // 16
    frame[top:bottom] = (90, 90, 90)
    for lane_line in (top + (bottom - top) // 3, top + 2 * (bottom - top) // 3):
        for x in range(0, w, 8):
            frame[lane_line, x:x + 4] = (240, 240, 240)
    cars = [((top + 2, w // 2 - 4), (60, 200, 60)), ((bottom - 8, w // 5), (230, 200, 40)),
            ((top + 2, w * 3 // 4), (40, 90, 220))]
    for (y, x), colour in cars:
        frame[y:y + 5, x:x + 9] = colour
    return frame


def mean_abs_diff(a, b):
    return np.abs(a.astype(np.int16) - b.astype(np.int16)).mean()


@pytest.fixture(scope="module")
def student_frame():
    """A real highway-fast-v0 frame through the far heading-up camera the camera students learn from
    (configs/bridge/birdseye-far.yaml), a few ticks in."""
    config = yaml.safe_load((Path(__file__).parents[2] / "configs/bridge/birdseye-far.yaml").read_text())
    backend = make_backend(BridgeConfig(**config, scenario="highway-fast-v0"))
    backend.reset(2_000_000)
    for _ in range(3):
        backend.step(0.0, 0.0)
    return backend.camera()


@pytest.mark.parametrize("name", WEATHERS)
def test_every_weather_changes_the_pixels_a_camera_student_sees(name, student_frame):
    """The Table 1 analogue tests robustness only if each condition changes what the model reads: on this frame
    the weathers move the pixels by 14 (wet_cloudy_noon) to 37 (wet_cloudy_sunset) grey levels on average."""
    moved = [mean_abs_diff(Condition(name).apply(student_frame, seed=2_000_000, step=s), student_frame)
             for s in range(0, 150, 30)]
    assert min(moved) > 8, moved


def test_default_is_an_identical_copy():
    frame = birds_eye_frame()
    out = Condition("default").apply(frame, seed=3, step=7)
    assert out is not frame
    np.testing.assert_array_equal(out, frame)


@pytest.mark.parametrize("name", WEATHERS)
@pytest.mark.parametrize("step", [0, 50, 120])
def test_every_weather_changes_the_frame_visibly(name, step):
    frame = birds_eye_frame()
    assert mean_abs_diff(Condition(name).apply(frame, seed=1, step=step), frame) > 2


@pytest.mark.parametrize("name", BRIDGE_CONDITIONS)
@pytest.mark.parametrize("shape", [(64, 64), (48, 80), (16, 16), (200, 120)])
def test_output_is_a_new_uint8_frame_of_the_same_shape_and_the_input_is_untouched(name, shape):
    frame = birds_eye_frame(*shape)
    before = frame.copy()
    out = Condition(name).apply(frame, seed=5, step=9)
    assert out.dtype == np.uint8 and out.shape == frame.shape
    assert not np.shares_memory(out, frame)
    np.testing.assert_array_equal(frame, before)


@pytest.mark.parametrize("name", BRIDGE_CONDITIONS)
def test_the_same_seed_and_step_give_bit_identical_frames(name):
    frame = birds_eye_frame(48, 80)
    a = Condition(name).apply(frame, seed=11, step=42)
    b = Condition(name).apply(frame.copy(), seed=11, step=42)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", WEATHERS)
def test_another_seed_gives_another_frame(name):
    """Every weather has seeded parts: rain streaks, the puddle layout, the variable cycles."""
    frame = birds_eye_frame()
    a = Condition(name).apply(frame, seed=0, step=10)
    b = Condition(name).apply(frame, seed=1, step=10)
    assert not np.array_equal(a, b)


@pytest.mark.parametrize("name", ["hard_rain_noon", "mid_rain_sunset"])
def test_rain_streaks_change_every_tick_but_puddles_do_not(name):
    frame = birds_eye_frame()
    a = Condition(name).apply(frame, seed=4, step=0)
    b = Condition(name).apply(frame, seed=4, step=1)
    assert not np.array_equal(a, b)
    # Only the streaks moved: everywhere else (most of the frame) the puddles, haze and light are bit-identical.
    assert (a == b).all(axis=2).mean() > 0.8


def test_hard_rain_has_many_more_streaks_than_mid_rain():
    def streak_pixels(name):
        frame = birds_eye_frame(128, 128)
        a, b = (Condition(name).apply(frame, seed=2, step=s) for s in (0, 1))
        return (a != b).any(axis=2).mean()
    assert streak_pixels("hard_rain_noon") > 1.8 * streak_pixels("mid_rain_sunset")


def test_sunset_is_darker_and_warmer_than_noon():
    frame = birds_eye_frame()
    noon = Condition("wet_cloudy_noon").apply(frame, seed=0, step=0).reshape(-1, 3).mean(axis=0)
    sunset = Condition("wet_cloudy_sunset").apply(frame, seed=0, step=0).reshape(-1, 3).mean(axis=0)
    assert sunset.sum() < 0.9 * noon.sum()
    assert sunset[0] / sunset[2] > 1.3 * noon[0] / noon[2]


def test_wet_road_darkens_the_asphalt_but_keeps_the_verge():
    frame = birds_eye_frame()
    out = Condition("wet_cloudy_noon").apply(frame, seed=0, step=0).astype(float)
    road = (frame == 90).all(axis=2)
    verge = (frame == (96, 112, 88)).all(axis=2)
    # Cloud light greys both alike; only the road is darkened by water (its puddles are few and small).
    assert np.median(out[road].mean(axis=1)) < np.median(out[verge].mean(axis=1)) - 15


@pytest.mark.parametrize("seed", SEEDS)
def test_variable_weather_changes_over_the_episode_more_than_streak_noise(seed):
    """The change from tick 0 to 1 (new streaks, the same weather) measures the noise."""
    frame = birds_eye_frame()
    variable = Condition("variable")

    def median_colours(step):
        return road_and_verge_medians(variable.apply(frame, seed, step), frame)

    streak_noise = np.abs(median_colours(1) - median_colours(0)).max()
    weather_change = np.abs(median_colours(120) - median_colours(0)).max()
    assert weather_change > 10
    assert weather_change > 5 * streak_noise


def road_and_verge_medians(out, frame):
    """Median colours of the road and of the verge: they follow the weather but hardly the sparse rain streaks."""
    road, verge = (frame == 90).all(axis=2), (frame == (96, 112, 88)).all(axis=2)
    return np.concatenate([np.median(out[road], axis=0), np.median(out[verge], axis=0)])


def test_randomized_keeps_one_weather_per_episode_draws_another_each_episode_and_leaves_some_clear():
    frame = birds_eye_frame()
    randomized = Condition(RANDOMIZED)
    episodes = range(200)
    frames = [randomized.apply(frame, seed, 0) for seed in episodes]
    first = [road_and_verge_medians(out, frame) for out in frames]
    clear = [out for out in frames if np.array_equal(out, frame)]
    assert 0.15 < len(clear) / len(episodes) < 0.35
    for seed in range(10):
        later = road_and_verge_medians(randomized.apply(frame, seed, 120), frame)
        assert np.abs(later - first[seed]).max() <= 3, seed
    # The weathers spread: the road's median brightness ranges over tens of grey levels between episodes.
    road_grey = [m[:3].mean() for m in first]
    assert max(road_grey) - min(road_grey) > 40
    assert len({round(g) for g in road_grey}) > 20  # a continuum, not a few fixed weathers


def test_unknown_condition_names_the_available_ones():
    with pytest.raises(ValueError) as err:
        Condition("foggy_night")
    message = str(err.value)
    assert "foggy_night" in message
    assert all(name in message for name in BRIDGE_CONDITIONS)
