"""The reward (atls_gym.reward): its terms, the potential, the shaping's telescoping sum, the presets, and the
ordering of scripted policies: only loading pays."""

import math

import gymnasium as gym
import numpy as np
import pytest

import atls_gym  # noqa: F401
from atls_gym import ENV_ID
from atls_gym.reward import REWARD_PRESETS, RewardWeights, potential, resolve_reward, step_reward
from atls_gym.trailer import LOADED, RUNNING
from conftest import load_benchmark


def _phi(info, w):
    return float(potential(info["lateral_error"], info["heading_error"], info["distance"], w.record()))


def test_step_reward_is_the_documented_sum_of_its_terms():
    w = RewardWeights()
    env = gym.make(ENV_ID, scenario="calm")
    _, info = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(60):
        prev = info
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        _, r, term, _, info = env.step(a)
        a64 = a.astype(float)
        expected = w.gamma * _phi(info, w) - _phi(prev, w) - w.time - w.effort * float(a64 @ a64)
        assert r == pytest.approx(expected, abs=1e-9) and not term
        # The numpy version of the kernel's function gives the same.
        again = step_reward(_phi(prev, w), prev["distance"], info["distance"], info["lateral_error"],
                            info["heading_error"], a64[0], a64[1], info["status"], w.record())
        assert float(again) == pytest.approx(r, abs=1e-9)


def test_potential_is_bounded_and_highest_lined_up_at_the_docking_point():
    w = RewardWeights()
    rec = w.record()
    lat, head, dist = np.meshgrid(np.linspace(-20, 20, 41), np.linspace(-math.pi, math.pi, 21),
                                  np.linspace(0, 300, 31), indexing="ij")
    phi = potential(lat, head, dist, rec)
    assert phi.min() >= 0.0 and phi.max() <= w.potential
    assert float(potential(0.0, 0.0, 0.0, rec)) == pytest.approx(w.potential)
    assert float(potential(0.0, 0.0, 250.0, rec)) < 1e-3   # (almost) nothing at the arena's edge, lined up or not
    # Closer, more lined up and straighter are each worth more.
    assert potential(0.0, 0.0, 10.0, rec) > potential(0.0, 0.0, 20.0, rec) > potential(0.0, 0.0, 100.0, rec)
    assert potential(0.0, 0.0, 8.0, rec) > potential(0.3, 0.0, 8.0, rec) > potential(1.0, 0.0, 8.0, rec)
    assert potential(0.0, 0.0, 8.0, rec) > potential(0.0, -0.1, 8.0, rec) > potential(0.0, -0.5, 8.0, rec)


def test_shaping_telescopes_to_the_start_potential_and_zero_at_the_end():
    """With only the shaping on, an episode that ends returns -Phi(s_0) - (1 - gamma) sum_{0<t<T} Phi(s_t):
    the potential is zeroed at the end, so ending near the trailer earns nothing."""
    w = RewardWeights(effort=0.0, success=0.0, failure=0.0, time=0.0)
    env = gym.make(ENV_ID, scenario="calm", reward_weights=w)
    _, info = env.reset(seed=0, options={"initial_pose": (-20.0, 1.2, 0.0), "initial_speed": 1.0, "wind_speed": 0.0})
    phis, rewards = [_phi(info, w)], []
    for _ in range(400):
        _, r, term, trunc, info = env.step(np.array([0.33, 0.0], np.float32))
        rewards.append(r)
        if term:
            break
        phis.append(_phi(info, w))
    assert term and info["failure_reason"] == "collision"   # into the rail's end, near the trailer
    assert rewards[-1] == pytest.approx(-phis[-1])            # the last step gives the potential back
    assert sum(rewards) == pytest.approx(-phis[0] - (1 - w.gamma) * sum(phis[1:]), abs=1e-9)


def test_the_progress_preset():
    # (The terminal terms alone are checked in tests/test_env.py.) 0.1.0's reward, kept as the "progress" preset: progress, alignment and effort terms, +100 / -25.
    old = REWARD_PRESETS["progress"]
    assert (old.progress, old.alignment, old.effort, old.success, old.failure, old.time, old.potential) == \
        (1.0, 0.05, 0.01, 100.0, 25.0, 0.0, 0.0)
    env = gym.make(ENV_ID, scenario="calm", reward_weights="progress")
    assert env.unwrapped.reward_weights is old
    _, info = env.reset(seed=3)
    rng = np.random.default_rng(1)
    for _ in range(30):
        prev = info["distance"]
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        _, r, _, _, info = env.step(a)
        d = info["distance"]
        expected = (prev - d) - 0.01 * float(np.sum(a.astype(float) ** 2)) \
            - 0.05 * math.exp(-d / 20.0) * (abs(info["lateral_error"]) + 5 * abs(info["heading_error"]))
        assert r == pytest.approx(expected, abs=1e-9)


def test_reward_arguments_are_checked():
    assert resolve_reward(None) == RewardWeights() == REWARD_PRESETS["shaped"]
    with pytest.raises(ValueError, match="unknown reward preset 'shapd'"):
        resolve_reward("shapd")
    with pytest.raises(ValueError, match="reward_weights must be"):
        gym.make(ENV_ID, reward_weights=3)
    with pytest.raises(ValueError, match="gamma"):
        RewardWeights(gamma=1.5)
    with pytest.raises(ValueError, match="near_range"):
        RewardWeights(near_range=0.0)
    with pytest.raises(ValueError, match="failure"):
        RewardWeights(failure=float("nan"))


def test_the_defaults_keep_the_guarantees_of_the_docstring():
    """The bounds of atls_gym.reward's docstring, for the registered 2000-step limit."""
    w, t_max = RewardWeights(), 2000
    assert w.failure > 0                                        # a failure returns < 0
    assert w.gamma * w.potential - w.time * t_max < 0          # so does a time-out
    assert w.success - w.potential * (1 + (1 - w.gamma) * t_max) - (w.time + 2 * w.effort) * t_max > 0  # loading > 0
    assert w.failure <= w.time / (1 - w.gamma) + 1e-12         # failing never looks worse than loitering


def test_guided_keeps_loading_the_only_positive_return_within_100_m():
    """The bounds of REWARD_PRESETS' docstring: from d0 <= 100 m a failed episode returns at most
    -failure - Phi(s_0) + progress d0 - time T with Phi(s_0) >= (1 - k) W (1 - d0 / D) and T >= 2 d0, a
    time-out at most gamma W - Phi(s_0) + progress d0 - time 2000."""
    g = REWARD_PRESETS["guided"]
    assert g.progress > 0 and {f: getattr(g, f) for f in ("potential", "success", "failure", "time", "gamma")} == \
        {f: getattr(RewardWeights(), f) for f in ("potential", "success", "failure", "time", "gamma")}
    for d0 in (1.0, 40.0, 80.0, 100.0):
        phi0 = (1 - g.alignment_share) * g.potential * (1 - d0 / g.approach_range)
        assert -g.failure - phi0 + g.progress * d0 - g.time * 2 * d0 < 0, d0          # a failure
        assert g.gamma * g.potential - phi0 + g.progress * d0 - g.time * 2000 < 0, d0   # a time-out


# -- scripted policies -----------------------------------------------------------------------------------------

_LANDSCAPE = load_benchmark("reward_landscape")   # its scripted policies and returns() serve the tests here
_rush, _loiter = _LANDSCAPE.POLICIES["rush in"], _LANDSCAPE.POLICIES["loiter"]   # full ahead at the docking point; neutral


def _returns(policy, seeds, agent=None, reward=None):
    """(return, loaded, timed out, failure reason) of seeded `paper` episodes."""
    env = gym.make(ENV_ID, scenario="paper", reward_weights=reward)
    out = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        if agent is not None:
            agent.reset()
        total, done = 0.0, False
        while not done:
            action = agent.predict(obs)[0] if agent is not None else policy(obs)
            obs, r, term, trunc, info = env.step(action)
            total, done = total + r, term or trunc
        out.append((total, info["status"] == LOADED, info["status"] == RUNNING, info.get("failure_reason")))
    return out


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_only_loading_pays_and_the_planner_beats_loitering_and_rushing():
    """Seeded `paper` episodes: every return is positive exactly when the boat loaded, and the planner's
    mean return is above the loiterer's and the rusher's, which are both negative. Under 0.1.0's reward
    (the "progress" preset) rushing in paid without loading: the reason for the change."""
    from mpc_agent import MPCAgent, MPCConfig

    loiter = _returns(_loiter, range(4))
    rush = _returns(_rush, range(8))
    # The paper's planner without its wall-clock deadline (as atls reproduce runs it): the same episodes
    # on a loaded machine as on an idle one. Seed 0 grounds, seed 1 loads (seed 2 times out: 2000 slow steps).
    planner = _returns(None, range(2), agent=MPCAgent(gym.make(ENV_ID, scenario="paper"),
                                                         config=MPCConfig(preset="paper", step_budget=None)))
    assert all(timeout for _, _, timeout, _ in loiter)
    assert not any(loaded for _, loaded, _, _ in rush + loiter)
    assert all(reason in ("grounded", "collision", "misaligned", "too_fast") for *_, reason in rush)  # at the trailer
    assert any(loaded for _, loaded, _, _ in planner)
    for total, loaded, _, _ in loiter + rush + planner:
        assert (total > 0) == loaded, (total, loaded)
    mean = {k: np.mean([t for t, *_ in v]) for k, v in (("loiter", loiter), ("rush", rush), ("planner", planner))}
    assert mean["loiter"] < 0 and mean["rush"] < 0
    assert mean["planner"] > max(mean["loiter"], mean["rush"]), mean
    old_rush = _returns(_rush, range(8), reward="progress")
    assert [r for *_, r in old_rush] == [r for *_, r in rush]    # the same episodes (the reward acts on nothing else)
    assert np.mean([t for t, *_ in old_rush]) > 0               # ... which paid under the old reward


@pytest.mark.slow
def test_shaping_alone_leaves_failing_policies_level_and_guided_gives_them_a_slope_to_the_trailer():
    """What an agent sees before its first success (benchmarks/reward_landscape.py): under "shaped" the
    rusher and the loiterer have about the same discounted value (Phi = 0 on ending states hands back
    the potential), so there is no gradient toward the trailer; "guided" adds a progress term that puts
    the rusher clearly above the loiterer, and neither returns more than 0 without loading."""
    bench, means = _LANDSCAPE, {}   # its returns(): undiscounted and discounted
    for reward in ("shaped", "guided"):
        (g_rush, d_rush, ends_rush), (g_loiter, d_loiter, ends_loiter) = (
            bench.returns(bench.POLICIES[name], reward, n, 0.995, "paper") for name, n in (("rush in", 8), ("loiter", 4)))
        assert "loaded" not in ends_rush + ends_loiter
        assert np.all(np.concatenate([g_rush, g_loiter]) < 0)       # only loading pays, in both
        means[reward] = (d_rush.mean(), d_loiter.mean())
    assert abs(means["shaped"][0] - means["shaped"][1]) < 2.5, means    # level (measured: 1.2)
    assert means["guided"][0] > means["guided"][1] + 4.0, means         # a slope (measured: 6.3)
