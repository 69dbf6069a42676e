"""The renderer: the fast frames against the matplotlib reference, its view cache, and the human mode."""

import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

import atls_gym  # noqa: F401  (registers TrailerLoading-v0)
from atls_gym import render
from atls_gym.layout import REPORT
from atls_gym.params import PREMIER_INTRIGUE
from atls_gym.render import MatplotlibRenderer, Renderer
from atls_gym.trailer import TrailerParams

_TRACK = np.cumsum(np.random.default_rng(0).normal(0.0, 0.3, (300, 2)), axis=0) + [-60.0, 20.0]

# Fixed states: (poses, tracks, wind, title, trailer).
STATES = {
    "start": ([(-60.0, 20.0, 0.3)], [_TRACK[:1]], (6.2, 1.2), "t = 0.0 s   RPM 0   azimuth 0 deg", TrailerParams()),
    "track": ([(*_TRACK[-1], 2.0)], [_TRACK], (9.7, -2.5), "t = 30.0 s   RPM 650   azimuth -12 deg", TrailerParams()),
    "at the trailer, flared": ([(-3.0, 0.1, 0.02)], [np.array([[-80.0, -30.0], [-40.0, -5.0], [-3.0, 0.1]])],
                               (14.0, 3.0), "t = 88.8 s   RPM -650   azimuth 35 deg", TrailerParams(flare_width=0.3)),
    "two boats, still air": ([(-3.0, 0.1, 0.02), (-40.0, -30.0, 3.0)], [_TRACK, _TRACK[:100] * [1, -1]],
                             (0.0, 0.0), "2 boats", TrailerParams()),
}


def _diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a.astype(int) - b.astype(int)).max(axis=2)


@pytest.mark.parametrize("name", list(STATES))
def test_frame_is_the_matplotlib_picture(name):
    poses, tracks, wind, title, trailer = STATES[name]
    fast = Renderer(PREMIER_INTRIGUE, trailer).frame(poses, tracks, wind, title)
    ref = MatplotlibRenderer(PREMIER_INTRIGUE, trailer).frame(poses, tracks, wind, title)
    assert fast.shape == ref.shape == (480, 640, 3) and fast.dtype == np.uint8
    d = _diff(fast, ref)
    # Shapes, colours and lines are matplotlib's own rasteriser's: the plot area is the same to rounding.
    # Text is FreeType's glyphs at whole pixels, where matplotlib puts them at sub-pixel positions: the
    # margins differ along glyph edges only (measured: mean 0.5-0.8 of 255, 0.5-0.8 % of pixels > 32).
    assert d[35:425, 70:615].mean() < 0.3, "plot area"
    assert d.mean() < 1.5 and (d > 64).mean() < 0.01, (d.mean(), (d > 64).mean())


def test_the_tolerance_sees_a_wrong_picture():
    poses, tracks, wind, title, trailer = STATES["track"]
    ref = MatplotlibRenderer(PREMIER_INTRIGUE, trailer).frame(poses, tracks, wind, title)
    x, y, psi = poses[0]
    moved = Renderer(PREMIER_INTRIGUE, trailer).frame([(x + 2.0, y, psi)], tracks, wind, title)
    turned = Renderer(PREMIER_INTRIGUE, trailer).frame([(x, y, psi + 0.3)], tracks, wind, title)
    for frame in (moved, turned):
        assert _diff(frame, ref)[35:425, 70:615].mean() > 0.3


def test_cached_view_gives_a_fresh_renderers_frames():
    r = Renderer(PREMIER_INTRIGUE, TrailerParams())
    for name in ("track", "start", "track", "two boats, still air", "track"):
        poses, tracks, wind, title, _ = STATES[name]
        again = r.frame(poses, tracks, wind, title)
        fresh = Renderer(PREMIER_INTRIGUE, TrailerParams()).frame(poses, tracks, wind, title)
        np.testing.assert_array_equal(again, fresh)
    poses, tracks, wind, _, _ = STATES["track"]
    a, b = r.frame(poses, tracks, wind, "t = 1.0 s"), r.frame(poses, tracks, wind, "t = 2.0 s")
    changed = np.nonzero(_diff(a, b))[0]
    assert changed.size and changed.max() < 30   # only the title's rows, above the plot


def test_env_frames_are_the_renderers():
    env = gym.make("TrailerLoading-v0", render_mode="rgb_array")
    env.reset(seed=3)
    for _ in range(5):
        env.step(np.array([0.5, 0.1], dtype=np.float32))
    frame = env.render()
    u = env.unwrapped
    rep = u._sim.report[0]
    x, y, psi = rep[REPORT["true_state"]][:3]
    expected = Renderer(u.params, u.trailer).frame(
        [(x, y, psi)], [np.array(u._track)], (rep[REPORT["wind_speed"]], rep[REPORT["wind_from"]]),
        title=f"t = {5 * u.dt:.1f} s   RPM {rep[REPORT['rpm']]:.0f}   azimuth {np.degrees(rep[REPORT['azimuth']]):.0f} deg")
    np.testing.assert_array_equal(frame, expected)
    env.close()


def test_human_without_a_display_warns_once_and_draws_nothing(monkeypatch):
    for name in ("SDL_VIDEODRIVER", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setattr(render, "_warned_no_display", False)
    env = gym.make("TrailerLoading-v0", render_mode="human", disable_env_checker=True)
    with pytest.warns(RuntimeWarning, match="no display") as caught:
        env.reset(seed=0)
        for _ in range(3):
            env.step(env.action_space.sample())
        assert env.render() is None
    assert len([w for w in caught if "no display" in str(w.message)]) == 1
    assert env.unwrapped._renderer is None   # no frame was drawn for nobody
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env2 = gym.make("TrailerLoading-v0", render_mode="human", disable_env_checker=True)
        env2.reset(seed=0)   # once per process
    env.close()
    env2.close()


def test_human_with_a_display_opens_a_window(monkeypatch):
    pygame = pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")   # a display, offscreen
    env = gym.make("TrailerLoading-v0", render_mode="human")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    surface = pygame.display.get_surface()
    assert surface is not None and surface.get_size() == (640, 480)
    env.close()


def test_check_env_passes():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("TrailerLoading-v0")
    assert env.metadata["render_modes"] == render.RENDER_MODES
    check_env(env.unwrapped)     # renders every declared mode ("human" only with pygame: see test_packaging)
    sb3_check_env(env.unwrapped)
    env.close()


def test_human_without_pygame_is_refused_naming_the_extra(monkeypatch):
    from atls_gym.envs import trailer_loading

    assert render.human_render_available() == ("human" in render.RENDER_MODES)
    monkeypatch.setitem(sys.modules, "pygame", None)   # as if not installed
    assert not render.human_render_available()
    with pytest.raises(gym.error.DependencyNotInstalled, match=r'needs pygame: pip install "atls-gym\[human\]"'):
        trailer_loading.TrailerLoadingEnv(render_mode="human")
