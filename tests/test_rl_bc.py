"""Behaviour cloning: demonstrations from a teacher, cloning into each policy type, the warm start in train()."""

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="optional extra 'rl' (stable-baselines3, sb3-contrib, torch): pip install -e '.[rl]'")

import atls_gym  # noqa: E402,F401
from atls_gym import ENV_ID  # noqa: E402
from rl_agents.bc import Demonstrations, collect_demonstrations, dagger, mpc_teacher, pretrain  # noqa: E402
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


def test_a_driver_steers_while_the_teacher_labels():
    env = gym.make(ENV_ID, scenario="calm", max_episode_steps=60)
    teacher = Steer()
    neutral = lambda obs: np.zeros(2, dtype=np.float32)  # noqa: E731
    demos = collect_demonstrations(env, teacher, 1, seed=0, driver=neutral)
    assert len(demos) == 60 and teacher.resets == 1
    # The boat is on the driver's neutral throughout (engine speed, obs 7, stays 0) ...
    assert np.all(demos.observations[:, 7] == 0.0)
    # ... while every label is the teacher's answer to the state the driver put the boat in.
    np.testing.assert_allclose(demos.actions, np.stack([Steer()(o) for o in demos.observations]), atol=1e-6)


def test_dagger_labels_the_clones_states_and_refits(tmp_path):
    from stable_baselines3 import SAC
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from rl_agents.config import make_single_env

    demos, _ = _demos(episodes=1, steps=80)
    venv = VecNormalize(make_vec_env(make_single_env, 1, seed=0, env_kwargs={"scenario": "calm"}), norm_reward=False)
    model = SAC("MlpPolicy", venv, policy_kwargs={"net_arch": [32, 32]}, seed=0, device="cpu")
    pretrain(model, demos, venv, epochs=5, batch_size=64, learning_rate=3e-3)
    count = venv.obs_rms.count
    teacher = Steer()
    env_kwargs = {"scenario": "calm", "max_episode_steps": 80}
    data, outcomes, losses = dagger(model, teacher, env_kwargs, demos, rounds=2, episodes=1, seed=5,
                                    vec_normalize=venv, epochs=80, batch_size=64, learning_rate=3e-3)
    assert len(outcomes) == 2 and [len(o) for o in outcomes] == [1, 1] and teacher.resets == 2
    assert len(data) == 3 * 80 and len(data.successes) == 3
    new = data.observations[80:]
    assert not np.allclose(new[:80], demos.observations)  # the clone's own trajectory, another seed
    np.testing.assert_allclose(data.actions[80:], np.stack([Steer()(o) for o in new]), atol=1e-6)
    assert venv.obs_rms.count == pytest.approx(count + 160)  # statistics grown once by each new pair
    # In worker processes, after the cloning that left grad-holding tensors in the policy: the same labels.
    data2, outcomes2, _ = dagger(model, Steer(), env_kwargs, demos, rounds=1, episodes=2, seed=5,
                                 vec_normalize=venv, workers=2, epochs=1, batch_size=64)
    assert len(data2) == 3 * 80 and len(outcomes2[0]) == 2
    np.testing.assert_allclose(data2.actions[80:], np.stack([Steer()(o) for o in data2.observations[80:]]), atol=1e-6)
    pred, _ = model.predict(venv.normalize_obs(data.observations), deterministic=True)
    assert float(np.mean((pred - data.actions) ** 2)) < 0.01 and losses[-1] < losses[0]
    with pytest.raises(ValueError, match="rounds >= 1"):
        dagger(model, teacher, env_kwargs, demos, rounds=0, episodes=1)


def test_parallel_collection_is_the_serial_one():
    from rl_agents.bc import collect_parallel

    kwargs = {"scenario": "calm", "max_episode_steps": 40}
    serial = collect_parallel(kwargs, Steer(), 3, seed=7)
    parallel = collect_parallel(kwargs, Steer(), 3, seed=7, workers=2)
    np.testing.assert_array_equal(parallel.observations, serial.observations)
    np.testing.assert_array_equal(parallel.actions, serial.actions)
    assert parallel.successes == serial.successes and len(serial) == 120
    with pytest.raises(ValueError, match="unknown behaviour-cloning teacher 'planner'"):
        collect_parallel(kwargs, "planner", 1)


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
    # DAgger after cloning the saved pairs: the teacher labels the clone's episodes; config.yml counts its loads.
    dag = train("sac", tmp_path / "dagger", overrides={"env_kwargs": {"scenario": "calm", "max_episode_steps": 50},
                                                       "policy_kwargs": "dict(net_arch=[32])", "buffer_size": 1000},
                timesteps=1, eval_freq=0, checkpoint_freq=0, progress_bar=False, verbose=0, action_repeat=1,
                bc=BCOptions(teacher=Steer(), demos=str(tmp_path / "demonstrations.npz"), epochs=2,
                             dagger_rounds=2, dagger_episodes=1))
    saved = Demonstrations.load(tmp_path / "dagger" / "demonstrations.npz")
    assert len(saved) == len(Demonstrations.load(tmp_path / "demonstrations.npz")) + 2 * 50
    import yaml
    settings = yaml.safe_load((tmp_path / "dagger" / "config.yml").read_text())["atls_train"]
    assert settings["bc"]["dagger_rounds"] == 2 and settings["bc"]["dagger_clone_successes"] == [0, 0]
    with pytest.raises(ValueError, match="needs a teacher"):
        train("sac", tmp_path / "no_teacher", timesteps=1, eval_freq=0, checkpoint_freq=0, progress_bar=False,
              verbose=0, bc=BCOptions(teacher=None, demos=str(tmp_path / "demonstrations.npz"), dagger_rounds=1))


@pytest.mark.slow
@pytest.mark.usefixtures("compiled_planner")
def test_mpc_teacher_gives_actions():
    env = gym.make(ENV_ID, scenario="calm")
    teacher = mpc_teacher(env)
    obs, _ = env.reset(seed=0)
    teacher.reset()
    action = teacher(obs)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1) and np.all(np.isfinite(action))
