"""Bad input never makes NaN (issue 20): the reproducers, and a hypothesis fuzz of reset options, actions and
boats. An input is refused with a ``ValueError`` or ``TypeError`` naming it, or the episode runs with finite
observations inside ``observation_space`` and finite rewards."""

import dataclasses
import math
import os

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

import atls_gym  # noqa: F401
from atls_gym.envs.trailer_loading import TrailerLoadingEnv
from atls_gym.envs.trailer_loading_vector import TrailerLoadingVectorEnv
from atls_gym.params import PREMIER_INTRIGUE as P
from atls_gym.layout import REPORT
from atls_gym.params import BoatParams
from atls_gym.reward import potential
from atls_gym.scenarios import OPTION_KEYS
from atls_gym.simulator import RewardWeights
from atls_gym.trailer import DIVERGED

# A few hundred examples in the suite, the same ones every run; ATLS_FUZZ_EXAMPLES=N draws N fresh ones.
_LONG = int(os.environ.get("ATLS_FUZZ_EXAMPLES", "0"))
FUZZ = settings(max_examples=_LONG or 150, deadline=None, derandomize=not _LONG,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def assert_sane(env, obs, reward=0.0):
    assert np.all(np.isfinite(obs)), obs
    assert env.observation_space.contains(obs), obs
    assert math.isfinite(reward), reward


def run_steps(env, actions):
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        assert_sane(env, obs, reward)
        if terminated or truncated:
            return info
    return None


FULL_AHEAD = [np.array([1.0, 0.3], np.float32)] * 100


# ---------------------------------------------------------------------------------------------- reproducers
def test_a_hurricane_wind_or_a_river_current_is_refused_not_nan():
    env = TrailerLoadingEnv()
    with pytest.raises(ValueError, match="'wind_speed' must be in \\[0, 30\\] m/s, got 1000.0"):
        env.reset(seed=1, options={"wind_speed": 1000.0})
    with pytest.raises(ValueError, match="'current' speed must be in \\[0, 3\\] m/s, got 1000.0"):
        env.reset(seed=1, options={"current": (1000.0, 0.0)})
    vec = TrailerLoadingVectorEnv(num_envs=2)
    with pytest.raises(ValueError, match="'wind_speed'"):
        vec.reset(seed=1, options={"wind_speed": 1000.0})
    # The strongest accepted wind and current: finite, inside the space.
    obs, _ = env.reset(seed=1, options={"wind_speed": 30.0, "current": (3.0, 1.0), "initial_speed": 10.0})
    assert_sane(env, obs)
    run_steps(env, FULL_AHEAD)
    obs, _ = vec.reset(seed=1, options={"wind_speed": 30.0})
    for _ in range(100):
        obs, rewards, *_ = vec.step(np.tile([1.0, 0.3], (2, 1)))
        assert np.all(np.isfinite(obs)) and vec.observation_space.contains(obs.astype(np.float32))
        assert np.all(np.isfinite(rewards))


def test_a_start_beyond_the_world_is_refused_and_its_edge_gives_a_finite_reward():
    env = TrailerLoadingEnv()
    with pytest.raises(ValueError, match="'initial_pose' must be within 250 m of the docking point"):
        env.reset(seed=0, options={"initial_pose": (-1e155, 0.0, 0.0)})
    obs, _ = env.reset(seed=0, options={"initial_pose": (-250.0, 0.0, math.pi)})  # bow just beyond 250 m
    info = run_steps(env, FULL_AHEAD[:1])
    assert info["failure_reason"] == "out_of_bounds"


@pytest.mark.parametrize("changes,match", [
    (dict(m23=3e5, m32=-100.0), "m23, m32: the inertia matrix M is not positive definite"),
    (dict(Xu=40.0), "Xu must be <= 0"),
    (dict(Yv=10.0), "Yv must be <= 0"),
    (dict(Nrr=5.0), "Nrr must be < 0"),
    (dict(Xuu=0.0), "Xuu must be < 0"),
    (dict(rpm_max=9.6e8), "rpm_max must be at most 10000 RPM"),
    (dict(rpm_max=500.0), "neutral_rpm \\(630.0\\) must be below rpm_max"),
    (dict(KT=40.0), "rpm_max: full thrust .* accelerates the boat \\(m11\\)"),
    (dict(rpm_max=6000.0), "rpm_max: full thrust .* drives the boat at"),
    (dict(Yvv=-1e9), "Yvv, Yv: damping per inertia \\(m22\\)"),
    (dict(Nrr=-1e9), "Nrr, Nr: damping per inertia \\(m33\\)"),
])
def test_a_boat_that_is_not_physical_is_refused_naming_the_field(changes, match):
    with pytest.raises(ValueError, match=f"BoatParams.{match}"):
        P.replace(**changes)


def test_the_paper_boat_and_plausible_others_are_accepted():
    for changes in ({}, dict(rpm_max=4000.0), dict(m11=8000.0, m22=6000.0, m33=25000.0), dict(m23=-50.0),
                    dict(Nvv=-3000.0, Yr=500.0)):
        P.replace(**changes)


@pytest.mark.parametrize("kwargs,match", [
    (dict(trailer="big"), "trailer must be a TrailerParams or None, got str 'big'"),
    (dict(trailer=0), "trailer must be a TrailerParams or None, got int 0"),
    (dict(sensors={}), "sensors must be a preset name \\(paper, degraded\\), a SensorParams or None, got dict {}"),
    (dict(sensors=0), "sensors must be a preset name \\(paper, degraded\\), a SensorParams or None, got int 0"),
    (dict(reward_weights="x"), "unknown reward preset 'x'; choose one of shaped, progress, guided or pass a RewardWeights"),
    (dict(reward_weights=0), "reward_weights must be a preset name \\(shaped, progress, guided\\), a RewardWeights or None, "
                             "got int 0"),
    (dict(substeps=True), "substeps must be an integer in \\[1, 100\\], got True"),
])
@pytest.mark.parametrize("vector", [False, True])
def test_env_arguments_of_the_wrong_type_are_refused_naming_them(kwargs, match, vector):
    with pytest.raises(ValueError, match=match):
        TrailerLoadingVectorEnv(num_envs=2, **kwargs) if vector else TrailerLoadingEnv(**kwargs)


def test_options_and_actions_that_are_not_numbers_are_refused_naming_them():
    env = TrailerLoadingEnv()
    vec = TrailerLoadingVectorEnv(num_envs=2)
    for e in (env, vec):
        with pytest.raises(ValueError, match="reset options must be a dict or None, got list"):
            e.reset(seed=0, options=[("wind_speed", 3.0)])
        with pytest.raises(ValueError, match="reset options must be a dict or None, got str"):
            e.reset(seed=0, options="calm")
    env.reset(seed=0)
    for bad in (["a", "b"], np.array(["x", "y"]), [1.0, [2.0, 3.0]], [{}, 1.0]):
        with pytest.raises(ValueError, match="action must be numeric of shape \\(2,\\)"):
            env.step(bad)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="actions must be numeric of shape \\(2, 2\\)"):
        vec.step([["a", "b"], [0.0, 0.0]])


# ---------------------------------------------------------------------------------------------- the kernel's guard
# A boat's state made non-finite by hand (what a model that leaves the numbers would do): the step ends the
# episode as "diverged", with a finite observation inside the space and a finite reward.
ACTION = np.array([0.5, 0.1], np.float32)
_W = RewardWeights()
# Without the shaping: the time, effort and failure terms.
UNSHAPED_DIVERGED_REWARD = -_W.time - _W.effort * float(ACTION.astype(np.float64) @ ACTION.astype(np.float64)) \
    - _W.failure


def diverged_reward(info: dict, boat: int | None = None) -> float:
    """A diverged step's reward after a step that reported ``info`` (of ``boat`` in the vector env): the
    shaping gives back Phi of that last kept state (Phi(s') = 0: the episode ends)."""
    lat, head, dist = (info[k] if boat is None else info[k][boat]
                       for k in ("lateral_error", "heading_error", "distance"))
    phi = float(potential(lat, head, dist, _W.record()))
    assert phi > 0.0   # (so the test tells the shaping's term from none)
    return -phi + UNSHAPED_DIVERGED_REWARD


@pytest.mark.parametrize("field, value", [("x", math.nan), ("v", math.nan), ("r", math.inf), ("rpm", math.nan),
                                          ("psi", -math.inf)])
def test_a_non_finite_state_ends_the_episode_as_diverged(field, value):
    env = TrailerLoadingEnv()
    env.reset(seed=2)
    last = env.step(ACTION)[4]
    env._sim.boats[field][0] = value
    obs, reward, terminated, truncated, info = env.step(ACTION)
    assert terminated and info["status"] == DIVERGED and info["failure_reason"] == "diverged"
    assert not info["is_success"]
    assert_sane(env, obs, reward)
    assert reward == pytest.approx(diverged_reward(last), abs=1e-12)
    obs, _ = env.reset(seed=3)   # the next episode starts clean
    assert_sane(env, obs)
    assert not env.step(ACTION)[2]


@pytest.mark.parametrize("field, value", [("x", math.nan), ("psi", math.inf)])
def test_stepping_on_after_diverging_keeps_the_reward_finite(field, value):
    """Stepped again without a reset, the report holds the non-finite pose's bow errors: there is no Phi
    to give back, and the reward is the time, effort and failure terms."""
    env = TrailerLoadingEnv()
    env.reset(seed=2)
    env.step(ACTION)
    env._sim.boats[field][0] = value
    assert env.step(ACTION)[2]
    assert not math.isfinite(env._sim.report[0, REPORT.at.distance])   # (the bow's errors of the pose)
    obs, reward, terminated, _, info = env.step(ACTION)
    assert terminated and info["failure_reason"] == "diverged"
    assert_sane(env, obs, reward)
    assert reward == pytest.approx(UNSHAPED_DIVERGED_REWARD, abs=1e-12)


def test_a_step_that_diverges_is_not_kept():
    """A finite state whose step overflows (surge 1e200 m/s): the report keeps the state before the step."""
    env = TrailerLoadingEnv()
    env.reset(seed=2)
    env._sim.boats["u"][0] = 1e200
    before = env._sim.boats[["x", "y", "psi", "u", "v", "r"]][0].tolist()
    obs, reward, terminated, _, info = env.step(ACTION)
    assert terminated and info["failure_reason"] == "diverged"
    assert info["true_state"].tolist() == list(before) and info["guide_on_impact"] == 0.0
    assert_sane(env, obs, reward)


def test_a_diverged_boat_of_the_vector_env_ends_alone_and_resets():
    vec, reference = TrailerLoadingVectorEnv(num_envs=3), TrailerLoadingVectorEnv(num_envs=3)
    actions = np.tile(ACTION.astype(np.float64), (3, 1))
    for e in (vec, reference):
        e.reset(seed=[5, 6, 7])
        last = e.step(actions)[4]
    vec._sim.boats["v"][1] = math.nan
    obs, rewards, terminated, truncated, info = vec.step(actions)
    ref_obs, ref_rewards, *_ = reference.step(actions)
    assert terminated.tolist() == [False, True, False] and not truncated.any()
    assert list(info["failure_reason"]) == [None, "diverged", None] and info["status"][1] == DIVERGED
    assert np.all(np.isfinite(obs)) and vec.observation_space.contains(obs)
    assert np.all(np.isfinite(rewards)) and rewards[1] == pytest.approx(diverged_reward(last, 1), abs=1e-12)
    np.testing.assert_array_equal(obs[[0, 2]], ref_obs[[0, 2]])   # the other boats do not notice
    np.testing.assert_array_equal(rewards[[0, 2]], ref_rewards[[0, 2]])
    obs, rewards, terminated, *_ = vec.step(actions)   # boat 1 autoresets
    assert np.all(np.isfinite(obs)) and rewards[1] == 0.0 and not terminated.any()
    assert np.all(np.isfinite(vec._sim.boats[["x", "y", "psi", "u", "v", "r", "rpm", "alpha"]][1].tolist()))


# ---------------------------------------------------------------------------------------------- fuzz
def numbers():
    return st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10 ** 6, 10 ** 6),
                     st.floats(-300.0, 300.0))


def anything():
    return st.one_of(numbers(), st.booleans(), st.none(), st.text(max_size=3),
                     st.lists(numbers(), max_size=4), st.tuples(numbers(), numbers()),
                     st.tuples(numbers(), numbers(), numbers()), st.dictionaries(st.text(max_size=2), numbers(), max_size=1))


def plausible(key):
    """Values of the option's own kind (mostly valid, near and beyond its bounds)."""
    if key == "initial_pose":
        return st.tuples(st.floats(-260, 260), st.floats(-260, 260), st.floats(-1e6, 1e6))
    if key in ("initial_speed", "wind_speed"):
        return st.floats(-1.0, 40.0)
    if key == "wind_from":
        return st.floats(-1e9, 1e9)
    if key == "current":
        return st.one_of(st.none(), st.tuples(st.floats(-0.5, 4.0), st.floats(-10, 10)))
    return st.booleans()


options = st.dictionaries(st.sampled_from([*OPTION_KEYS, "wind"]), st.none(), max_size=5).flatmap(
    lambda keys: st.fixed_dictionaries({k: st.one_of(plausible(k), anything()) for k in keys}))

actions = st.lists(st.one_of(st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
                             st.tuples(st.floats(-1, 1), st.floats(-1, 1)), anything()), min_size=1, max_size=40)


def names_an_option(message, opts):
    return any(repr(k) in message or k in message for k in opts)


@FUZZ
@given(opts=st.one_of(options, anything()), acts=actions, seed=st.integers(0, 2 ** 31 - 1),
       scenario=st.sampled_from(["paper", "calm", "strong"]))
@example(opts={"wind_speed": 1000.0}, acts=[(1.0, 0.3)] * 3, seed=1, scenario="paper")  # the issue's
@example(opts={"initial_pose": (-1e155, 0.0, 0.0)}, acts=[(1.0, 0.3)], seed=1, scenario="paper")
def test_fuzz_reset_options_and_actions(opts, acts, seed, scenario):
    env = TrailerLoadingEnv(scenario=scenario)
    try:
        obs, info = env.reset(seed=seed, options=opts)
    except (ValueError, TypeError) as exc:
        assert ("reset options" in str(exc) if not isinstance(opts, dict) else names_an_option(str(exc), opts)), exc
        event("options refused")
        return
    event("options accepted")
    assert_sane(env, obs)
    for a in acts:
        try:
            obs, reward, terminated, truncated, info = env.step(a)
        except (ValueError, TypeError) as exc:
            assert "action" in str(exc), exc
            continue
        assert_sane(env, obs, reward)
        if terminated or truncated:
            break


FIELDS = BoatParams.numeric_fields()
special = st.sampled_from([0.0, -1.0, 1e300, -1e300, float("nan"), float("inf"), "1.0", True, None])
change = st.one_of(st.floats(-2.0, 2.0).map(lambda e: ("scale", 10.0 ** e)),
                   st.floats(-2.0, 2.0).map(lambda e: ("flip", -(10.0 ** e))), special.map(lambda v: ("set", v)))


@FUZZ
@given(changes=st.dictionaries(st.sampled_from(FIELDS), change, min_size=1, max_size=4),
       seed=st.integers(0, 2 ** 31 - 1), wind=st.floats(0.0, 30.0), speed=st.floats(-10.0, 10.0),
       current=st.floats(0.0, 3.0), held=st.integers(1, 50))
# The boats, every run: indefinite M with a positive determinant, positive damping, a huge rpm_max.
@example(changes={"m23": ("set", 3e5), "m32": ("set", -100.0)}, seed=1, wind=6.0, speed=1.0, current=0.0, held=5)
@example(changes={"Xu": ("flip", 1.0), "Yv": ("flip", 1.0)}, seed=2, wind=6.0, speed=1.0, current=0.0, held=5)
@example(changes={"rpm_max": ("set", 9.6e8)}, seed=3, wind=6.0, speed=1.0, current=0.0, held=5)
def test_fuzz_boat_params(changes, seed, wind, speed, current, held):
    values = {name: (how[1] if how[0] == "set" else how[1] * getattr(P, name)) for name, how in changes.items()}
    try:
        boat = P.replace(**values)
    except (ValueError, TypeError) as exc:
        assert any(name in str(exc) for name in values), exc
        event("boat refused")
        return
    event("boat accepted")
    env = TrailerLoadingEnv(params=boat)
    obs, _ = env.reset(seed=seed, options={"wind_speed": wind, "initial_speed": speed, "current": (current, 1.0)})
    assert_sane(env, obs)
    # 150 steps (15 s), each random action held for `held` steps: hard turns and crash stops.
    acts = np.repeat(np.random.default_rng(seed).uniform(-1, 1, (150 // held + 1, 2)), held, axis=0)[:150]
    run_steps(env, acts.astype(np.float32))


@settings(FUZZ, max_examples=max(_LONG // 4, 40))
@given(opts=options, seed=st.integers(0, 2 ** 31 - 1),
       acts=st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=4, max_size=4))
@example(opts={"wind_speed": 1000.0}, seed=1, acts=[(1.0, 0.3)] * 4)  # the reproducer
def test_fuzz_vector_env_options(opts, seed, acts):
    vec = TrailerLoadingVectorEnv(num_envs=4)
    try:
        obs, _ = vec.reset(seed=seed, options=opts)
    except (ValueError, TypeError) as exc:
        assert names_an_option(str(exc), opts), exc
        return
    for _ in range(30):
        obs, rewards, *_ = vec.step(np.array(acts))
        assert np.all(np.isfinite(obs)) and vec.observation_space.contains(obs.astype(np.float32))
        assert np.all(np.isfinite(rewards))


def test_fuzzed_fields_cover_every_boat_field():
    assert set(FIELDS) == {f.name for f in dataclasses.fields(BoatParams)} - {"name"}
