"""rl_agents.config and prepare_hyperparams: rl-zoo3 files, overrides and their resolution."""

from collections import OrderedDict

import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3", reason="optional extra 'rl' (stable-baselines3, sb3-contrib, torch): pip install -e '.[rl]'")

from atls_gym import ENV_ID  # noqa: E402
from rl_agents.config import (ALGOS, HYPERPARAMS_DIR, algo_class, load_hyperparams, load_yaml,  # noqa: E402
                              parse_overrides, read_hyperparams_file, resolve)
from rl_agents.train import ACTION_REPEAT, CURRICULUM_CALLBACK, CURRICULUM_WRAPPER, prepare_hyperparams  # noqa: E402


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_packaged_files_resolve(algo):
    hp = load_hyperparams(algo)
    res = resolve(hp)
    assert res.n_timesteps >= 100_000 and res.normalize
    if algo == "ppo":   # the native env's recipe: 10 Hz, the reverse curriculum
        assert ACTION_REPEAT not in dict(res.env_wrapper) and res.n_envs == 128
        assert dict(res.env_wrapper)[CURRICULUM_WRAPPER]["easy"] == "trailer"
    else:
        assert dict(res.env_wrapper)[ACTION_REPEAT] == {"repeat": 4}
    assert CURRICULUM_WRAPPER in dict(res.env_wrapper) and CURRICULUM_CALLBACK in dict(res.callbacks)
    assert isinstance(res.model_kwargs["policy_kwargs"], dict)
    assert algo_class(algo).__name__ == ALGOS[algo][1]


@pytest.mark.parametrize("path", sorted(HYPERPARAMS_DIR.glob("*.yml")), ids=lambda p: p.name)
def test_every_recipe_file_resolves_with_a_known_env(path):
    """The recipes the README gives as `atls train --config FILE` lines: each one resolves, and its env
    keyword arguments build the env (a misspelt reward preset or scenario fails here, not 10 minutes in)."""
    import gymnasium as gym

    res = resolve(read_hyperparams_file(path))
    assert res.n_timesteps >= 10_000
    gym.make(ENV_ID, **res.env_kwargs).close()


def test_zoo_module_form_matches_yaml():
    import importlib

    for algo in ALGOS:
        module = importlib.import_module(f"rl_agents.hyperparams.{algo}")
        assert module.hyperparams[ENV_ID] == read_hyperparams_file(HYPERPARAMS_DIR / f"{algo}.yml")


def test_unknown_algo_and_missing_env_key(tmp_path):
    with pytest.raises(ValueError, match="choose one of sac, td3, ppo, tqc"):
        algo_class("dqn")
    path = tmp_path / "other.yml"
    path.write_text("Pendulum-v1:\n  n_timesteps: 10\n  policy: MlpPolicy\n")
    with pytest.raises(ValueError, match="no entry for 'TrailerLoading-v0'.*Pendulum-v1"):
        read_hyperparams_file(path)
    with pytest.raises(ValueError, match="cannot read"):
        read_hyperparams_file(tmp_path / "missing.yml")


def test_parse_overrides_like_rl_zoo3():
    got = parse_overrides(["learning_rate:1e-3", "batch_size:64", "policy_kwargs:dict(net_arch=[64, 64])",
                           "learning_rate_2:lin_7e-4", "train_freq:[1, 'episode']"])
    assert got == {"learning_rate": 1e-3, "batch_size": 64, "policy_kwargs": "dict(net_arch=[64, 64])",
                   "learning_rate_2": "lin_7e-4", "train_freq": [1, "episode"]}
    with pytest.raises(ValueError, match="key:value"):
        parse_overrides(["learning_rate=1e-3"])


def test_resolve_processes_strings_and_schedules():
    hp = {"n_timesteps": 1e3, "policy": "MlpPolicy", "normalize": "dict(norm_obs=True, norm_reward=False)",
          "gamma": 0.98, "learning_rate": "lin_0.001", "train_freq": [1, "episode"],
          "policy_kwargs": "dict(net_arch=[8], activation_fn=nn.Tanh)", "noise_type": "normal", "noise_std": 0.3}
    res = resolve(hp)
    assert res.n_timesteps == 1000 and res.n_envs == 1
    assert res.normalize_kwargs == {"norm_obs": True, "norm_reward": False, "gamma": 0.98}
    lr = res.model_kwargs["learning_rate"]
    assert lr(1.0) == pytest.approx(1e-3) and lr(0.5) == pytest.approx(5e-4)
    assert res.model_kwargs["train_freq"] == (1, "episode")
    import torch

    assert res.model_kwargs["policy_kwargs"] == {"net_arch": [8], "activation_fn": torch.nn.Tanh}
    np.testing.assert_allclose(res.model_kwargs["action_noise"]._sigma, [0.3, 0.3])
    assert "noise_type" not in res.model_kwargs and "normalize" not in res.model_kwargs
    assert res.raw == hp  # the file form is kept for config.yml


@pytest.mark.parametrize("bad, match", [
    ({"policy": "MlpPolicy"}, "n_timesteps"),
    ({"n_timesteps": 10, "policy": "MlpPolicy", "frame_stack": 4}, "frame_stack"),
    ({"n_timesteps": 10, "policy": "MlpPolicy", "learning_rate": "exp_0.1"}, "lin_0.001"),
    ({"n_timesteps": 10, "policy": "MlpPolicy", "policy_kwargs": "dict(net_arch="}, "does not evaluate"),
    ({"n_timesteps": 10, "policy": "MlpPolicy", "policy_kwargs": "[1, 2]"}, "must evaluate to a dict"),
    ({"n_timesteps": 10, "policy": "MlpPolicy", "normalize": 3}, "normalize"),
    ({"n_timesteps": 10, "policy": "MlpPolicy", "env_wrapper": [{"a": {}, "b": {}}]}, "env_wrapper"),
])
def test_resolve_rejects_bad_values(bad, match):
    with pytest.raises(ValueError, match=match):
        resolve(bad)


def test_prepare_hyperparams_precedence_and_switches(tmp_path):
    hp = prepare_hyperparams("sac", overrides={"learning_rate": 1e-3, "n_timesteps": 5},
                             timesteps=7, n_envs=3, scenario="calm", action_repeat=2, curriculum=False)
    assert hp["learning_rate"] == 1e-3 and hp["n_timesteps"] == 7 and hp["n_envs"] == 3
    assert hp["env_kwargs"] == {"scenario": "calm"}
    assert hp["env_wrapper"] == [{ACTION_REPEAT: {"repeat": 2}}]
    assert "callback" not in hp
    off = prepare_hyperparams("sac", action_repeat=1, curriculum=False)
    assert "env_wrapper" not in off
    path = tmp_path / "plain.yml"
    path.write_text(f"{ENV_ID}:\n  n_timesteps: 10\n  policy: MlpPolicy\n")
    on = prepare_hyperparams("sac", path, curriculum=True)
    assert on["env_wrapper"] == [CURRICULUM_WRAPPER]
    assert list(on["callback"][0]) == [CURRICULUM_CALLBACK]
    with pytest.raises(ValueError, match="action_repeat"):
        prepare_hyperparams("sac", action_repeat=0)
    # --sensors reaches the envs of training and evaluation through env_kwargs
    import gymnasium as gym

    from atls_gym.sensors import SENSOR_PRESETS
    sens = prepare_hyperparams("sac", scenario="calm", sensors="degraded")
    assert sens["env_kwargs"] == {"scenario": "calm", "sensors": "degraded"}
    env = gym.make(ENV_ID, **resolve(sens).env_kwargs)
    assert env.unwrapped.sensors == SENSOR_PRESETS["degraded"] != SENSOR_PRESETS["paper"]


def test_reads_rl_zoo3_ordered_dict_config(tmp_path):
    # rl-zoo3 writes its config.yml with yaml.dump of an OrderedDict; read it without an unsafe loader.
    path = tmp_path / "config.yml"
    path.write_text(yaml.dump(OrderedDict([("env_wrapper", [{ACTION_REPEAT: {"repeat": 3}}]), ("normalize", True)])))
    assert load_yaml(path) == {"env_wrapper": [{ACTION_REPEAT: {"repeat": 3}}], "normalize": True}
