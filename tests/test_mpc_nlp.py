"""The planner's NLP (mpc_agent.nlp): dynamics from atls_gym, RPM bound switch, docking-angle slack,
solver fallbacks."""

import math

import numpy as np
import pytest

from atls_gym.dynamics import step
from atls_gym.params import PREMIER_INTRIGUE as P
from mpc_agent.config import MPCConfig
from mpc_agent.nlp import RPM_SCALE, DockingNLP, PlanInput

CFG = MPCConfig()
pytestmark = pytest.mark.usefixtures("compiled_planner")  # the session's one compile


@pytest.fixture(scope="module")
def nlp():
    return DockingNLP(P, CFG)


def make_input(x0, ref, *, rpm_limit=2000.0, lambda_s=0.0, q=(0.05, 0.05, 2.0, 0.5, 0.0, 1.0), psi_d=0.0,
               wind=(0.0, 0.0), rpm_min=None):
    return PlanInput(x0=np.asarray(x0, float), reference=np.asarray(ref, float), q=np.asarray(q, float),
                     r=np.array([CFG.r_rpm, CFG.r_azimuth]), lambda_s=lambda_s, psi_d=psi_d, wind=wind,
                     rpm_limit=rpm_limit, rpm_min=rpm_min)


def test_layout_is_stage_ordered(nlp):
    pb = nlp.problem
    assert pb.n_stages == 80
    order = np.concatenate([np.r_[pb.x_index[k], pb.u_index[k]] for k in range(80)] + [[pb.s_index], pb.x_index[80]])
    assert np.array_equal(order, np.arange(nlp.nw))


def test_plan_obeys_atls_gym_dynamics_and_initial_state(nlp):
    x0 = np.array([-80.0, 5.0, 0.2, 1.5, 0.0, 0.0])
    plan, st = nlp.solve(make_input(x0, [-55.0, 0.0, 0.0, 3.0, 0.0, 0.0], wind=(6.0, 1.0)), warm=False)
    assert st.success, st.status
    assert np.allclose(plan.states[0], x0)
    for k in range(0, 80, 7):
        nxt = step(plan.states[k], plan.controls[k], P, wind=(6.0, 1.0), dt=CFG.dt, method=CFG.integrator,
                   neutral_blend_rpm=CFG.neutral_blend_rpm)
        assert np.allclose(plan.states[k + 1], nxt, atol=1e-6)
    assert plan.states.shape == (81, 6) and plan.controls.shape == (80, 2)


def test_rpm_limit_switch(nlp):
    x0 = np.array([-60.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    far = [-10.0, 0.0, 0.0, 4.0, 0.0, 0.0]
    free, st = nlp.solve(make_input(x0, far, rpm_limit=2000.0), warm=False)
    assert st.success and free.controls[:, 0].max() > 1000.0  # the far point wants more than 650 RPM
    capped, st = nlp.solve(make_input(x0, far, rpm_limit=650.0), warm=False)
    assert st.success
    assert np.all(np.abs(capped.controls[:, 0]) <= 650.0 + 1e-6)
    assert np.all(np.abs(capped.controls[:, 1]) <= P.azimuth_max + 1e-9)
    low, _ = nlp.bounds(650.0, rpm_min=570.0)
    assert np.allclose(low[nlp.problem.u_index[:, 0]], 0.57)


def test_docking_angle_slack_only_when_active(nlp):
    # A reference that asks for heading 0.6 rad; the docking angle is psi_d = 0.
    x0 = np.array([-20.0, 0.0, 0.3, 1.2, 0.0, 0.0])
    ref = [-4.18, 0.0, 0.6, 1.2, 0.0, 0.0]
    q = (0.02, 0.5, 5.0, 1.0, 0.0, 1.0)
    off, st = nlp.solve(make_input(x0, ref, q=q, lambda_s=0.0, rpm_limit=650.0), warm=False)
    assert st.success
    on, st2 = nlp.solve(make_input(x0, ref, q=q, lambda_s=500.0, rpm_limit=650.0), warm=False)
    assert st2.success
    assert abs(on.states[-1, 2]) < 0.5 * abs(off.states[-1, 2])   # pulled to psi_d only when active
    assert on.slack == pytest.approx(on.states[-1, 2] - 0.0, abs=1e-6)  # psi(T) = psi_d + s_psi
    assert abs(off.states[-1, 2]) > 0.3


def test_warm_start_converges_fast(nlp):
    nlp.reset()
    cold_nlp = DockingNLP(P, CFG)  # solves the same problems from scratch
    x = np.array([-80.0, 10.0, 0.3, 1.0, 0.0, 0.0])
    warm, cold = [], []
    for _ in range(15):
        inp = make_input(x, [x[0] + 25.0, 0.0, 0.0, 3.0, 0.0, 0.0], wind=(5.0, 1.0))
        plan, st = nlp.solve(inp)
        assert st.success
        assert st.solver == CFG.solver
        warm.append(st.iterations)
        cold.append(cold_nlp.solve(inp, warm=False)[1].iterations)
        x = step(x, plan.controls[0], P, wind=(5.0, 1.0))
    assert warm[0] == cold[0]  # the first solve has nothing to start from
    assert np.median(warm[1:]) <= 0.25 * np.median(cold[1:])


def test_held_warm_start_keeps_the_controls_and_halves_the_iterations_of_a_cruise():
    """A cruise plan is bang-bang (full RPM, then neutral to the horizon's end: the paper's effort term is
    linear in thrust, and the gearbox has no thrust below neutral), its switch a fixed number of stages before
    the end. The textbook shift moves the switch one stage early at every re-plan, which the interior-point
    solver must undo across the RPM bounds; 'held' keeps the controls stage for stage and finds the same plans."""
    runs = {}
    for mode in ("shifted", "held"):
        nlp = DockingNLP(P, CFG.replace(warm_start=mode, step_budget=None))
        x, iterations = np.array([-90.0, 6.0, 0.2, 1.5, 0.0, 0.0]), []
        for k in range(80):
            inp = make_input(x, [-30.0, 0.0, 0.0, 2.0, 0.0, 0.0], wind=(5.0, 1.0), rpm_min=570.0)
            if k == 1:
                guess = nlp._shifted_guess(inp)[0]
                previous = nlp._w[nlp.problem.u_index]
                expected = previous if mode == "held" else np.vstack([previous[1:], previous[-1:]])
                np.testing.assert_array_equal(guess[nlp.problem.u_index], expected)
                np.testing.assert_array_equal(guess[nlp.problem.x_index[0]], x)
            plan, st = nlp.solve(inp)
            assert st.success and (k == 0 or st.solver == "fatrop")  # (the cold start: IPOPT, 60 iterations)
            iterations.append(st.iterations)
            x = np.asarray(step(x, plan.controls[0], P, wind=(5.0, 1.0))).ravel()
        assert np.ptp(plan.controls[:, 0]) > 1000.0  # full RPM and neutral in one plan
        runs[mode] = (x, iterations)
    (x_shifted, it_shifted), (x_held, it_held) = runs["shifted"], runs["held"]
    np.testing.assert_allclose(x_held, x_shifted, atol=0.05)  # the same closed loop, 8 s of it
    assert sum(it_held[1:]) <= 0.7 * sum(it_shifted[1:])
    assert np.percentile(it_held[1:], 90) < np.percentile(it_shifted[1:], 90)


class _Broken:
    def __call__(self, **kwargs):
        raise RuntimeError("solver exploded")


def test_failed_solve_does_not_raise(nlp):
    good = dict(nlp._solvers)
    try:
        nlp._solvers = {name: _Broken() for name in good}
        plan, st = nlp.solve(make_input([-50, 0, 0, 1, 0, 0], [-25, 0, 0, 2, 0, 0]))
        assert not st.success
        assert [a[0] for a in st.attempts] == nlp.order  # fatrop, then IPOPT
        assert "exploded" in st.status
        assert plan.controls.shape == (80, 2) and np.all(np.isfinite(plan.controls))
    finally:
        nlp._solvers = good


def test_ipopt_fallback_used_when_fatrop_fails(nlp):
    good = dict(nlp._solvers)
    try:
        nlp._solvers = dict(good, fatrop=_Broken())
        nlp.reset()
        plan, st = nlp.solve(make_input([-50, 0, 0, 1, 0, 0], [-25, 0, 0, 2, 0, 0]))
        assert st.success and st.solver == "ipopt"
    finally:
        nlp._solvers = good


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="horizon"):
        MPCConfig(horizon=-1.0)
    with pytest.raises(ValueError, match="solver"):
        MPCConfig(solver="snopt")
    with pytest.raises(ValueError, match="warm_start.*'shift'"):
        MPCConfig(warm_start="shift")
    with pytest.raises(ValueError, match="bail_exit_margin"):
        MPCConfig(bail_enter_margin=5.0, bail_exit_margin=1.0)
    with pytest.raises(ValueError, match="unknown MPCConfig"):
        MPCConfig().replace(wings=2)
    assert MPCConfig().stages == 80
    assert RPM_SCALE == 1000.0
