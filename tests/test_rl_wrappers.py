"""rl_agents.wrappers and rl_agents.curriculum."""

import math

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="optional extra 'rl' (stable-baselines3, sb3-contrib, torch): pip install -e '.[rl]'")

import atls_gym  # noqa: E402,F401
from atls_gym import ENV_ID  # noqa: E402
from atls_gym.scenarios import SCENARIOS  # noqa: E402
from rl_agents.curriculum import (TRAILER_START, CurriculumCallback, CurriculumWrapper, StartCurriculum,  # noqa: E402
                                  interpolate_scenario)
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


# -- the reverse curriculum (from the trailer outward) --------------------------------------------------------

def _start(info):
    """(CG distance to the docking point [m], bearing off the axis [rad], heading offset [rad], surge [m/s])."""
    x, y, psi, u = (float(v) for v in info["true_state"][:4])
    toward = math.atan2(-y, -x)
    return math.hypot(x, y), math.atan2(y, -x), math.atan2(math.sin(psi - toward), math.cos(psi - toward)), u


def test_reverse_curriculum_starts_lined_up_a_few_metres_behind_the_mouth():
    env = CurriculumWrapper(gym.make(ENV_ID, scenario="paper"), easy="trailer", difficulty=0.0)
    eps = 1e-9
    for seed in range(30):
        _, info = env.reset(seed=seed)
        distance, bearing, offset, surge = _start(info)
        assert TRAILER_START.distance[0] - eps <= distance <= TRAILER_START.distance[1] + eps
        assert abs(bearing) <= TRAILER_START.bearing + eps and abs(offset) <= TRAILER_START.heading_offset + eps
        assert 0.0 <= surge <= 0.5 + eps and info["wind_mean"][0] == 0.0   # (speed, direction)
        assert info["curriculum_difficulty"] == 0.0 and info["longitudinal_error"] < 0.0   # short of the stop


def test_reverse_curriculum_widens_distance_angles_and_wind_up_to_paper():
    paper = SCENARIOS["paper"]
    cur = StartCurriculum("trailer", difficulty=0.0, hard=paper)
    assert cur.scenario_at(0.0) is TRAILER_START and cur.scenario_at(1.0) is paper
    steps = [cur.scenario_at(d) for d in np.linspace(0.0, 1.0, 11)]
    for key in (lambda s: s.distance[0], lambda s: s.distance[1], lambda s: s.bearing, lambda s: s.heading_offset,
                lambda s: s.wind_speed_mean, lambda s: s.wind_speed_range[1]):
        values = [key(s) for s in steps]
        assert all(b > a for a, b in zip(values, values[1:])), values   # every step widens it
    # The frontier is what set_difficulty moved it to; the env's starts then come from there.
    cur.set_difficulty(0.5)
    scenario, difficulty = cur.draw(np.random.default_rng(0))
    assert difficulty == 0.5 and scenario.distance == pytest.approx(((12 + 50) / 2, (18 + 120) / 2))
    with pytest.raises(ValueError, match="difficulty"):
        cur.set_difficulty(1.5)
    with pytest.raises(ValueError, match="unknown curriculum start 'dock'"):
        StartCurriculum("dock")
    with pytest.raises(ValueError, match="replay"):
        StartCurriculum("trailer", replay=1.0)
    with pytest.raises(ValueError, match="no hard end"):
        StartCurriculum("trailer").draw(np.random.default_rng(0))


def test_replayed_starts_are_easier_ones_uniform_below_the_frontier():
    cur = StartCurriculum("trailer", difficulty=0.6, replay=0.3, hard=SCENARIOS["paper"])
    rng = np.random.default_rng(1)
    draws = [cur.draw(rng) for _ in range(4000)]
    d = np.array([difficulty for _, difficulty in draws])
    assert np.mean(d == 0.6) == pytest.approx(0.7, abs=0.03)
    easier = d[d < 0.6]
    assert easier.min() >= 0.0 and np.mean(easier) == pytest.approx(0.3, abs=0.02)
    scenario, difficulty = next(x for x in draws if x[1] < 0.6)
    assert scenario == cur.scenario_at(difficulty)
    # In the wrapper the draws come from its own generator, seeded by reset(seed=...): repeatable.
    runs = []
    for _ in range(2):
        env = CurriculumWrapper(gym.make(ENV_ID, scenario="paper"), easy="trailer", difficulty=0.6, replay=0.3)
        runs.append([env.reset(seed=5)[1]["curriculum_difficulty"]] + [env.reset()[1]["curriculum_difficulty"]
                                                                       for _ in range(20)])
    assert runs[0] == runs[1] and min(runs[0]) < 0.6 and 0.6 in runs[0]


class _FakeModel:
    """What CurriculumCallback uses of an SB3 model: a logger and a vector env with env_method."""

    def __init__(self, pushed):
        self.pushed = pushed
        self.logger = type("L", (), {"record": staticmethod(lambda *a: None)})()

    def get_env(self):
        pushed = self.pushed

        class _Venv:
            def env_method(self, name, difficulty):
                pushed.append(difficulty)
        return _Venv()


def test_callback_judges_only_the_episodes_started_at_the_frontier():
    pushed: list[float] = []
    cb = CurriculumCallback(start=0.5, success_threshold=1.0, increment=0.1, window=3)
    cb.init_callback(_FakeModel(pushed))
    cb.num_timesteps = 0
    cb._on_training_start()
    replayed = {"is_success": True, "curriculum_difficulty": 0.2}
    frontier = {"is_success": True, "curriculum_difficulty": 0.5}
    cb.locals = {"dones": [True, True, False], "infos": [replayed, replayed, frontier]}
    for _ in range(5):
        cb._on_step()
    assert cb.difficulty == 0.5   # loaded easier starts earn nothing
    cb.locals = {"dones": [True, True, True], "infos": [frontier, frontier, {**frontier, "is_success": False}]}
    cb._on_step()
    assert cb.difficulty == 0.5   # 2 of 3 at the frontier: below the threshold
    cb.locals = {"dones": [True, True, True], "infos": [frontier] * 3}
    cb._on_step()
    assert cb.difficulty == pytest.approx(0.6) and pushed[-1] == pytest.approx(0.6)
    # A resumed run goes on from the state of this one.
    again = CurriculumCallback(start=0.5, success_threshold=1.0, increment=0.1, window=3)
    again.restore(cb.state())
    assert (again.earned, again.difficulty) == (cb.earned, cb.difficulty)
