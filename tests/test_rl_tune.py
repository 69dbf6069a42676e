"""A tiny local ``atls tune`` sweep: two trials, reports, early-stopping scheduler, best config written."""

import csv

import pytest
import yaml

pytest.importorskip("stable_baselines3", reason="optional extra 'rl' (stable-baselines3, sb3-contrib, torch): pip install -e '.[rl]'")

from rl_agents.config import read_hyperparams_file  # noqa: E402
from rl_agents.train import prepare_hyperparams  # noqa: E402
from rl_agents.tune import default_search_space, load_search_space  # noqa: E402


def test_default_space_covers_only_the_files_keys():
    sac = default_search_space(prepare_hyperparams("sac"))
    assert set(sac) == {"learning_rate", "tau", "batch_size", "gamma"}
    assert sac["learning_rate"]["loguniform"] == pytest.approx([1e-4, 9e-4])
    assert sac["batch_size"] == {"choice": [128, 256, 512]}
    ppo = default_search_space(prepare_hyperparams("ppo"))
    assert {"n_steps", "gae_lambda", "clip_range", "n_epochs"} <= set(ppo) and "tau" not in ppo


def test_search_space_file_is_checked(tmp_path):
    hp = prepare_hyperparams("sac")
    path = tmp_path / "space.yml"
    path.write_text("learning_rate: {loguniform: [1.0e-4, 1.0e-3]}\nbatch_size: {choice: [64, 128]}\n")
    assert load_search_space(path, hp)["batch_size"] == {"choice": [64, 128]}
    for text, match in [("n_steps: {choice: [8]}", "not in the hyper-parameter file"),
                        ("gamma: {normal: [0.9, 0.99]}", "must be one of"),
                        ("gamma: {uniform: [0.99, 0.9]}", "low < high"),
                        ("tau: {loguniform: [0, 0.1]}", "positive")]:
        path.write_text(text)
        with pytest.raises(ValueError, match=match):
            load_search_space(path, hp)


@pytest.mark.slow
def test_tiny_tune_run(tmp_path):
    pytest.importorskip("ray.tune", reason="optional extra 'cluster' (Ray Tune): pip install -e '.[cluster]'")
    from atls_gym.cli import main as atls_main

    out = tmp_path / "sweep"
    code = atls_main(["tune", "--algo", "sac", "--scenario", "calm", "--samples", "2", "--timesteps", "96",
                      "--eval-freq", "48", "--eval-episodes", "1", "--cpus", "2", "--concurrent", "1",
                      "--out", str(out),
                      "-params", "learning_starts:16", "batch_size:16", "buffer_size:500",
                      "policy_kwargs:dict(net_arch=[8])", "env_kwargs:{'scenario': 'calm', 'max_episode_steps': 100}"])
    assert code == 0
    best = yaml.safe_load((out / "best_config.yml").read_text())
    assert best["atls_tune"]["trials"] == 2
    assert set(best["atls_tune"]["search_space"]) == {"learning_rate", "tau", "batch_size", "gamma"}
    hp = read_hyperparams_file(out / "best_config.yml")  # usable as atls train --config
    assert hp["n_timesteps"] == 96 and hp["batch_size"] in (8, 16, 32)
    with open(out / "trials.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 and all(row["error"] == "" for row in rows)
    assert all(int(row["reports"]) >= 1 for row in rows)


def test_first_update_is_the_worst_case_over_the_space():
    from rl_agents.config import resolve
    from rl_agents.tune import first_update

    ppo = resolve(prepare_hyperparams("ppo"))   # n_steps 128 per env, 128 envs; the default space doubles n_steps
    assert first_update("ppo", ppo) == (16384, "n_steps 128 x n_envs 128")
    assert first_update("ppo", ppo, default_search_space(ppo.raw))[0] == 32768
    sac = resolve(prepare_hyperparams("sac", overrides={"learning_starts": 100, "train_freq": 8}))
    assert first_update("sac", sac)[0] == 104   # the first rollout of 8 steps that ends past 100
    sac = resolve(prepare_hyperparams("sac", overrides={"learning_starts": 96, "train_freq": [4, "step"]}))
    assert first_update("sac", sac)[0] == 100
    td3 = resolve({k: v for k, v in prepare_hyperparams("td3").items() if k != "learning_starts"})
    assert first_update("td3", td3)[0] == 101   # SB3's default learning_starts, 100


def test_tune_warns_when_trials_report_before_their_first_update(tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    from rl_agents.tune import tune

    class Stop(Exception):
        pass

    def stop(*args, **kwargs):
        raise Stop

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", stop)   # everything before Ray starts runs, then stop
    with pytest.warns(UserWarning, match=r"first evaluation \(every 1000 timesteps\) comes before SAC's first "
                                         r"update \(after 5001 timesteps"):
        with pytest.raises(Stop):
            tune("sac", tmp_path / "sweep", timesteps=20_000, eval_freq=1000)
