"""Training, saving, reloading and evaluating every algorithm; load_agent; the atls train command."""

import gymnasium as gym
import numpy as np
import pytest
import yaml

RL_EXTRA = "optional extra 'rl' (stable-baselines3, sb3-contrib, torch): pip install -e '.[rl]'"
pytest.importorskip("stable_baselines3", reason=RL_EXTRA)
pytest.importorskip("sb3_contrib", reason=RL_EXTRA)

import atls_gym  # noqa: E402,F401
from atls_gym import ENV_ID  # noqa: E402
from atls_gym.cli import main as atls_main  # noqa: E402
from atls_gym.trailer import LOADED, RUNNING  # noqa: E402
from rl_agents import load_agent  # noqa: E402
from rl_agents.numpy_policy import numpy_policy  # noqa: E402
from rl_agents.train import prepare_hyperparams, train  # noqa: E402
from rl_agents.wrappers import ActionRepeat  # noqa: E402

# Few hundred steps, tiny nets, 200-step (20 s) calm episodes: the whole pipeline, not learning.
SHORT = {"env_kwargs": {"scenario": "calm", "max_episode_steps": 200}}
OFF_POLICY = {**SHORT, "learning_starts": 50, "batch_size": 32, "buffer_size": 1000}
TINY = {
    "sac": {**OFF_POLICY, "policy_kwargs": "dict(net_arch=[16])"},
    "td3": {**OFF_POLICY, "policy_kwargs": "dict(net_arch=[16])"},
    "tqc": {**OFF_POLICY, "policy_kwargs": "dict(net_arch=[16], n_critics=2, n_quantiles=5)"},
    "ppo": {**SHORT, "n_envs": 2, "n_steps": 64, "batch_size": 32, "n_epochs": 2,
            "policy_kwargs": "dict(net_arch=[16])"},
}
FAST = {"progress_bar": False, "verbose": 0, "vec_env": "dummy", "eval_episodes": 2}


def _episode(env, agent, seed):
    """Run one episode; (steps, terminated, truncated, last info, observations, actions)."""
    obs, _ = env.reset(seed=seed)
    agent.reset()
    done, steps = False, 0
    observations, actions = [], []
    while not done:
        action, _ = agent.predict(obs, deterministic=True)
        assert action.shape == (2,) and np.all(np.abs(action) <= 1)
        observations.append(obs)
        actions.append(action)
        obs, _, term, trunc, info = env.step(action)
        done, steps = term or trunc, steps + 1
    return steps, term, trunc, info, np.array(observations), np.array(actions)


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo", "tqc"])
def test_train_save_reload_evaluate(algo, tmp_path):
    out = tmp_path / algo
    result = train(algo, out, overrides=TINY[algo], timesteps=256, eval_freq=128, checkpoint_freq=128,
                   action_repeat=4, **FAST)
    assert result.timesteps >= 256
    for name in ("model.zip", "vecnormalize.pkl", "config.yml", "best/best_model.zip", "best/vecnormalize.pkl",
                 "eval/evaluations.npz", "checkpoints"):
        assert (out / name).exists(), name
    saved = yaml.safe_load((out / "config.yml").read_text())
    assert saved[ENV_ID]["n_timesteps"] == 256 and saved["atls_train"]["algo"] == algo
    assert saved["atls_train"]["wall_time_s"] > 0
    evals = np.load(out / "eval" / "evaluations.npz")
    assert evals["successes"].shape == (2, 2)  # EvalCallback saw info["is_success"]

    env = gym.make(ENV_ID, scenario="calm", max_episode_steps=200)
    agent = load_agent(f"{algo}:{out}", env)
    assert agent.action_repeat == 4 and agent.vec_normalize is not None and not agent.vec_normalize.training
    steps, term, trunc, info, observations, actions = _episode(env, agent, seed=1)
    # The episode ends as the env's rules say: truncated at the 200-step limit while still running, or
    # terminated earlier with a final status, a success exactly when loaded.
    if trunc and not term:
        assert steps == 200 and info["status"] == RUNNING and not info["is_success"]
    else:
        assert term and steps <= 200 and info["status"] != RUNNING
        assert info["is_success"] == (info["status"] == LOADED)
    # It acts as the trained model on the statistics of training: a decision every 4 steps (the action
    # repeat), SB3's predict on the observation normalised as in training, held in between.
    model = result.model
    decisions = observations[::4]
    expected, _ = model.predict(model.get_vec_normalize_env().normalize_obs(decisions), deterministic=True)
    np.testing.assert_allclose(actions[::4], expected, rtol=0, atol=2e-5)
    np.testing.assert_array_equal(actions, np.repeat(actions[::4], 4, axis=0)[:len(actions)])
    for path in (out / "best" / "best_model.zip", next((out / "checkpoints").glob("model_*_steps.zip"))):
        assert load_agent(f"{algo}:{path}", env).vec_normalize is not None


def test_vecnormalize_round_trip_acts_identically(tmp_path):
    result = train("sac", tmp_path, overrides=TINY["sac"], timesteps=200, eval_freq=0, checkpoint_freq=0, **FAST)
    env = gym.make(ENV_ID)
    obs = np.stack([env.reset(seed=s)[0] for s in range(8)])
    trained = result.model
    normalized = trained.get_vec_normalize_env().normalize_obs(obs)
    expected, _ = trained.predict(normalized, deterministic=True)
    agent = load_agent(f"sac:{tmp_path / 'model.zip'}", env)
    # the reloaded weights and statistics are the trained ones, exactly: through SB3's predict ...
    np.testing.assert_array_equal(agent.model.predict(agent.vec_normalize.normalize_obs(obs), deterministic=True)[0],
                                  expected)
    # ... and through the agent's own (numpy) forward pass, against the same pass on the trained model
    got, _ = agent.predict(obs, deterministic=True)
    np.testing.assert_array_equal(got, numpy_policy(trained)(normalized))
    # Without the statistics the same weights act differently: the test would notice them missing.
    raw, _ = agent.model.predict(obs, deterministic=True)
    assert not np.allclose(raw, expected)


def test_reloaded_agent_replays_the_action_repeat_of_training(tmp_path):
    result = train("ppo", tmp_path, overrides={**TINY["ppo"], "n_envs": 1}, timesteps=64, eval_freq=0,
                   checkpoint_freq=0, action_repeat=4, **FAST)
    model, vn = result.model, result.model.get_vec_normalize_env()
    plain = gym.make(ENV_ID, scenario="calm")
    wrapped = ActionRepeat(gym.make(ENV_ID, scenario="calm"), repeat=4)
    agent = load_agent(f"ppo:{tmp_path}", plain)
    o1, _ = plain.reset(seed=3)
    o2, _ = wrapped.reset(seed=3)
    agent.reset()
    for t in range(120):
        if t % 4 == 0:
            a = numpy_policy(model)(vn.normalize_obs(o2[None]))  # the agent's forward pass, bit for bit
            o2, *_ = wrapped.step(a[0])
        o1, *_ = plain.step(agent.predict(o1)[0])
        if t % 4 == 3:
            np.testing.assert_array_equal(o1, o2)
    # episode_start=True forces a fresh decision mid-block, as a new episode needs.
    agent.predict(o1)
    assert agent._age[0] == 1
    agent.predict(o1, episode_start=True)
    assert agent._age[0] == 1


def test_config_override_reaches_the_model(tmp_path):
    overrides = {**TINY["sac"], "learning_rate": 0.0123, "batch_size": 16, "gamma": 0.95}
    train("sac", tmp_path, overrides=overrides, timesteps=100, action_repeat=2, curriculum=False, eval_freq=0,
          checkpoint_freq=0, **FAST)
    saved = yaml.safe_load((tmp_path / "config.yml").read_text())[ENV_ID]
    assert (saved["learning_rate"], saved["batch_size"], saved["gamma"]) == (0.0123, 16, 0.95)
    assert saved["env_wrapper"] == [{"rl_agents.wrappers.ActionRepeat": {"repeat": 2}}]
    agent = load_agent(f"sac:{tmp_path}")
    assert agent.model.batch_size == 16 and agent.model.gamma == 0.95 and agent.action_repeat == 2
    assert agent.model.learning_rate == pytest.approx(0.0123)
    # The saved config is a valid --config: a second run from it uses the same values.
    train("sac", tmp_path / "again", config=tmp_path / "config.yml", timesteps=60, eval_freq=0, checkpoint_freq=0,
          **FAST)
    assert yaml.safe_load((tmp_path / "again" / "config.yml").read_text())[ENV_ID]["batch_size"] == 16


def test_subprocess_envs(tmp_path):
    # SubprocVecEnv: the workers import atls_gym through rl_agents.config.make_single_env.
    result = train("ppo", tmp_path, overrides=TINY["ppo"], timesteps=128, eval_freq=0, checkpoint_freq=0,
                   progress_bar=False, verbose=0, vec_env="subproc")
    assert result.timesteps >= 128 and (tmp_path / "model.zip").exists()


def test_load_agent_errors(tmp_path):
    env = gym.make(ENV_ID)
    with pytest.raises(ValueError, match="unknown algorithm 'dqn'.*sac, td3, ppo, tqc"):
        load_agent("dqn:somewhere", env)
    with pytest.raises(ValueError, match="ALGO:PATH"):
        load_agent("sac", env)
    with pytest.raises(ValueError, match="does not exist"):
        load_agent(f"sac:{tmp_path / 'nothing.zip'}", env)
    with pytest.raises(ValueError, match="no model in"):
        load_agent(f"sac:{tmp_path}", env)
    bad = tmp_path / "model.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=f"cannot load {bad}"):
        load_agent(f"sac:{bad}", env)


def test_load_agent_needs_the_statistics_the_config_names(tmp_path):
    train("sac", tmp_path, overrides=TINY["sac"], timesteps=60, eval_freq=0, checkpoint_freq=0, **FAST)
    (tmp_path / "vecnormalize.pkl").unlink()
    with pytest.raises(ValueError, match="trained with VecNormalize.*vecnormalize.pkl"):
        load_agent(f"sac:{tmp_path}")
    with pytest.raises(ValueError, match="cannot load .* as a PPO model"):
        load_agent(f"ppo:{tmp_path / 'model.zip'}")


def test_atls_train_command(tmp_path, capsys):
    out = tmp_path / "run"
    code = atls_main(["train", "--algo", "sac", "--scenario", "calm", "--timesteps", "120", "--n-envs", "1",
                      "--seed", "3", "--out", str(out), "--tensorboard", "--no-progress-bar", "--verbose", "0",
                      "--eval-freq", "60", "--eval-episodes", "1", "--checkpoint-freq", "0",
                      "-params", "learning_starts:20", "batch_size:16", "policy_kwargs:dict(net_arch=[8])",
                      "buffer_size:500"])
    assert code == 0
    assert "trained SAC for 120 timesteps" in capsys.readouterr().out
    saved = yaml.safe_load((out / "config.yml").read_text())
    assert saved[ENV_ID]["env_kwargs"] == {"scenario": "calm"} and saved["atls_train"]["seed"] == 3
    assert any((out / "tb").rglob("events.out.tfevents.*"))
    assert atls_main(["train", "--algo", "sac", "--out", str(out), "-params", "nonsense"]) == 2
    assert "key:value" in capsys.readouterr().err
    assert atls_main(["train", "--algo", "dqn", "--out", str(out)]) == 2   # argparse's choices, one line
    assert "invalid choice: 'dqn'" in capsys.readouterr().err


def test_interrupted_training_keeps_the_model(tmp_path):
    from stable_baselines3.common.callbacks import BaseCallback

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps >= 30:
                raise KeyboardInterrupt
            return True

    with pytest.raises(KeyboardInterrupt):
        train("sac", tmp_path, overrides=TINY["sac"], timesteps=1000, eval_freq=0, checkpoint_freq=0,
              extra_callbacks=[Interrupt()], **FAST)
    saved = yaml.safe_load((tmp_path / "config.yml").read_text())["atls_train"]
    assert saved["interrupted"] and saved["timesteps_done"] == 30
    assert load_agent(f"sac:{tmp_path}").vec_normalize is not None


def test_training_says_what_timesteps_and_episode_lengths_count():
    from atls_gym.cli import build_parser
    from rl_agents.config import resolve
    from rl_agents.train import counting_note

    note = counting_note(resolve(prepare_hyperparams("sac")))
    assert note.startswith("timesteps count agent decisions, each 4 control steps of 0.1 s (action repeat 4)")
    assert "ep_len_mean and mean_ep_length count control steps" in note
    assert "each one control step" in counting_note(resolve(prepare_hyperparams("sac", action_repeat=1)))
    train = next(a for a in build_parser()._actions if hasattr(a, "choices") and a.choices and "train" in a.choices)
    text = " ".join(train.choices["train"].format_help().split())
    assert "Timesteps count agent decisions" in text and "SB3's ep_len_mean counts control steps" in text


# -- the native batched env and --resume --------------------------------------------------------------------

NATIVE = ["--algo", "ppo", "--vec", "native", "--scenario", "calm", "--no-progress-bar", "--verbose", "0",
          "-params", "n_envs:8", "n_steps:32", "batch_size:64", "n_epochs:1", "policy_kwargs:dict(net_arch=[16])",
          "env_kwargs:{'scenario': 'calm', 'max_episode_steps': 60}"]


def test_atls_train_native_saves_reloads_and_evaluates(tmp_path, capsys):
    out = tmp_path / "run"
    code = atls_main(["train", *NATIVE, "--timesteps", "512", "--out", str(out), "--eval-freq", "256",
                      "--eval-episodes", "3", "--checkpoint-freq", "256"])
    assert code == 0 and "trained PPO for 512 timesteps" in capsys.readouterr().out
    saved = yaml.safe_load((out / "config.yml").read_text())
    assert saved["atls_train"]["vec_env"] == "native" and saved["atls_train"]["timesteps_done"] == 512
    for name in ("model.zip", "vecnormalize.pkl", "best/best_model.zip", "eval/evaluations.npz",
                 "monitor/0.monitor.csv", "checkpoints/model_state_512_steps.json"):
        assert (out / name).exists(), name
    evals = np.load(out / "eval" / "evaluations.npz")
    assert evals["successes"].shape == (2, 3) and list(evals["timesteps"]) == [256, 512]
    assert list(evals["ep_lengths"][0]) == [60, 60, 60]   # one episode per boat of the batched eval env
    curve = (out / "eval" / "curve.csv").read_text().splitlines()
    assert curve[0] == "timesteps,wall_time_s,success_rate,mean_reward" and len(curve) == 3
    assert [int(line.split(",")[0]) for line in curve[1:]] == [256, 512]
    monitor = (out / "monitor" / "0.monitor.csv").read_text().splitlines()
    assert "is_success" in monitor[1] and len(monitor) > 2   # VecMonitor's episodes, with their outcome
    # Reloaded: the agent on a plain single env, 10 Hz, the training statistics.
    env = gym.make(ENV_ID, scenario="calm", max_episode_steps=60)
    agent = load_agent(f"ppo:{out}", env)
    assert agent.action_repeat == 1 and agent.vec_normalize is not None
    steps, term, trunc, info, observations, actions = _episode(env, agent, seed=0)
    assert steps == 60 or term
    model = result_model = agent.model
    expected, _ = result_model.predict(agent.vec_normalize.normalize_obs(observations), deterministic=True)
    np.testing.assert_allclose(actions, expected, rtol=0, atol=2e-5)
    assert model is agent.model
    # atls evaluate runs it as it is.
    assert atls_main(["evaluate", "--agent", f"ppo:{out}", "--scenario", "calm", "--episodes", "2",
                      "--out", str(tmp_path / "eval")]) == 0


def test_native_refuses_wrappers_it_cannot_apply(tmp_path):
    with pytest.raises(ValueError, match="ActionRepeat needs single envs"):
        train("ppo", tmp_path / "x", overrides=TINY["ppo"], timesteps=64, action_repeat=2, vec_env="native",
              progress_bar=False, verbose=0)
    assert not (tmp_path / "x").exists()


def test_shaping_gamma_mismatch_is_warned(tmp_path):
    with pytest.warns(UserWarning, match="shaping discounts with gamma 0.995 but PPO with 0.9"):
        train("ppo", tmp_path, overrides={**TINY["ppo"], "gamma": 0.9}, timesteps=64, eval_freq=0, checkpoint_freq=0,
              **FAST)
    with pytest.raises(ValueError, match="unknown reward preset 'nope'"):
        train("ppo", tmp_path / "x", overrides={**TINY["ppo"], "env_kwargs": {"reward_weights": "nope"}},
              timesteps=64, **FAST)
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("algo", ["sac", "tqc"])
def test_off_policy_on_the_native_env_with_many_envs(algo, tmp_path):
    """SAC/TQC on the batched env: many boats per step and several gradient steps per rollout."""
    overrides = {**TINY[algo], "n_envs": 16, "train_freq": 1, "gradient_steps": 4, "learning_starts": 64}
    result = train(algo, tmp_path, overrides=overrides, timesteps=512, eval_freq=256, checkpoint_freq=0,
                   action_repeat=1, progress_bar=False, verbose=0, vec_env="native", eval_episodes=2)
    assert result.timesteps >= 512
    assert result.model.replay_buffer.pos > 0 and result.model.replay_buffer.n_envs == 16
    assert result.model._n_updates == 4 * (512 - 64) // 16   # gradient_steps per call of 16 boat-steps
    assert yaml.safe_load((tmp_path / "config.yml").read_text())["atls_train"]["vec_env"] == "native"


@pytest.mark.slow
def test_resume_after_a_kill(tmp_path):
    """A run killed (SIGKILL) after its first checkpoints goes on from the latest with --resume, to the end."""
    import json
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    args = [sys.executable, "-m", "atls_gym.cli", "train", *NATIVE, "--timesteps", "20480", "--out", str(out),
            "--eval-freq", "512", "--eval-episodes", "2", "--checkpoint-freq", "512"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 400
        while len(list((out / "checkpoints").glob("model_state_*_steps.json"))) < 2:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "no checkpoint in time"
            time.sleep(0.2)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    states = sorted(int(p.name.split("_")[2]) for p in (out / "checkpoints").glob("model_state_*_steps.json"))
    last = states[-1]
    assert last < 20480 and not (out / "model.zip").exists()
    first_curve = (out / "eval" / "curve.csv").read_text().splitlines()[1:]
    done = subprocess.run(args + ["--resume"], capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    saved = yaml.safe_load((out / "config.yml").read_text())["atls_train"]
    assert saved["timesteps_done"] == 20480 and saved["resumed_from"] == [last]
    state = json.loads((out / "checkpoints" / f"model_state_{last}_steps.json").read_text())
    assert saved["wall_time_s"] > state["wall_time_s"]   # the wall time adds up over the two runs
    curve = [line.split(",") for line in (out / "eval" / "curve.csv").read_text().splitlines()[1:]]
    steps = [int(row[0]) for row in curve]
    assert steps == sorted(set(steps)) and steps[-1] == 20480   # the evaluations after the checkpoint, made again
    kept = [row for row in first_curve if int(row.split(",")[0]) <= last]
    assert [",".join(row) for row in curve[:len(kept)]] == kept and kept   # kept from before the kill
    evals = np.load(out / "eval" / "evaluations.npz")
    assert list(evals["timesteps"]) == steps
    assert (out / "monitor" / "1.monitor.csv").exists()                               # the second run's episodes
    # Resuming a finished run does nothing; different hyper-parameters are refused.
    again = subprocess.run(args + ["--resume"], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "is complete" in again.stdout
    bad = subprocess.run([a if a != "n_epochs:1" else "n_epochs:2" for a in args] + ["--resume"],
                         capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "n_epochs" in bad.stderr
