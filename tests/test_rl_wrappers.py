"""rl_agents.wrappers and rl_agents.curriculum."""

import math

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="optional extra 'rl' (stable-baselines3, sb3-contrib, torch): pip install -e '.[rl]'")

import atls_gym  # noqa: E402,F401
from atls_gym import ENV_ID  # noqa: E402
from atls_gym.scenarios import SCENARIOS  # noqa: E402
from rl_agents.curriculum import CurriculumCallback, CurriculumWrapper, interpolate_scenario  # noqa: E402
from rl_agents.wrappers import ActionRepeat  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402


def test_action_repeat_equals_stepping_by_hand():
    plain, wrapped = gym.make(ENV_ID, scenario="calm"), ActionRepeat(gym.make(ENV_ID, scenario="calm"), repeat=3)
    o1, _ = plain.reset(seed=4)
    o2, _ = wrapped.reset(seed=4)
    actions = np.random.default_rng(0).uniform(-1, 1, (20, 2)).astype(np.float32)
    for a in actions:
        total = 0.0
        for _ in range(3):
            o1, r, term, trunc, info1 = plain.step(a)
            total += r
        o2, r2, term2, trunc2, info2 = wrapped.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert r2 == pytest.approx(total) and (term2, trunc2) == (term, trunc)
        assert info2["is_success"] == info1["is_success"]


def test_action_repeat_stops_at_the_end_of_an_episode():
    env = ActionRepeat(gym.make(ENV_ID, scenario="calm", max_episode_steps=10), repeat=4)
    env.reset(seed=0)
    steps = [env.step(np.zeros(2, np.float32)) for _ in range(3)]
    assert [s[3] for s in steps] == [False, False, True]  # 4 + 4 + 2 control steps: truncated on the 10th
    assert env.unwrapped._elapsed == 10
    with pytest.raises(ValueError, match="repeat"):
        ActionRepeat(gym.make(ENV_ID), repeat=0)


def test_interpolation_ends_and_middle():
    calm, paper = SCENARIOS["calm"], SCENARIOS["paper"]
    assert interpolate_scenario(calm, paper, 0.0) is calm and interpolate_scenario(calm, paper, 1.0) is paper
    mid = interpolate_scenario(calm, paper, 0.5)
    assert mid.distance == pytest.approx(((40 + 50) / 2, (80 + 120) / 2))
    assert mid.heading_offset == pytest.approx((math.radians(30) + math.pi) / 2)
    assert mid.gusts.speed_sigma == pytest.approx(paper.gusts.speed_sigma / 2)  # calm has none
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        interpolate_scenario(calm, paper, 1.5)


@pytest.mark.parametrize("difficulty, scenario", [(0.0, "calm"), (1.0, "paper")])
def test_curriculum_wrapper_ends_are_the_presets(difficulty, scenario):
    wrapped = CurriculumWrapper(gym.make(ENV_ID, scenario="paper"), difficulty=difficulty)
    reference = gym.make(ENV_ID, scenario=scenario)
    for seed in (1, 2):
        o1, info = wrapped.reset(seed=seed)
        o2, _ = reference.reset(seed=seed)
        np.testing.assert_array_equal(o1, o2)
        assert info["curriculum_difficulty"] == difficulty


def test_curriculum_wrapper_difficulty_through_wrappers():
    env = ActionRepeat(CurriculumWrapper(gym.make(ENV_ID)), repeat=2)
    assert env.get_wrapper_attr("difficulty") == 1.0
    env.get_wrapper_attr("set_difficulty")(0.25)  # what VecEnv.env_method does
    env.reset(seed=0)
    assert env.unwrapped.scenario.name == "calm->paper@0.25"
    with pytest.raises(ValueError, match="difficulty"):
        env.get_wrapper_attr("set_difficulty")(-0.1)


def test_curriculum_callback_checks_its_arguments():
    with pytest.raises(ValueError, match="ramp_timesteps, success_threshold"):
        CurriculumCallback()
    with pytest.raises(ValueError, match="success_threshold"):
        CurriculumCallback(success_threshold=1.5)


def test_ten_raises_of_a_tenth_reach_exactly_the_training_scenario():
    class _Model:   # what the callback uses of an SB3 model
        class logger:
            @staticmethod
            def record(*args):
                pass

        @staticmethod
        def get_env():
            class _Venv:
                def env_method(self, name, difficulty):
                    pushed.append(difficulty)
            return _Venv()

    pushed: list[float] = []
    cb = CurriculumCallback(start=0.0, success_threshold=0.6, increment=0.1, window=1)
    cb.init_callback(_Model())
    cb.num_timesteps = 0
    for _ in range(10):
        cb.locals = {"dones": [True], "infos": [{"is_success": True}]}
        cb._on_step()
    assert pushed[-1] == 1.0
    env = CurriculumWrapper(gym.make(ENV_ID, scenario="paper"))
    env.set_difficulty(pushed[-1])
    env.reset(seed=0)
    assert env.unwrapped.scenario.name == "paper"


def test_curriculum_callback_raises_difficulty_during_training():
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from rl_agents.config import make_single_env

    venv = make_vec_env(make_single_env, n_envs=1, seed=0, env_kwargs={"scenario": "paper", "max_episode_steps": 30},
                        wrapper_class=CurriculumWrapper)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=32, n_epochs=1, policy_kwargs={"net_arch": [8]}, seed=0)
    cb = CurriculumCallback(start=0.2, ramp_timesteps=64)
    seen: list[float] = []
    model.learn(128, callback=[cb, _Probe(seen)])
    assert seen[0] == pytest.approx(0.2, abs=0.02) and seen[-1] == 1.0
    assert all(b >= a for a, b in zip(seen, seen[1:]))
    assert venv.get_attr("difficulty") == [1.0]


class _Probe(BaseCallback):
    """Records the wrapper's difficulty after every step."""

    def __init__(self, seen: list[float]) -> None:
        super().__init__()
        self.seen = seen

    def _on_step(self) -> bool:
        self.seen.append(self.training_env.get_attr("difficulty")[0])
        return True
