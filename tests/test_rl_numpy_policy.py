"""The numpy actor (:mod:`rl_agents.numpy_policy`) gives SB3's deterministic actions."""

import gymnasium as gym
import numpy as np
import pytest

RL_EXTRA = "optional extra 'rl' (stable-baselines3, sb3-contrib, torch): pip install -e '.[rl]'"
torch = pytest.importorskip("torch", reason=RL_EXTRA)
TQC = pytest.importorskip("sb3_contrib", reason=RL_EXTRA).TQC
sb3 = pytest.importorskip("stable_baselines3", reason=RL_EXTRA)
PPO, SAC, TD3 = sb3.PPO, sb3.SAC, sb3.TD3

import atls_gym  # noqa: E402,F401
from rl_agents import RLAgent  # noqa: E402
from rl_agents.numpy_policy import numpy_policy  # noqa: E402

# Two float32 evaluations of the same network, summed in different orders: each lies ~5e-6 from the
# float64 result on these observations, so they agree to about twice that.
FLOAT32_ATOL = 2e-5


@pytest.fixture(scope="module")
def env():
    env = gym.make("TrailerLoading-v0", scenario="calm")
    yield env
    env.close()


def _observations(env, n=64):
    rng = np.random.default_rng(0)
    return (rng.normal(size=(n,) + env.observation_space.shape) * 3.0).astype(np.float32)


@pytest.mark.parametrize("cls, kwargs", [
    (SAC, {}), (TD3, {}), (TQC, {}), (PPO, {}),
    (SAC, {"policy_kwargs": {"net_arch": [32, 16, 8], "activation_fn": torch.nn.Tanh}}),
    (PPO, {"policy_kwargs": {"net_arch": {"pi": [16], "vf": [8, 8]}, "activation_fn": torch.nn.ReLU}}),
], ids=["sac", "td3", "tqc", "ppo", "sac-tanh-3-layers", "ppo-relu-own-arch"])
def test_numpy_actor_matches_sb3_predict(env, cls, kwargs):
    model = cls("MlpPolicy", env, seed=1, device="cpu", **kwargs)
    obs = _observations(env)
    act = numpy_policy(model)
    assert act is not None
    expected, _ = model.predict(obs, deterministic=True)
    got = act(obs)
    assert got.dtype == np.float32 and got.shape == expected.shape
    np.testing.assert_allclose(got, expected, atol=FLOAT32_ATOL)
    # the agent uses it, for a batch and for one observation
    agent = RLAgent(model)
    np.testing.assert_allclose(agent.predict(obs)[0], expected, atol=FLOAT32_ATOL)
    np.testing.assert_allclose(agent.predict(obs[0])[0], expected[0], atol=FLOAT32_ATOL)


def test_the_actor_pickles_and_takes_a_policy_alone(env):
    # DAgger hands worker processes an RLAgent around a bare policy (rl_agents.bc.dagger)
    import pickle

    model = TD3("MlpPolicy", env, seed=6, device="cpu")
    obs = _observations(env, 8)
    agent = pickle.loads(pickle.dumps(RLAgent(model.policy)))
    assert agent._act is not None
    np.testing.assert_array_equal(agent.predict(obs)[0], numpy_policy(model)(obs))


def test_ppo_means_beyond_the_bounds_are_clipped_as_sb3_clips_them(env):
    model = PPO("MlpPolicy", env, seed=2, device="cpu")
    with torch.no_grad():
        model.policy.action_net.weight.mul_(300.0)
    obs = _observations(env)
    expected, _ = model.predict(obs, deterministic=True)
    assert np.mean(np.abs(expected) == 1.0) > 0.2  # the test reaches the bounds
    np.testing.assert_allclose(numpy_policy(model)(obs), expected, atol=FLOAT32_ATOL)


def test_weights_are_copied_when_the_agent_is_built(env):
    model = SAC("MlpPolicy", env, seed=3, device="cpu")
    obs = _observations(env, 8)
    act = numpy_policy(model)
    before = act(obs)
    with torch.no_grad():
        model.policy.actor.mu.bias.add_(0.5)
    np.testing.assert_array_equal(act(obs), before)


def test_unsupported_policies_fall_back_to_sb3(env):
    model = SAC("MlpPolicy", env, seed=4, device="cpu", use_sde=True)
    assert numpy_policy(model) is None
    plain = SAC("MlpPolicy", env, seed=4, device="cpu")
    plain.policy.actor.latent_pi.append(torch.nn.Softplus())  # a layer the numpy actor does not know
    assert numpy_policy(plain) is None
    obs = _observations(env, 8)
    agent = RLAgent(model)
    expected, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(agent.predict(obs)[0], expected)


def test_stochastic_actions_still_come_from_sb3(env):
    model = SAC("MlpPolicy", env, seed=5, device="cpu")
    obs = _observations(env, 256)
    agent = RLAgent(model)
    deterministic = agent.predict(obs)[0]
    stochastic = agent.predict(obs, deterministic=False)[0]
    assert np.abs(stochastic - deterministic).mean() > 0.05
