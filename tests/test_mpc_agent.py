"""MPCAgent: SB3 predict API, wind conversion, loading-phase switch, fallbacks, bails, closed loop."""

import math

import gymnasium as gym
import numpy as np
import pytest

import atls_gym  # noqa: F401  (registers TrailerLoading-v0)
from atls_gym.params import PREMIER_INTRIGUE as P
from atls_gym.sensors import SensorParams
from atls_gym.wind import apparent_wind
from mpc_agent import MPCAgent, run_episode
from mpc_agent.buffer_point import BufferPoint
from mpc_agent.wind_estimate import WindFilter, true_wind

pytestmark = pytest.mark.usefixtures("compiled_planner")  # the session's one compile


@pytest.fixture(scope="module")
def agent():
    # No deadline: these tests read the plans, which a loaded machine could cut (the deadline's own tests
    # are in test_mpc_deadline.py).
    return MPCAgent(params=P, step_budget=None)


def obs_of(x, y, psi, u=1.0, v=0.0, r=0.0, limit=1.0, wind=None):
    o = np.zeros(13, np.float32)
    o[:7] = [x, y, math.cos(psi), math.sin(psi), u, v, r]
    o[12] = limit
    if wind is not None:
        speed, gamma = apparent_wind(u, v, psi, *wind)
        o[9], o[10], o[11] = speed, math.cos(gamma), math.sin(gamma)
    return o


def test_true_wind_inverts_apparent_wind():
    rng = np.random.default_rng(7)
    for _ in range(200):
        u, v, psi = rng.uniform(-3, 4), rng.uniform(-1, 1), rng.uniform(-6, 6)
        speed, frm = rng.uniform(0.1, 15), rng.uniform(-math.pi, math.pi)
        a, g = apparent_wind(u, v, psi, speed, frm)
        s2, f2 = true_wind(float(a), float(g), u, v, psi)
        assert s2 == pytest.approx(speed, rel=1e-9)
        assert math.cos(f2 - frm) == pytest.approx(1.0, abs=1e-9)
    f = WindFilter(1.0, 0.1)
    assert f.update(5.0, 1.0) == pytest.approx((5.0, 1.0))


def test_predict_api(agent):
    agent.reset()
    a, state = agent.predict(obs_of(-80, 5, 0.1), state="s", deterministic=True)
    assert a.shape == (2,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
    assert state == "s"
    ab, _ = agent.predict(obs_of(-79.9, 5, 0.1)[None, :])
    assert ab.shape == (1, 2)
    assert agent.last_plan.states.shape == (81, 6) and agent.last_plan.controls.shape == (80, 2)
    ls = agent.last_solve
    assert ls.success and ls.solver == "fatrop" and ls.time > 0 and ls.iterations > 0 and ls.status
    agent.predict(obs_of(-80, 5, 0.1), episode_start=np.array([True]))
    assert agent.stats["steps"] == 1  # reset by episode_start
    with pytest.raises(ValueError, match="shape"):
        agent.predict(np.zeros(5))


def test_anemometer_off_means_no_wind_in_the_model(agent):
    agent.reset()
    agent.predict(obs_of(-80, 5, 0.1, wind=(6.0, 1.0)))
    assert agent.last_wind[0] == pytest.approx(6.0, rel=1e-6)
    agent.reset()
    agent.predict(obs_of(-80, 5, 0.1))  # anemometer off: zeros in the observation
    assert agent.last_wind == (0.0, 0.0)
    off = MPCAgent(params=P, use_anemometer=False)
    off.predict(obs_of(-80, 5, 0.1, wind=(6.0, 1.0)))
    assert off.last_wind == (0.0, 0.0)


def test_rpm_limit_and_slack_follow_the_phase(agent):
    x = np.array([-60.0, 0.0, 0.0, 1.5, 0.0, 0.0])
    cruise = agent._plan_input(x, BufferPoint((-30.0, 0.0, 0.0), False, 30.0, (0, 0)), (0, 0), 2000.0, -55.8)
    assert cruise.rpm_limit == 2000.0 and cruise.lambda_s == 0.0
    dock = BufferPoint((-4.18, 0.0, 0.0), True, 100.0, (0, 0))
    far = agent._plan_input(x, dock, (0, 0), 2000.0, -45.0)
    assert far.rpm_limit == 650.0
    assert far.lambda_s == 0.0            # docking point beyond the horizon: 45 m > 8 s x 1.5 m/s
    near = agent._plan_input(x, dock, (0, 0), 2000.0, -10.0)
    assert near.lambda_s == agent.config.lambda_s  # within the horizon: the docking angle applies
    cfg = agent.config
    assert (near.q[1], near.q[2]) == (cfg.dock_q_y, cfg.dock_q_psi)
    # Between the guide-ons (bow within trailer_entry of the docking point) the rails hold the boat
    # across: y is let go and the heading held, so the NLP does not crab the hull into a wedge.
    rails = agent._plan_input(x, dock, (0, 0), 2000.0, -cfg.trailer_entry + 0.5)
    assert (rails.q[1], rails.q[2]) == (cfg.rails_q_y, cfg.rails_q_psi) and cfg.rails_q_psi > cfg.dock_q_psi
    # In the env's loading zone the planner switches even before its buffer point.
    agent.reset()
    agent.predict(obs_of(-20, 0, 0.0, limit=650 / 2000))
    assert agent.loading and agent.last_reference.loading
    assert np.all(np.abs(agent.last_plan.controls[:, 0]) <= 650.0 + 1e-6)


class _Broken:
    def __call__(self, **kwargs):
        raise RuntimeError("solver exploded")


def test_solver_failure_falls_back_to_shifted_plan_then_neutral():
    ag = MPCAgent(params=P, step_budget=None)  # the first, cold plan must come whatever the machine's load
    ag.predict(obs_of(-80, 5, 0.1))
    good = ag.last_plan
    ag.nlp._solvers = {k: _Broken() for k in ag.nlp._solvers}
    a, _ = ag.predict(obs_of(-79.9, 5, 0.1))
    assert ag.last_solve.fallback == "shifted"
    expected = np.clip([good.controls[1, 0] / P.rpm_max, good.controls[1, 1] / P.azimuth_max], -1, 1)
    assert np.allclose(a, expected, atol=1e-6)
    for _ in range(80):
        a, _ = ag.predict(obs_of(-79.9, 5, 0.1))
    assert ag.last_solve.fallback == "neutral" and np.all(a == 0)
    assert ag.stats["fallback_shifted"] == 79 and ag.stats["fallback_neutral"] == 2


def test_bail_enters_counts_and_is_capped():
    ag = MPCAgent(params=P, max_bails=1, bail_enter_dwell=2, bail_exit_dwell=2)
    zone = 650 / 2000
    # 6 m off the axis, bow ~11 m before the rails (outside the ~14 m commit distance): infeasible
    bad = obs_of(-22.0, 6.0, 0.0, u=1.3, limit=zone)
    assert ag.commit_distance < 22.0 - P.bow_offset
    acts = [ag.predict(bad)[0] for _ in range(3)]
    assert ag.bailing and ag.stats["bails"] == 1
    assert acts[-1][0] < 0 and acts[-1][0] == pytest.approx(-650 / 2000)  # reverse, capped by the zone
    good = obs_of(-45.0, 0.0, 0.0, u=-1.0, limit=1.0)
    for _ in range(3):
        ag.predict(good)
    assert not ag.bailing
    for _ in range(5):
        a, _ = ag.predict(bad)
    assert not ag.bailing and ag.stats["bails"] == 1  # the cap: keeps trying to dock


def test_bail_retries_from_a_new_path_and_commits_near_the_rails():
    ag = MPCAgent(params=P, bail_enter_dwell=1, bail_exit_dwell=1)
    zone = 650 / 2000
    bad = obs_of(-22.0, 6.0, 0.0, u=1.3, limit=zone)
    ag.predict(bad)
    assert ag.bailing and ag.loading
    replans = ag.stats["path_replans"]
    ag.predict(obs_of(-45.0, 0.0, 0.0, u=-1.0, limit=1.0))    # reversed out of the zone, feasible again
    assert not ag.bailing and not ag.loading                  # retry: cruise again on a fresh path
    assert ag.stats["path_replans"] == replans + 1
    # Within the stopping distance of the rails a bail would end on them anyway: no bail, keep docking.
    near = MPCAgent(params=P, bail_enter_dwell=1, step_budget=None)   # (a cut cold plan would be neutral)
    bow_x = -(near.commit_distance - 1.0)
    a, _ = near.predict(obs_of(bow_x - P.bow_offset, 3.0, 0.0, u=1.3, limit=zone))
    assert near.loading and not near.bailing and near.stats["bails"] == 0 and a[0] > 0


def test_a_bail_under_way_is_not_cancelled_at_the_commit_line():
    # A boat bailing from outside the commit distance coasts on past it after the reverse command; the bail
    # goes on (paper V-E: reverse until feasible), it is not turned back into docking from an infeasible pose.
    ag = MPCAgent(params=P, bail_enter_dwell=1, bail_exit_dwell=1)
    zone = 650 / 2000
    far = -(ag.commit_distance + 4.0)
    ag.predict(obs_of(far - P.bow_offset, 4.0, 0.0, u=1.3, limit=zone))
    assert ag.bailing and ag.stats["bails"] == 1
    inside = -(ag.commit_distance - 2.0)
    a, _ = ag.predict(obs_of(inside - P.bow_offset, 4.0, 0.0, u=0.8, limit=zone))
    assert ag.bailing and a[0] == pytest.approx(-650 / 2000)   # still reversing, capped by the zone


def test_the_rails_begin_where_the_envs_trailer_does():
    from atls_gym.trailer import TrailerParams

    env = gym.make("TrailerLoading-v0", trailer=TrailerParams(length=10.0))
    ag = MPCAgent(env)
    assert ag.trailer_length == 10.0 and ag.config.trailer_entry == 7.0
    assert ag.commit_distance == pytest.approx(MPCAgent(params=P).commit_distance + 3.0)
    env.close()


def test_max_crab_must_be_below_a_right_angle():
    from mpc_agent import MPCConfig

    with pytest.raises(ValueError, match="max_crab"):
        MPCConfig(max_crab=math.radians(150.0))


def _noise_free(params):
    """A copy of the sensor parameters with every noise level (``*sigma*``, ``miss*``) set to 0."""
    import dataclasses

    changes = {}
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        if dataclasses.is_dataclass(value):
            changes[f.name] = _noise_free(value)
        elif "sigma" in f.name or f.name.startswith("miss"):
            changes[f.name] = 0.0
    return dataclasses.replace(params, **changes)


@pytest.mark.slow
def test_closed_loop_calm_episode_loads_the_boat():
    # Noise-free sensors isolate the planner; noise and gusts are the job of benchmarks/mpc_success.py.
    quiet = _noise_free(SensorParams())
    env = gym.make("TrailerLoading-v0", scenario="calm", sensors=quiet)
    agent = MPCAgent(env)
    res = run_episode(env, agent, seed=0, options=dict(initial_pose=(-45.0, 1.0, 0.05), initial_speed=0.5,
                                                        wind_speed=0.5, wind_from=1.0))
    assert res["success"], res["failure_reason"]
    assert res["final_bow"][0] >= -0.5 and abs(res["final_bow"][1]) <= 0.30
    assert 0.3 <= res["final_speed"] <= 2.0
    assert res["solver_failures"] == 0
    assert res["true_states"].shape[0] == res["steps"] + 1
    env.close()
