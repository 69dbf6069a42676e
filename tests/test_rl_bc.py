"""Behaviour cloning: demonstrations from a teacher, cloning into each policy type, the warm start in train()."""

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import atls_gym  # noqa: E402,F401
from atls_gym import ENV_ID  # noqa: E402
from rl_agents.bc import Demonstrations, collect_demonstrations, mpc_teacher, pretrain  # noqa: E402
from rl_agents.train import BCOptions, train  # noqa: E402


class Steer:
    """A scripted teacher: slow ahead, steering towards the trailer axis (y = 0) with the heading."""

    def __init__(self):
        self.resets = 0

    def __call__(self, obs):
        y, sin_psi = float(obs[1]), float(obs[3])
        # Positive azimuth turns the boat to starboard going ahead: steer right when left of the axis.
        return np.array([0.45, np.clip(0.05 * y + 1.5 * sin_psi, -1, 1)], dtype=np.float32)

    def reset(self):
        self.resets += 1


def _demos(episodes=2, steps=150):
    env = gym.make(ENV_ID, scenario="calm", max_episode_steps=steps)
    teacher = Steer()
    demos = collect_demonstrations(env, teacher, episodes, seed=0)
    return demos, teacher


def test_collect_demonstrations_pairs_and_outcomes(tmp_path):
    demos, teacher = _demos()
    assert teacher.resets == 2 and len(demos.successes) == 2
    assert demos.observations.shape == (300, 13) and demos.actions.shape == (300, 2)
    np.testing.assert_allclose(demos.actions[0], Steer()(demos.observations[0]), atol=1e-6)
    demos.save(tmp_path / "d.npz")
    again = Demonstrations.load(tmp_path / "d.npz")
    np.testing.assert_array_equal(again.observations, demos.observations)
    assert again.successes == demos.successes
    env = gym.make(ENV_ID, scenario="calm", max_episode_steps=20)
    none = collect_demonstrations(env, Steer(), 1, only_successful=True)  # 2 s: never loads
    assert len(none) == 0 and none.successes == [False]
    with pytest.raises(ValueError, match="no demonstrations"):
        pretrain(object(), none)
    with pytest.raises(ValueError, match="cannot read demonstrations"):
        Demonstrations.load(tmp_path / "missing.npz")


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo"])
def test_pretrain_clones_the_teacher(algo):
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from rl_agents.config import make_single_env

    demos, _ = _demos()
    venv = VecNormalize(make_vec_env(make_single_env, 1, seed=0, env_kwargs={"scenario": "calm"}), norm_reward=False)
    cls = {"sac": SAC, "td3": TD3, "ppo": PPO}[algo]
    model = cls("MlpPolicy", venv, policy_kwargs={"net_arch": [32, 32]}, seed=0, device="cpu")

    def error():
        pred, _ = model.predict(venv.normalize_obs(demos.observations), deterministic=True)
        return float(np.mean((pred - demos.actions) ** 2))

    before = error()
    losses = pretrain(model, demos, venv, epochs=30, batch_size=64, learning_rate=3e-3)
    assert losses[-1] < losses[0] / 5
    assert error() < before / 5 and error() < 0.01
    assert venv.obs_rms.count > len(demos)  # statistics updated with the demonstrations
    if algo == "td3":
        for a, b in zip(model.actor.parameters(), model.actor_target.parameters()):
            assert np.array_equal(a.detach().numpy(), b.detach().numpy())


def test_train_with_a_warm_start(tmp_path):
    teacher = Steer()
    result = train("sac", tmp_path, overrides={"env_kwargs": {"scenario": "calm", "max_episode_steps": 100},
                                               "learning_starts": 50, "batch_size": 32, "buffer_size": 1000,
                                               "policy_kwargs": "dict(net_arch=[32])"},
                   timesteps=60, eval_freq=0, checkpoint_freq=0, progress_bar=False, verbose=0,
                   bc=BCOptions(teacher=teacher, episodes=2, only_successful=False, epochs=10))
    assert teacher.resets == 2 and (tmp_path / "demonstrations.npz").is_file()
    assert result.bc_losses[-1] < result.bc_losses[0]
    # Reusing the saved demonstrations needs no teacher.
    again = train("sac", tmp_path / "again", overrides={"env_kwargs": {"scenario": "calm", "max_episode_steps": 100},
                                                        "policy_kwargs": "dict(net_arch=[32])", "buffer_size": 1000},
                  timesteps=10, eval_freq=0, checkpoint_freq=0, progress_bar=False, verbose=0,
                  bc=BCOptions(teacher=None, demos=str(tmp_path / "demonstrations.npz"), epochs=2))
    assert len(again.bc_losses) == 2


@pytest.mark.slow
def test_mpc_teacher_gives_actions():
    pytest.importorskip("mpc_agent")
    env = gym.make(ENV_ID, scenario="calm")
    teacher = mpc_teacher(env)
    obs, _ = env.reset(seed=0)
    teacher.reset()
    action = teacher(obs)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1) and np.all(np.isfinite(action))
