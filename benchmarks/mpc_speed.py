"""Per-replan wall time of the MPC agent vs a straightforward CasADi Opti + IPOPT baseline, same run.

The agent runs closed-loop episodes of ``TrailerLoading-v0``; every NLP it solves (initial state,
buffer point, weights, wind, RPM bounds) is recorded. The baseline is the same 80-stage NLP written the
straightforward way - CasADi ``Opti`` on MX, the dynamics from :func:`atls_gym.dynamics.step`, parameters
for everything that changes, built once - and re-solved on the recorded sequence with IPOPT, warm-started
from its previous solution (``opti.set_initial(sol.value_variables())``, the usual idiom). Both see the
same problems in the same order. Targets (issue #3): median >= 40x and p99 >= 10x faster than the baseline.
The agent runs with its defaults: NLP functions compiled to C when a C compiler is found (cached; the
first run on a machine compiles for ~30 s before the episodes); ``--jit off`` times them interpreted.

    python benchmarks/mpc_speed.py --episodes 3 --scenario paper --max-replans 800

``--agent-option KEY=VALUE`` (repeatable, as for ``atls evaluate``) sets a planner field, e.g.
``warm_start=shifted`` or ``preset=paper``.

``--stress`` instead times whole control steps (``predict``) in 15 hard episodes - winds of 15-25 m/s, starts
beside, behind or far from the trailer, pointing away, fast or reversing - and reports the longest step
against the planner's step budget (``MPCConfig.step_budget``, ``--budget``; ``none`` for unbounded) and the
deadline misses (steps without a fresh plan in time: the shifted previous plan or neutral was applied)::

    python benchmarks/mpc_speed.py --stress
    python benchmarks/mpc_speed.py --stress --budget none
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import casadi as ca
import gymnasium as gym
import numpy as np

import atls_gym  # noqa: F401
from atls_gym.dynamics import step
from atls_gym.evaluation.cli import parse_assignments
from mpc_agent import MPCAgent
from mpc_agent.config import JIT_MODES, MPCConfig
from mpc_agent.nlp import RPM_SCALE, PlanInput


class OptiBaseline:
    """The planner's NLP as a plain Opti problem (same cost, dynamics, bounds, slack constraint)."""

    def __init__(self, params, config) -> None:
        N, self.N = config.stages, config.stages
        opti = ca.Opti()
        X, U, S = opti.variable(6, N + 1), opti.variable(2, N), opti.variable()
        self.x0, self.ref, self.q = opti.parameter(6), opti.parameter(6), opti.parameter(6)
        self.r, self.lam, self.psi_d = opti.parameter(2), opti.parameter(), opti.parameter()
        self.wind, self.lim, self.low = opti.parameter(2), opti.parameter(), opti.parameter()
        J = 0
        for k in range(N):
            J += self.r[0] * U[0, k] ** 2 + self.r[1] * U[1, k] ** 2
            d = X[:, k + 1] - self.ref
            J += ca.dot(self.q, d * d)
            ctrl = ca.vertcat(RPM_SCALE * U[0, k], U[1, k])
            opti.subject_to(X[:, k + 1] == step(X[:, k], ctrl, params, wind=(self.wind[0], self.wind[1]),
                                                dt=config.dt, method=config.integrator,
                                                neutral_blend_rpm=config.neutral_blend_rpm))
        opti.subject_to(opti.bounded(self.low, U[0, :], self.lim))
        opti.subject_to(opti.bounded(-params.azimuth_max, U[1, :], params.azimuth_max))
        J += (self.lam + 1e-6) * S ** 2
        opti.subject_to(X[2, N] == self.psi_d + S)
        opti.subject_to(X[:, 0] == self.x0)
        opti.minimize(J)
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "tol": config.tol})
        self.opti, self.X, self.U = opti, X, U
        opti.set_initial(U[0, :], 0.9)
        self.started = False

    def solve(self, inp: PlanInput) -> tuple[float, bool]:
        o = self.opti
        o.set_value(self.x0, inp.x0)
        o.set_value(self.ref, inp.reference)
        o.set_value(self.q, inp.q)
        o.set_value(self.r, inp.r)
        o.set_value(self.lam, inp.lambda_s)
        o.set_value(self.psi_d, inp.psi_d)
        o.set_value(self.wind, inp.wind)
        o.set_value(self.lim, inp.rpm_limit / RPM_SCALE)
        o.set_value(self.low, (-inp.rpm_limit if inp.rpm_min is None else inp.rpm_min) / RPM_SCALE)
        if not self.started:
            o.set_initial(self.X, np.tile(np.asarray(inp.x0)[:, None], (1, self.N + 1)))
            self.started = True
        t0 = time.perf_counter()
        try:
            sol = o.solve()
            ok = True
        except RuntimeError:
            sol, ok = o.debug, False
        dt = time.perf_counter() - t0
        o.set_initial(sol.value_variables())
        return dt, ok


def record_episodes(episodes: int, scenario: str, seed0: int, **agent_kw):
    env = gym.make("TrailerLoading-v0", scenario=scenario)
    agent = MPCAgent(env, **agent_kw)
    inputs, times, iters, solvers = [], [], [], []
    solve = agent.nlp.solve

    def logged(inp, **kw):
        plan, st = solve(inp, **kw)
        inputs.append(inp)
        times.append(st.time)
        iters.append(st.iterations)
        solvers.append(st.solver if st.success else "failed")
        return plan, st

    agent.nlp.solve = logged
    outcomes = []
    for ep in range(episodes):
        obs, info = env.reset(seed=seed0 + ep)
        agent.reset()
        done = False
        while not done:
            a, _ = agent.predict(obs)
            obs, _, term, trunc, info = env.step(a)
            done = term or trunc
        outcomes.append(bool(info["is_success"]))
        # Episode boundaries: the first solve of each episode is a cold start, like the baseline's.
        inputs.append(None)
        times.append(math.nan)
        iters.append(-1)
        solvers.append("boundary")
    return agent, inputs, np.array(times), np.array(iters), solvers, outcomes


STRESS = [  # (scenario, seed, reset options): strong wind and odd starts
    ("strong", 1, {"wind_speed": 25.0, "wind_from": 0.0}),
    ("strong", 2, {"wind_speed": 25.0, "wind_from": math.pi / 2}),
    ("strong", 3, {"wind_speed": 25.0, "wind_from": math.pi}),
    ("strong", 4, {"wind_speed": 25.0, "wind_from": -math.pi / 2}),
    ("strong", 5, {"wind_speed": 20.0}),
    ("strong", 6, {"wind_speed": 15.0}),
    ("strong", 7, {}),
    ("paper", 8, {"initial_pose": (-10.0, 20.0, math.pi / 2)}),      # beside the trailer, across it
    ("paper", 9, {"initial_pose": (-10.0, -25.0, -math.pi / 2)}),    # beside it, heading away
    ("paper", 10, {"initial_pose": (-60.0, 0.0, math.pi)}),          # behind it, pointing away
    ("paper", 11, {"initial_pose": (-200.0, 100.0, 0.0)}),           # far out, off the axis
    ("paper", 12, {"initial_pose": (-25.0, 3.0, 0.3), "initial_speed": 3.0}),   # close and fast
    ("paper", 13, {"initial_pose": (-50.0, 5.0, 0.0), "initial_speed": -2.0}),  # reversing
    ("strong", 14, {"initial_pose": (-240.0, 0.0, 0.0), "wind_speed": 25.0}),   # the world's edge, a gale
    ("strong", 15, {"initial_pose": (-15.0, 0.0, math.pi), "wind_speed": 20.0, "initial_speed": 1.5}),
]


def stress(budget: float | None, jit: str, **agent_kw) -> dict:
    """Whole control steps timed in the STRESS episodes, with the planner's step budget."""
    agent = None
    episodes, steps, cpu_steps = [], [], []
    load_before = os.getloadavg()
    for scenario, seed, options in STRESS:
        env = gym.make("TrailerLoading-v0", scenario=scenario)
        if agent is None:
            agent = MPCAgent(env, jit=jit, step_budget=budget, **agent_kw)
        obs, info = env.reset(seed=seed, options=options)
        agent.reset()
        times, cpu, done = [], [], False
        while not done:
            t0, c0 = time.perf_counter(), time.thread_time()
            a, _ = agent.predict(obs)
            times.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            obs, _, term, trunc, info = env.step(a)
            done = term or trunc
        st = agent.stats
        episodes.append({"scenario": scenario, "seed": seed, "options": options, "steps": len(times),
                         "outcome": "loaded" if info["is_success"] else info.get("failure_reason", "timeout"),
                         "max_step_ms": 1e3 * max(times), "max_step_cpu_ms": 1e3 * max(cpu),
                         "deadline_misses": st["deadline_misses"],
                         "solver_failures": st["solver_failures"], "fallback_shifted": st["fallback_shifted"],
                         "fallback_neutral": st["fallback_neutral"], "ipopt_used": st["ipopt_used"]})
        steps += times
        cpu_steps += cpu
        print(json.dumps(episodes[-1]), file=sys.stderr, flush=True)
    t, c = np.array(steps), np.array(cpu_steps)
    assert agent is not None
    return {"stress_episodes": len(episodes), "step_budget_ms": None if budget is None else 1e3 * budget,
            "fatrop_iteration_ms": 1e3 * agent.nlp.iteration_time,
            "jit": jit, "compiled": agent.nlp.library is not None, "steps": int(t.size),
            "step_ms": {"median": float(np.median(t) * 1e3), "p99": float(np.percentile(t, 99) * 1e3),
                        "max": float(t.max() * 1e3)},
            # The CPU time of the planner's thread: what the step computed, without the waits of a shared machine.
            "step_cpu_ms": {"median": float(np.median(c) * 1e3), "p99": float(np.percentile(c, 99) * 1e3),
                            "max": float(c.max() * 1e3)},
            "steps_over_budget": None if budget is None else int((t > budget).sum()),
            "steps_over_budget_cpu": None if budget is None else int((c > budget).sum()),
            "load_average_1min": [load_before[0], os.getloadavg()[0]], "cpus": os.cpu_count(),
            "deadline_misses": sum(e["deadline_misses"] for e in episodes),
            "solver_failures": sum(e["solver_failures"] for e in episodes),
            "fallback_shifted": sum(e["fallback_shifted"] for e in episodes),
            "fallback_neutral": sum(e["fallback_neutral"] for e in episodes),
            "ipopt_used": sum(e["ipopt_used"] for e in episodes),
            "outcomes": {o: [e["outcome"] for e in episodes].count(o) for o in {e["outcome"] for e in episodes}},
            "episodes": episodes}


def _budget(text: str) -> float | None:
    return None if text.lower() == "none" else float(text)


def stats(t: np.ndarray) -> dict[str, float]:
    t = t[np.isfinite(t)]
    return {"median_ms": float(np.median(t) * 1e3), "p99_ms": float(np.percentile(t, 99) * 1e3),
            "mean_ms": float(np.mean(t) * 1e3), "max_ms": float(np.max(t) * 1e3), "n": int(t.size)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--max-replans", type=int, default=800, help="replans re-solved by the baseline")
    ap.add_argument("--jit", choices=JIT_MODES, default="auto",
                    help="MPCConfig.jit: the agent's NLP functions compiled to C (default auto: when a C "
                         "compiler is found) or interpreted (off)")
    ap.add_argument("--json", default=None, help="write the figures to this file")
    ap.add_argument("--stress", action="store_true", help="time whole control steps in 15 hard episodes "
                    "(strong wind, odd starts) against the step budget; no baseline")
    ap.add_argument("--budget", type=_budget, default=MPCConfig().step_budget,
                    help="MPCConfig.step_budget [s], or none (default: the planner's default)")
    ap.add_argument("--agent-option", action="append", metavar="KEY=VALUE",
                    help="planner field (MPCConfig), e.g. warm_start=shifted (repeatable)")
    args = ap.parse_args(argv)
    options = parse_assignments(args.agent_option, "--agent-option")
    for name, flag in (("jit", "--jit"), ("step_budget", "--budget")):
        if name in options:
            ap.error(f"--agent-option {name}=... : use {flag} for it")
    if args.stress:
        res = stress(args.budget, args.jit, **options)
        res["agent_options"] = options
        print(json.dumps(res, indent=2))
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(res, fh, indent=2)
        return 0
    agent, inputs, t_mpc, iters, solvers, outcomes = record_episodes(args.episodes, args.scenario, args.seed,
                                                                       jit=args.jit, step_budget=args.budget,
                                                                       **options)
    idx = [i for i, inp in enumerate(inputs) if inp is not None][: args.max_replans]
    base = OptiBaseline(agent.params, agent.config)
    t_base = np.full(len(inputs), math.nan)
    fails = 0
    for i in range(len(inputs)):
        if inputs[i] is None:
            base.started = False  # new episode: cold start
            continue
        if i not in set(idx):
            break
        dt, ok = base.solve(inputs[i])
        t_base[i] = dt
        fails += not ok
    both = np.isfinite(t_base) & np.isfinite(t_mpc)
    a, b = stats(t_mpc[both]), stats(t_base[both])
    res = {"scenario": args.scenario, "episodes": args.episodes, "replans_compared": int(both.sum()),
           "loaded": outcomes, "mpc": a, "baseline_opti_ipopt": b,
           "speedup_median": b["median_ms"] / a["median_ms"], "speedup_p99": b["p99_ms"] / a["p99_ms"],
           "mpc_all_replans": stats(t_mpc), "mpc_iterations_median": float(np.median(iters[iters >= 0])),
           "mpc_solvers": {s: solvers.count(s) for s in set(solvers) if s != "boundary"},
           "baseline_failures": fails, "jit": args.jit, "compiled": agent.nlp.library is not None,
           "agent_options": options, "mpc_iterations_p99": float(np.percentile(iters[iters >= 0], 99))}
    print(json.dumps(res, indent=2))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
