"""The planner's step budget (issue 20): fatrop's iteration cap sized from its measured iteration time, IPOPT
stopped at the deadline, and a step without a fresh plan in time falling back like a failed solve.

Timing figures are the job of ``benchmarks/mpc_speed.py --stress``; these tests use budgets no solve can
meet, or a fake clock, so that they check the mechanism on any machine."""

import itertools
import math
import time

import gymnasium as gym
import numpy as np
import pytest

import atls_gym  # noqa: F401
from atls_gym.params import PREMIER_INTRIGUE as P
from mpc_agent import MPCAgent
from mpc_agent import compiled
from mpc_agent import nlp as nlp_module
from mpc_agent.config import MPCConfig
from mpc_agent.nlp import FATROP_SHARE, DockingNLP, PlanInput

SHORT = MPCConfig(horizon=1.0, jit="off")  # 10 stages, interpreted: built in a second, no compiler needed

needs_compiler = pytest.mark.skipif(compiled.find_compiler() is None, reason="no C compiler on this machine")


def hard_input(wind=(25.0, 1.0)):
    """A cold start in a gale, beside the trailer and pointing away from the reference."""
    return PlanInput(x0=np.array([-20.0, 15.0, 2.5, 1.0, 0.3, 0.1]), reference=np.array([-40.0, 2.0, 0.1, 2.0, 0.0, 0.0]),
                     q=np.array([0.05, 0.05, 2.0, 0.5, 0.0, 1.0]), r=np.array([0.5, 2.0]), lambda_s=0.0, psi_d=0.0,
                     wind=wind, rpm_limit=2000.0, rpm_min=570.0)


def test_step_budget_is_validated():
    assert MPCConfig().step_budget == 0.08  # below the 100 ms control period
    assert MPCConfig(step_budget=None).step_budget is None
    for bad in (0.0, -0.05, math.inf, math.nan, "fast", True, 11.0):
        with pytest.raises(ValueError, match="step_budget"):
            MPCConfig(step_budget=bad)


def test_fatrop_iteration_cap_is_sized_from_its_measured_iteration_time():
    budget = 0.01
    nlp = DockingNLP(P, SHORT.replace(step_budget=budget))
    assert 0 < nlp.iteration_time < budget
    # Interpreted: one cap beside max_iter, for the whole budget.
    cap = max(1, min(int(FATROP_SHARE * budget / nlp.iteration_time) - 1, SHORT.max_iter))
    assert sorted([*nlp._fatrop, nlp._top_cap]) == sorted({cap, SHORT.max_iter})
    plan, st = nlp.solve(hard_input(), warm=False, deadline=time.perf_counter() + 60.0)
    assert nlp.fatrop_cap == SHORT.max_iter  # a minute fits them all
    plan, st = nlp.solve(hard_input(), warm=False)  # no deadline: unbounded
    assert nlp.fatrop_cap == SHORT.max_iter and not st.deadline_missed
    unbounded = DockingNLP(P, SHORT.replace(step_budget=None))
    assert unbounded.fatrop_cap == SHORT.max_iter and math.isnan(unbounded.iteration_time)


def fake_clock(monkeypatch, tick=0.001):
    """time.perf_counter() advancing by ``tick`` per reading, from 0: solves see the same times everywhere."""
    ticks = itertools.count()
    monkeypatch.setattr(nlp_module.time, "perf_counter", lambda: tick * next(ticks))


@needs_compiler
def test_compiled_fatrop_takes_the_largest_cap_that_fits_the_budget_left(tmp_path, monkeypatch):
    monkeypatch.setenv("ATLS_GYM_CACHE", str(tmp_path))
    nlp = DockingNLP(P, SHORT.replace(jit="auto", step_budget=0.05))
    assert sorted([*nlp._fatrop, nlp._top_cap]) == [1, 2, 4, 6, 8, 12, 17, 25, 36, 51, 73, 105, 150]
    # Deadlines on a fake clock: fatrop starts at its second reading, 1 ms in.
    for deadline, cap in ((0.030, 17), (0.005, 2), (0.0015, None)):
        nlp.reset()
        nlp.iteration_time = 1e-3  # as if an iteration took 1 ms: 0.85 iterations per ms left
        with monkeypatch.context() as m:
            fake_clock(m)
            plan, st = nlp.solve(hard_input(), warm=False, deadline=deadline)
        if cap is None:  # 0.5 ms left: not even one iteration
            assert st.attempts == [("fatrop", "not started: 0.5 ms of the step budget left", 0.0)]
            assert st.deadline_missed
        else:  # the largest rung with (cap + 1) x 1 ms <= 0.85 x (deadline - 1 ms)
            assert nlp.fatrop_cap == cap and st.iterations <= cap + 1  # (fatrop counts from 0)


def test_a_cold_start_cut_by_the_budget_goes_on_from_where_it_stopped(monkeypatch):
    nlp = DockingNLP(P, SHORT.replace(step_budget=1e-4))  # below one iteration: a cap of one
    assert list(nlp._fatrop) == [1]
    nlp.iteration_time = 1e-3  # as if an iteration took 1 ms: 10 ms have room for 1, not for 150
    with monkeypatch.context() as m:
        fake_clock(m)  # 10 ms on the fake clock: time for fatrop's iteration, and none left for IPOPT
        plan, st = nlp.solve(hard_input(), warm=False, deadline=0.010)
    assert st.deadline_missed and not st.success
    assert [name for name, *_ in st.attempts] == ["fatrop"] and st.iterations == 2  # (counted from 0)
    stopped = nlp._w.copy()
    assert not np.array_equal(stopped, nlp.initial_guess(hard_input()))  # one iteration further
    # The next step warm-starts from the stopped iterate (shifted by one stage).
    w0, _, _ = nlp._shifted_guess(hard_input())
    np.testing.assert_array_equal(w0[nlp.problem.x_index[:-2]][1:], stopped[nlp.problem.x_index[2:-1]])


def test_ipopt_is_stopped_at_the_deadline(monkeypatch):
    nlp = DockingNLP(P, SHORT.replace(solver="ipopt", step_budget=0.05))
    with monkeypatch.context() as m:
        fake_clock(m, tick=0.01)  # 10 ms per reading
        plan, st = nlp.solve(hard_input(), warm=False, deadline=0.05)
    assert st.attempts[0][0] == "ipopt" and st.attempts[0][1] == "User_Requested_Stop"
    assert st.deadline_missed and not st.success
    assert 0 <= st.iterations <= 3  # stopped within the 50 ms budget on the fake clock
    _, unbounded = nlp.solve(hard_input(), warm=False)  # no deadline given: unbounded
    assert unbounded.success and unbounded.iterations > 3  # it needed more than the budget allowed


def test_an_agent_past_its_budget_falls_back_like_a_failed_solve():
    env = gym.make("TrailerLoading-v0", scenario="calm")
    agent = MPCAgent(env, horizon=1.0, jit="off", bail=False, step_budget=1e-4)
    obs, _ = env.reset(seed=0)
    fallbacks = []
    for _ in range(15):
        action, _ = agent.predict(obs)
        fallbacks.append(agent.last_solve.fallback)
        if agent.last_solve.fallback == "neutral":
            np.testing.assert_array_equal(action, [0.0, 0.0])
        obs, *_ = env.step(action)
    st = agent.stats
    assert st["deadline_misses"] == st["solves"] == 15 and st["solver_failures"] == 0
    assert set(fallbacks) <= {"shifted", "neutral"} and fallbacks[0] == "neutral"
    assert st["fallback_shifted"] + st["fallback_neutral"] == 15


def test_a_late_plan_is_not_applied_but_kept_for_the_next_steps(monkeypatch):
    env = gym.make("TrailerLoading-v0", scenario="calm")
    agent = MPCAgent(env, horizon=1.0, jit="off", bail=False)
    obs, _ = env.reset(seed=0)
    action, _ = agent.predict(obs)  # a fresh plan in time
    assert agent.last_solve.success and not agent.last_solve.deadline_missed
    first = agent.last_plan
    obs, *_ = env.step(action)
    solve = agent.nlp.solve

    def late(inp, **kwargs):
        plan, st = solve(inp, **kwargs)
        st.deadline_missed = True  # as if it had come back after the budget
        return plan, st

    monkeypatch.setattr(agent.nlp, "solve", late)
    action, _ = agent.predict(obs)
    assert agent.last_solve.success and agent.last_solve.fallback == "shifted"
    expected = first.controls[1] / [P.rpm_max, P.azimuth_max]  # the previous plan, one step on
    np.testing.assert_allclose(action, np.clip(expected, -1, 1).astype(np.float32), rtol=1e-6)
    assert agent.last_plan is not first and agent.stats["deadline_misses"] == 1
