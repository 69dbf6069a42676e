"""The native vector env: same physics and seeds as single envs, autoreset, bad input."""

import math

import gymnasium as gym
import numpy as np
import pytest

import atls_gym  # noqa: F401
from atls_gym.simulator import RewardWeights


def make_vec(n, **kwargs):
    return gym.make_vec("TrailerLoading-v0", num_envs=n, vectorization_mode="vector_entry_point", **kwargs)


@pytest.mark.parametrize("scenario", ["paper", "strong"])
def test_boats_match_single_envs_with_the_same_seeds(scenario):
    n, steps = 4, 250
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1.2, 1.2, (steps, n, 2)).astype(np.float32)
    vec = make_vec(n, scenario=scenario)
    vobs, _ = vec.reset(seed=100)
    singles = [gym.make("TrailerLoading-v0", scenario=scenario) for _ in range(n)]
    sobs = np.array([env.reset(seed=100 + i)[0] for i, env in enumerate(singles)])
    assert np.array_equal(vobs, sobs)
    done = np.zeros(n, dtype=bool)
    for t in range(steps):
        vobs, vrew, vterm, vtrunc, vinfo = vec.step(actions[t])
        for i, env in enumerate(singles):
            if done[i]:
                continue
            obs, rew, term, trunc, info = env.step(actions[t, i])
            assert np.array_equal(vobs[i], obs), (t, i)
            assert vrew[i] == rew and vterm[i] == term
            assert np.array_equal(vinfo["true_state"][i], info["true_state"])
            done[i] = term or trunc
    assert vec.observation_space.shape == (n, 13)


def test_autoreset_next_step_and_truncation():
    vec = make_vec(2, scenario="calm", max_episode_steps=5)
    vec.reset(seed=0)
    for _ in range(4):
        _, _, term, trunc, _ = vec.step(np.zeros((2, 2)))
        assert not trunc.any()
    obs, rew, term, trunc, info = vec.step(np.zeros((2, 2)))
    assert trunc.all() and not term.any()
    obs2, rew2, term2, trunc2, info2 = vec.step(np.zeros((2, 2)))
    assert np.all(rew2 == 0) and not term2.any() and not trunc2.any()
    # the new episodes start where a single env's second episode would, after the same five steps
    for i in range(2):
        env = gym.make("TrailerLoading-v0", scenario="calm")
        env.reset(seed=i)
        for _ in range(5):
            env.step(np.zeros(2, np.float32))
        assert np.array_equal(obs2[i], env.reset()[0])


def test_a_boat_ending_on_its_last_step_is_terminated_and_truncated_like_a_single_env():
    vec = make_vec(1, scenario="calm", max_episode_steps=1)
    single = gym.make("TrailerLoading-v0", scenario="calm", max_episode_steps=1)
    opts = {"initial_pose": (-250.0, 0.0, math.pi)}   # the bow beyond 250 m: out of bounds at once
    vec.reset(seed=0, options=opts)
    single.reset(seed=0, options=opts)
    _, _, vterm, vtrunc, vinfo = vec.step(np.zeros((1, 2)))
    _, _, term, trunc, info = single.step(np.zeros(2, np.float32))
    # Gymnasium's TimeLimit reports both (rl_zoo3, once imported, patches it to truncated = not terminated).
    assert term and bool(vterm[0]) and bool(vtrunc[0])
    assert set(info) - {"TimeLimit.truncated"} <= set(vinfo)   # every single-env key, as arrays over the boats
    assert vinfo["status"][0] == info["status"] and vinfo["reward"][0] == info["reward"]


def test_render_before_reset_needs_a_reset():
    with pytest.raises(gym.error.ResetNeeded):
        make_vec(1, render_mode="rgb_array").render()


def test_terminated_boat_reports_its_failure():
    vec = make_vec(2, scenario="calm")
    vec.reset(seed=0, options={"initial_pose": (-250.0, 0.0, math.pi)})
    _, rew, term, _, info = vec.step(np.zeros((2, 2)))
    assert term.all() and list(info["failure_reason"]) == ["out_of_bounds"] * 2
    assert np.all(rew < 1.0 - RewardWeights().failure)


def test_bad_actions_name_the_boats():
    vec = make_vec(3)
    vec.reset(seed=0)
    a = np.zeros((3, 2))
    a[1, 0] = np.nan
    before = vec.unwrapped._sim.boats.copy()
    with pytest.raises(ValueError, match=r"\[1\]"):
        vec.step(a)
    assert vec.unwrapped._sim.boats.tobytes() == before.tobytes()
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((2, 2)))


def test_reset_mask_resets_only_some_boats():
    vec = make_vec(3, scenario="calm")
    obs, _ = vec.reset(seed=0)
    for _ in range(10):
        moved, *_ = vec.step(np.full((3, 2), 0.5))
    obs2, _ = vec.reset(options={"reset_mask": np.array([False, True, False])})
    assert np.array_equal(obs2[0], moved[0]) and not np.array_equal(obs2[1], moved[1])
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": [1, 0, 1]})


def test_parallel_kernel_matches_serial():
    from atls_gym.simulator import PARALLEL_MIN_BOATS
    n = PARALLEL_MIN_BOATS
    actions = np.random.default_rng(0).uniform(-1, 1, (30, n, 2))
    big, small = make_vec(n), make_vec(8)
    big.reset(seed=0)
    small.reset(seed=0)
    for t in range(30):
        ob, *_ = big.step(actions[t])
        os_, *_ = small.step(actions[t, :8])
    assert np.array_equal(ob[:8], os_)


def test_vector_render():
    vec = make_vec(3, render_mode="rgb_array")
    vec.reset(seed=0)
    vec.step(np.zeros((3, 2)))
    frame = vec.render()
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8


def test_no_failure_is_none_in_both_envs_as_sync_vectorisation_gives_it():
    # boat 0 at the world's edge, leaving it at 3 m/s: out of bounds on its first step; boat 1 starts normally
    opts = {"initial_pose": (-250.0, 0.0, np.pi), "initial_speed": 3.0}
    native = make_vec(2, scenario="calm")
    sync = gym.make_vec("TrailerLoading-v0", num_envs=2, vectorization_mode="sync", scenario="calm")
    native.reset(seed=0)
    native.reset(seed=0, options={**opts, "reset_mask": np.array([True, False])})
    sync.reset(seed=0)
    sync.envs[0].reset(seed=0, options=opts)
    infos = [vec.step(np.zeros((2, 2)))[4] for vec in (native, sync)]
    for info in infos:
        assert list(info["failure_reason"]) == ["out_of_bounds", None]
        assert list(info["_failure_reason"]) == [True, False]
    single = gym.make("TrailerLoading-v0", scenario="calm")
    single.reset(seed=1)
    assert single.step(np.zeros(2, np.float32))[4].get("failure_reason") is None


def test_unwrapped_keeps_the_simulation_arguments():
    from atls_gym.envs import TrailerLoadingEnv

    weights = RewardWeights(failure=10.0)
    single = gym.make("TrailerLoading-v0", substeps=4, integrator="euler", reward_weights=weights)
    vec = make_vec(2, substeps=4, integrator="euler", reward_weights=weights)
    for env in (single.unwrapped, vec.unwrapped):
        assert (env.substeps, env.integrator, env.reward_weights) == (4, "euler", weights)
        assert (env._sim.substeps, env._sim.integrator) == (4, "euler")
    assert TrailerLoadingEnv().reward_weights == RewardWeights()


def test_the_kernel_is_parallel_from_many_boats_and_fixed_at_the_first_step():
    from atls_gym.simulator import PARALLEL_MIN_BOATS

    assert make_vec(PARALLEL_MIN_BOATS, scenario="calm").unwrapped.parallel_kernel is True
    env = make_vec(2, scenario="calm").unwrapped
    assert env.parallel_kernel is False
    env.parallel_kernel = True
    assert env.parallel_kernel is True
    env.parallel_kernel = False
    with pytest.raises(ValueError, match="parallel must be a bool, got 'yes'"):
        env.parallel_kernel = "yes"
    env.reset(seed=0)
    env.step(np.zeros((2, 2), np.float32))
    env.parallel_kernel = False                   # unchanged: allowed
    with pytest.raises(RuntimeError, match="before the first step"):
        env.parallel_kernel = True
    assert env.parallel_kernel is False
