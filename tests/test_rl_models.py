"""The trained models committed under ``rl_agents/models/`` load and act as ``atls evaluate`` runs them."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import atls_gym  # noqa: F401
import rl_agents
from rl_agents import load_agent

MODELS = Path(rl_agents.__file__).parent / "models"
RUNS = sorted(p for p in MODELS.iterdir() if (p / "model.zip").is_file())


def test_the_benchmarked_models_are_committed_and_small():
    assert {p.name for p in RUNS} == {"sac_clone_paper", "ppo_scratch_paper", "ppo_calm_truth"}
    for run in RUNS:
        size = sum(f.stat().st_size for f in run.iterdir() if f.is_file())
        assert size < 5e6, f"{run.name}: {size / 1e6:.1f} MB"
        assert {"model.zip", "vecnormalize.pkl", "config.yml"} <= {f.name for f in run.iterdir()}


@pytest.mark.parametrize("run", RUNS, ids=lambda p: p.name)
def test_a_committed_model_drives_the_env_deterministically(run):
    algo = run.name.split("_")[0]
    actions = []
    for _ in range(2):
        env = gym.make("TrailerLoading-v0", scenario="paper")
        agent = load_agent(f"{algo}:{run}", env)
        obs, _ = env.reset(seed=3)
        agent.reset()
        episode = []
        for _ in range(100):
            action, _ = agent.predict(obs, deterministic=True)
            assert action.shape == (2,) and np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)
            episode.append(action)
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        actions.append(np.asarray(episode))
        env.close()
    np.testing.assert_array_equal(actions[0], actions[1])
    assert np.ptp(actions[0], axis=0).max() > 0.0  # it steers: not a constant output


@pytest.mark.parametrize("run", RUNS, ids=lambda p: p.name)
def test_the_agent_acts_as_sb3s_predict(run):
    algo = run.name.split("_")[0]
    env = gym.make("TrailerLoading-v0", scenario="paper")
    agent = load_agent(f"{algo}:{run}", env)
    obs = np.stack([env.reset(seed=s)[0] for s in range(8)] + [env.observation_space.sample() for _ in range(8)])
    expected, _ = agent.model.predict(agent.vec_normalize.normalize_obs(obs), deterministic=True)
    # the agent computes the actions in numpy (rl_agents.numpy_policy): the same network in float32,
    # summed in another order than torch's
    assert agent._act is not None
    np.testing.assert_allclose(agent.predict(obs)[0], expected, atol=2e-5)
    env.close()


def test_atls_evaluate_runs_a_committed_run_directory(tmp_path):
    import json

    from atls_gym.cli import main

    out = tmp_path / "eval"
    assert main(["evaluate", "--agent", f"sac:{MODELS / 'sac_clone_paper'}", "--episodes", "1", "--out", str(out)]) == 0
    assert json.loads((out / "summary.json").read_text())["episodes"] == 1
