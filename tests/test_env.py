"""TrailerLoading-v0: API conformance, determinism, bad input, the paper's rules, rendering."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import atls_gym
from atls_gym.layout import OBS, OBS_NAMES
from atls_gym.params import PREMIER_INTRIGUE as P
from atls_gym.reward import REWARD_PRESETS
from atls_gym.simulator import RewardWeights

_WIND = [OBS["wind_speed"], OBS["cos_wind"], OBS["sin_wind"]]


def make(**kwargs):
    return gym.make("TrailerLoading-v0", **kwargs)


def run(env, actions, seed=0, options=None):
    obs, info = env.reset(seed=seed, options=options)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(obs)
        if term or trunc:
            break
    return np.array(out), info


def test_gymnasium_and_sb3_checkers_pass_without_warnings():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(make().unwrapped, skip_render_check=False)
        sb3_check_env(make(), warn=True)


def test_registered_under_both_names_with_time_limit():
    assert gym.spec("TrailerLoading-v0").max_episode_steps == atls_gym.MAX_EPISODE_STEPS == 2000
    env = gym.make("atls_gym:TrailerLoading-v0")
    assert env.action_space == gym.spaces.Box(-1, 1, (2,), np.float32)
    assert env.observation_space.shape == (len(OBS_NAMES),) and env.observation_space.dtype == np.float32
    assert np.all(np.isfinite(env.observation_space.low)) and np.all(np.isfinite(env.observation_space.high))


def test_same_seed_same_episode_and_different_seed_differs():
    acts = np.random.default_rng(0).uniform(-1, 1, (300, 2)).astype(np.float32)
    a, info_a = run(make(), acts, seed=7)
    b, info_b = run(make(), acts, seed=7)
    c, _ = run(make(), acts, seed=8)
    assert np.array_equal(a, b) and np.array_equal(info_a["true_state"], info_b["true_state"])
    assert not np.array_equal(a[:5], c[:5])


def test_observation_stays_in_space():
    env = make(scenario="strong")
    env.reset(seed=3)
    for a in np.random.default_rng(1).uniform(-1.5, 1.5, (500, 2)):
        obs, *_ = env.step(a.astype(np.float32))
        assert env.observation_space.contains(obs)


@pytest.mark.parametrize("action,match", [([np.nan, 0.0], "finite"), ([0.0, np.inf], "finite"),
                                          ([0.1, 0.2, 0.3], "shape"), (0.5, "shape")])
def test_bad_actions_raise_and_change_nothing(action, match):
    env = make().unwrapped
    env.reset(seed=0)
    before = env._sim.boats.copy()
    with pytest.raises(ValueError, match=match):
        env.step(action)
    assert env._sim.boats.tobytes() == before.tobytes()


def test_out_of_range_actions_are_clipped():
    a, _ = run(make(), [np.array([5.0, -9.0], np.float32)] * 50, seed=1)
    b, _ = run(make(), [np.array([1.0, -1.0], np.float32)] * 50, seed=1)
    assert np.array_equal(a, b)


@pytest.mark.parametrize("options,match", [({"wind": 3}, "wind"), ({"initial_pose": (1, 2)}, "initial_pose"),
                                           ({"initial_pose": (0, np.nan, 0)}, "initial_pose"),
                                           ({"gusts": "yes"}, "gusts"), ({"wind_speed": -1}, "wind_speed"),
                                           ({"current": (1.0,)}, "current"),
                                           ({"initial_speed": 50.0}, "initial_speed"),
                                           ({"wind_speed": True}, "wind_speed"),
                                           ({"initial_pose": (True, False, True)}, "initial_pose")])
def test_bad_reset_options_name_the_key(options, match):
    with pytest.raises(ValueError, match=match):
        make().reset(seed=0, options=options)


def test_bad_constructor_arguments(tmp_path):
    with pytest.raises(ValueError, match="windy"):
        make(scenario="windy")
    with pytest.raises(ValueError, match="nope.toml"):
        make(params=str(tmp_path / "nope.toml"))
    with pytest.raises(ValueError, match="render_mode"), pytest.warns(UserWarning, match="render_mode"):
        make(render_mode="ascii")


def test_params_from_toml(tmp_path):
    path = tmp_path / "heavy.toml"
    P.replace(m11=2 * P.m11).to_toml(path)
    assert make(params=str(path)).unwrapped.params.m11 == 2 * P.m11


def test_options_set_the_start():
    env = make()
    obs, info = env.reset(seed=0, options={"initial_pose": (-60.0, 5.0, 0.2), "initial_speed": 1.0,
                                           "wind_speed": 4.0, "wind_from": 1.0, "gusts": False})
    assert np.allclose(info["true_state"], [-60.0, 5.0, 0.2, 1.0, 0.0, 0.0])
    assert info["wind_mean"] == (4.0, 1.0) and np.allclose(info["wind"], [4.0, 1.0])
    for _ in range(20):
        obs, *_, info = env.step(np.zeros(2, np.float32))
    assert np.allclose(info["wind"], [4.0, 1.0])   # no gusts


def test_anemometer_off_hides_the_wind():
    env = make()
    obs, _ = env.reset(seed=0, options={"anemometer": False, "wind_speed": 8.0})
    assert np.all(obs[_WIND] == 0)
    obs, _ = env.reset(seed=0, options={"anemometer": True, "wind_speed": 8.0})
    assert obs[9] > 1.0


def test_rpm_limited_to_650_in_the_loading_zone():
    env = make(scenario="calm")
    opts = {"initial_pose": (-15.0 - P.bow_offset, 0.0, 0.0), "initial_speed": 0.0, "wind_speed": 0.0}
    obs, info = env.reset(seed=0, options=opts)
    assert info["in_loading_zone"] and obs[OBS["rpm_limit"]] == pytest.approx(650 / P.rpm_max)
    rpms = []
    for _ in range(40):
        obs, r, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
        rpms.append(info["rpm"])
    assert max(rpms) <= 650.0 + 1e-9 and rpms[-1] > 640
    obs, info = env.reset(seed=0, options={**opts, "initial_pose": (-60.0, 0.0, 0.0)})
    for _ in range(40):
        obs, r, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
    assert info["rpm"] > 1500 and not info["in_loading_zone"]


def test_a_straight_run_in_loads_the_boat():
    env = make(scenario="calm")
    env.reset(seed=0, options={"initial_pose": (-25.0, 0.0, 0.0), "initial_speed": 1.0, "wind_speed": 0.0})
    total = 0.0
    for _ in range(400):
        obs, r, term, trunc, info = env.step(np.array([0.33, 0.0], np.float32))  # 660 RPM -> capped 650
        total += r
        if term:
            break
    assert term and info["is_success"] and "failure_reason" not in info
    assert abs(info["lateral_error"]) < 0.3 and info["longitudinal_error"] >= -0.5
    assert total > 100.0  # progress + the success bonus


def test_driving_into_the_rail_is_a_collision():
    env = make(scenario="calm")
    env.reset(seed=0, options={"initial_pose": (-20.0, 1.2, 0.0), "initial_speed": 1.0, "wind_speed": 0.0})
    for _ in range(400):
        obs, r, term, trunc, info = env.step(np.array([0.33, 0.0], np.float32))
        if term:
            break
    assert term and not info["is_success"] and info["failure_reason"] == "collision"
    assert r < 1.0 - RewardWeights().failure  # the penalty, less at most a step's progress


def test_reward_is_the_documented_sum_of_its_terms():
    # The "progress" preset's terms (0.1.0's reward); the default, shaped reward: tests/test_rl_reward.py.
    w = REWARD_PRESETS["progress"]
    env = make(scenario="calm", reward_weights="progress")
    _, info = env.reset(seed=3)
    prev = info["distance"]
    rng = np.random.default_rng(0)
    for _ in range(50):
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        _, r, term, trunc, info = env.step(a)
        d = info["distance"]
        expected = (w.progress * (prev - d) - w.effort * float(np.sum(a.astype(float) ** 2))
                    - w.alignment * math.exp(-d / 20.0) * (abs(info["lateral_error"]) + 5 * abs(info["heading_error"])))
        assert r == pytest.approx(expected, abs=1e-9) and not term
        prev = d
    # The terminal terms alone: a run-in that loads earns the bonus, one into the rail's end the penalty.
    only = RewardWeights(progress=0.0, alignment=0.0, effort=0.0, success=7.0, failure=3.0, time=0.0, potential=0.0)
    env = make(scenario="calm", reward_weights=only)
    for y, reward in ((0.0, 7.0), (1.2, -3.0)):
        env.reset(seed=0, options={"initial_pose": (-20.0, y, 0.0), "initial_speed": 1.0, "wind_speed": 0.0})
        rewards = []
        for _ in range(400):
            _, r, term, _, info = env.step(np.array([0.33, 0.0], np.float32))
            rewards.append(r)
            if term:
                break
        assert term and rewards[-1] == reward and not any(rewards[:-1])
    assert w.failure < w.success and w.failure <= 25.0  # see RewardWeights.failure: time-outs must not pay


def test_timeout_is_truncation():
    env = gym.make("TrailerLoading-v0", scenario="calm", max_episode_steps=30)
    env.reset(seed=0)
    for _ in range(30):
        obs, r, term, trunc, info = env.step(np.zeros(2, np.float32))
    assert trunc and not term and "failure_reason" not in info


def test_info_keys():
    env = make()
    _, info = env.reset(seed=0)
    for key in ("status", "reward", "is_success", "true_state", "estimated_state", "longitudinal_error", "lateral_error",
                "heading_error", "distance", "wind", "wind_mean", "rpm", "azimuth", "rpm_limit"):
        assert key in info
    assert info["true_state"].shape == (6,) and info["estimated_state"].shape == (6,)


def test_truth_mode_observes_velocities_over_ground_as_the_filter_does():
    # At rest in a 0.5 m/s current setting to +y (heading 0): over ground the boat moves at v = 0.5.
    opts = {"initial_pose": (-60.0, 0.0, 0.0), "initial_speed": 0.0, "wind_speed": 0.0, "gusts": False,
            "current": (0.5, math.pi / 2)}
    seen = {}
    for mode in ("truth", "kf"):
        env = make(localization=mode)
        obs, _ = env.reset(seed=0, options=opts)
        for _ in range(20):
            obs, *_ = env.step(np.zeros(2, np.float32))
        seen[mode] = obs[[OBS["u"], OBS["v"]]]
    assert seen["truth"] == pytest.approx([0.0, 0.5], abs=0.02)
    assert seen["kf"] == pytest.approx(seen["truth"], abs=0.1)


def test_estimate_is_noisy_but_close():
    env = make()
    env.reset(seed=0)
    errs = []
    for _ in range(100):
        obs, r, term, trunc, info = env.step(np.array([0.3, 0.0], np.float32))
        errs.append(info["estimated_state"][:2] - info["true_state"][:2])
    errs = np.array(errs)
    assert 0.05 < np.abs(errs).mean() < 5.0


def test_rgb_array_render():
    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([0.5, 0.2], np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (480, 640, 3)
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10   # water, ramp, shore, boat, text


def test_human_render_headless():
    pytest.importorskip("pygame", reason="optional extra 'human' (pygame): pip install -e '.[human]'")
    env = make(render_mode="human")
    env.reset(seed=0)
    assert env.step(np.zeros(2, np.float32))[0] is not None
    env.close()


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copied_env_steps_on_its_own_arrays(how):
    """The simulator binds its compiled kernel to its arrays: a deep copy or a pickled env must step its
    own boat, identically to the original, and leave the original alone."""
    import copy
    import pickle

    env = make(scenario="paper")
    env.reset(seed=3)
    actions = [np.array([0.6, 0.3 * math.sin(0.1 * k)], np.float32) for k in range(40)]
    for a in actions[:20]:
        env.step(a)
    twin = copy.deepcopy(env) if how == "deepcopy" else pickle.loads(pickle.dumps(env))
    for a in actions[20:]:
        obs_twin, r_twin, *_ = twin.step(a)
    for a in actions[20:]:
        obs, r, *_ = env.step(a)
    np.testing.assert_array_equal(obs, obs_twin)
    assert r == r_twin
