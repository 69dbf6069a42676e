"""rl_agents.vec.BatchedVecEnv: the same transitions as DummyVecEnv of single envs, and SB3's semantics."""

import math

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="optional extra 'rl' (stable-baselines3, sb3-contrib, torch): pip install -e '.[rl]'")

import atls_gym  # noqa: E402,F401
from atls_gym import ENV_ID  # noqa: E402
from atls_gym.scenarios import Scenario  # noqa: E402
from rl_agents.curriculum import TRAILER_START, StartCurriculum  # noqa: E402
from rl_agents.vec import BatchedVecEnv, make_batched_env  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize  # noqa: E402

# Run-ins at 3-4 m/s from 24-30 m, so random actions end episodes on the trailer, and a short time limit
# ends the others: both kinds of episode end, several times, in a few hundred steps.
RUN_IN = Scenario("run-in", distance=(24.0, 30.0), bearing=math.radians(8.0), heading_offset=math.radians(8.0),
                  speed=(3.0, 4.0), wind_speed_mean=0.0, wind_speed_std=0.0, wind_speed_range=(0.0, 0.0), gusts=None)
KWARGS = {"scenario": RUN_IN, "max_episode_steps": 60}


def _dummy(n, **kwargs):
    return DummyVecEnv([lambda: gym.make(ENV_ID, **kwargs) for _ in range(n)])


def test_same_transitions_as_dummy_vec_env_of_single_envs():
    n, steps = 5, 300
    native = BatchedVecEnv(n, KWARGS, full_infos=True)
    dummy = _dummy(n, **KWARGS)
    native.seed(11)
    dummy.seed(11)
    np.testing.assert_array_equal(native.reset(), dummy.reset())
    rng = np.random.default_rng(3)
    actions = np.stack([rng.uniform(0.4, 1.0, (steps, n)), rng.uniform(-1.0, 1.0, (steps, n))], axis=-1)
    actions = actions.astype(np.float32)
    ends = {"terminated": 0, "truncated": 0}
    for t in range(steps):
        o1, r1, d1, i1 = native.step(actions[t])
        o2, r2, d2, i2 = dummy.step(actions[t])
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        assert r1.dtype == r2.dtype == np.float32 and o1.dtype == o2.dtype == np.float32
        np.testing.assert_array_equal(d1, d2)
        for a, b in zip(i1, i2):
            assert a["TimeLimit.truncated"] == b["TimeLimit.truncated"]
            assert a["is_success"] == b["is_success"] and a["status"] == b["status"]
            assert a.get("failure_reason") == b.get("failure_reason")
            np.testing.assert_array_equal(a["true_state"], b["true_state"])
            assert set(a) == set(b)
            assert ("terminal_observation" in a) == ("terminal_observation" in b)
            if "terminal_observation" in a:
                np.testing.assert_array_equal(a["terminal_observation"], b["terminal_observation"])
                ends["truncated" if a["TimeLimit.truncated"] else "terminated"] += 1
    assert ends["terminated"] >= 3 and ends["truncated"] >= 3, ends   # both kinds were compared


def test_auto_reset_returns_the_new_episode_and_keeps_the_last_observation():
    env = BatchedVecEnv(3, {"scenario": "calm", "max_episode_steps": 5})
    env.seed(0)
    first = env.reset()
    for _ in range(4):
        obs, rewards, dones, infos = env.step(np.zeros((3, 2), np.float32))
        assert not dones.any() and infos == [{}, {}, {}]   # infos only where an episode ended
    obs, rewards, dones, infos = env.step(np.zeros((3, 2), np.float32))
    assert dones.all()
    for i, info in enumerate(infos):
        assert info["TimeLimit.truncated"] and not info["is_success"]
        assert not np.array_equal(info["terminal_observation"], obs[i])   # the new episode's first obs
    # The new episodes continue each boat's generator, as a single env reset without a seed does.
    singles = [gym.make(ENV_ID, scenario="calm", max_episode_steps=5) for _ in range(3)]
    for i, single in enumerate(singles):
        np.testing.assert_array_equal(single.reset(seed=i)[0], first[i])
        for _ in range(5):
            single.step(np.zeros(2, np.float32))
        np.testing.assert_array_equal(single.reset()[0], obs[i])


def test_seed_options_and_reset_infos():
    env = BatchedVecEnv(2, {"scenario": "paper"})
    assert env.seed(40) == [40, 41]
    env.set_options([{"initial_pose": (-30.0, 1.0, 0.1)}, {"initial_pose": (-60.0, -2.0, 0.0)}])
    env.reset()
    x = [info["true_state"][0] for info in env.reset_infos]
    assert x == [-30.0, -60.0]
    # Seeds and options are used once: the next reset continues the generators and draws the starts.
    obs = env.reset()
    single = gym.make(ENV_ID, scenario="paper")
    single.reset(seed=41)
    np.testing.assert_array_equal(single.reset()[0], obs[1])


def test_attributes_and_methods_reach_the_shared_env_and_curriculum():
    curriculum = StartCurriculum("trailer", difficulty=0.0)
    env = BatchedVecEnv(4, {"scenario": "paper"}, curriculum=curriculum, curriculum_seed=0)
    assert env.get_attr("render_mode") == [None] * 4
    assert [s.name for s in env.get_attr("scenario", indices=[1, 2])] == ["paper", "paper"]
    assert env.get_attr("difficulty") == [0.0] * 4
    assert env.env_is_wrapped(gym.Wrapper) == [False] * 4
    env.seed(0)
    env.reset()
    x = np.array([info["true_state"][0] for info in env.reset_infos])
    assert np.all((x <= -12.0 + 1e-9) & (x >= -18.0 - 1e-9))   # the reverse curriculum's first starts
    assert env.env_method("set_difficulty", 1.0) == [None] * 4
    assert curriculum.difficulty == 1.0
    env.set_attr("replay", 0.5)
    assert curriculum.replay == 0.5
    with pytest.raises(ValueError, match="share one env"):
        env.env_method("set_difficulty", 0.5, indices=[0])
    with pytest.raises(ValueError, match="share one env"):
        env.set_attr("replay", 0.1, indices=[1, 2])
    with pytest.raises(IndexError, match="out of range"):
        env.get_attr("scenario", indices=[4])
    with pytest.raises(AttributeError):
        env.get_attr("no_such_attribute")


def test_curriculum_difficulty_of_each_episode_is_in_its_final_info():
    curriculum = StartCurriculum("trailer", difficulty=0.0)
    env = BatchedVecEnv(2, {"scenario": "paper", "max_episode_steps": 3}, curriculum=curriculum, curriculum_seed=1)
    env.seed(0)
    env.reset()
    env.env_method("set_difficulty", 0.5)   # from the next episodes on
    difficulties = []
    for _ in range(6):
        _, _, dones, infos = env.step(np.zeros((2, 2), np.float32))
        difficulties += [info["curriculum_difficulty"] for done, info in zip(dones, infos) if done]
    assert difficulties == [0.0, 0.0, 0.5, 0.5]


def test_vecnormalize_and_vecmonitor_around_it():
    env = VecNormalize(make_batched_env(3, 0, {"scenario": "calm", "max_episode_steps": 4}))
    obs = env.reset()
    assert obs.shape == (3, 13)
    for _ in range(4):
        obs, rewards, dones, infos = env.step(np.zeros((3, 2), np.float32))
    assert dones.all()
    for info in infos:
        assert info["episode"]["l"] == 4 and "is_success" in info   # VecMonitor's episode statistics
    assert env.get_attr("render_mode") == [None] * 3


def test_evaluate_policy_plays_one_seeded_episode_per_boat():
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy

    env = make_batched_env(4, 100, {"scenario": "calm", "max_episode_steps": 20})
    model = PPO("MlpPolicy", env, n_steps=8, batch_size=16, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu")
    env.seed(100)   # (the model's seed reseeded the env; EvalCallback reseeds before every evaluation too)
    returns, lengths = evaluate_policy(model, env, n_eval_episodes=4, deterministic=True, return_episode_rewards=True)
    assert lengths == [20] * 4
    # Boat i played the episode of seed 100 + i: a single env with that seed gives the same return.
    single = gym.make(ENV_ID, scenario="calm", max_episode_steps=20)
    obs, _ = single.reset(seed=102)
    total, done = 0.0, False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, r, term, trunc, _ = single.step(action)
        total, done = total + float(np.float32(r)), term or trunc
    assert returns[2] == pytest.approx(total, rel=1e-5)


def test_the_kernel_steps_on_the_threads_asked_for(monkeypatch):
    import numba

    from atls_gym.envs.trailer_loading_vector import TrailerLoadingVectorEnv

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs two numba threads")
    seen = []
    env = BatchedVecEnv(2, {"scenario": "calm"}, threads=2)
    step = env.venv.step
    env.venv.step = lambda actions: (seen.append(numba.get_num_threads()), step(actions))[1]
    env.reset()
    # as if these 2 boats ran the parallel kernel (they step in the serial one)
    monkeypatch.setattr(TrailerLoadingVectorEnv, "parallel_kernel", True)
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        env.step(np.zeros((2, 2), np.float32))
        assert seen == [2] and numba.get_num_threads() == 1   # two threads in the step, restored after
        env.threads = None
        env.step(np.zeros((2, 2), np.float32))
        assert seen == [2, 1]
    finally:
        numba.set_num_threads(before)
    with pytest.raises(ValueError, match="threads"):
        BatchedVecEnv(2, threads=0)


@pytest.mark.parametrize("boats", [2, 256])
def test_one_thread_steps_the_serial_kernel_and_leaves_numbas_threads_alone(boats, monkeypatch):
    # threads=1 steps the serial kernel whatever the number of boats, and never calls numba's thread
    # functions: they, and the parallel kernel even on one thread, start numba's OpenMP pool, shared with
    # torch's MKL; with it, two trainings on two cores ran 4-10x slower.
    import numba

    from atls_gym.simulator import PARALLEL_MIN_BOATS

    assert BatchedVecEnv(boats, {"scenario": "calm"}, threads=None).venv.unwrapped.parallel_kernel == (
        boats >= PARALLEL_MIN_BOATS)
    env = BatchedVecEnv(boats, {"scenario": "calm"})
    assert env.venv.unwrapped.parallel_kernel is False
    env.reset()

    def refuse(*args):
        raise AssertionError("numba's thread count touched in a step of the serial kernel")

    monkeypatch.setattr(numba, "get_num_threads", refuse)
    monkeypatch.setattr(numba, "set_num_threads", refuse)
    obs, *_ = env.step(np.zeros((boats, 2), np.float32))
    assert obs.shape == (boats, env.observation_space.shape[0]) and np.all(np.isfinite(obs))


def test_bad_arguments():
    with pytest.raises(ValueError, match="num_envs"):
        BatchedVecEnv(0)
    with pytest.raises(ValueError, match="scenario"):
        BatchedVecEnv(2, {"scenario": "nowhere"})
    env = BatchedVecEnv(2)
    with pytest.raises(RuntimeError, match="step_async"):
        env.step_wait()
