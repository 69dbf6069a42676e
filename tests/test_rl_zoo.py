"""rl-zoo3 trains with the packaged hyper-parameters and enjoys the result; load_agent reads its layout."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("rl_zoo3", reason="optional extra 'zoo' (rl-zoo3): pip install -e '.[zoo]'")

import atls_gym  # noqa: E402,F401
from atls_gym import ENV_ID  # noqa: E402
from rl_agents import load_agent  # noqa: E402

ENV_KWARGS = ["--env-kwargs", "scenario:'calm'", "max_episode_steps:200"]


def _zoo(*args: str) -> str:
    done = subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done.stdout


@pytest.mark.slow
def test_rl_zoo3_train_and_enjoy(tmp_path):
    _zoo("rl_zoo3.train", "--algo", "sac", "--env", ENV_ID, "--gym-packages", "atls_gym",
         "--conf-file", "rl_agents.hyperparams.sac", "-n", "300", "--seed", "1", "--device", "cpu",
         "-params", "learning_starts:50", "batch_size:32", "buffer_size:1000", "policy_kwargs:dict(net_arch=[16])",
         *ENV_KWARGS, "-f", str(tmp_path), "--eval-freq", "150", "--eval-episodes", "2", "--num-threads", "1")
    run = tmp_path / "sac" / f"{ENV_ID}_1"
    assert (run / f"{ENV_ID}.zip").is_file() and (run / ENV_ID / "vecnormalize.pkl").is_file()
    out = _zoo("rl_zoo3.enjoy", "--algo", "sac", "--env", ENV_ID, "--gym-packages", "atls_gym", "-f", str(tmp_path),
               "--exp-id", "1", "-n", "100", "--no-render", "--deterministic", "--device", "cpu", *ENV_KWARGS)
    assert "Episode Length" in out
    # The zoo's layout (model zip, stats and OrderedDict config.yml in a sub-folder) loads as an agent.
    agent = load_agent(f"sac:{run}", gym.make(ENV_ID))
    assert agent.action_repeat == 4 and agent.vec_normalize is not None
    action, _ = agent.predict(np.zeros(13, np.float32))
    assert action.shape == (2,)
