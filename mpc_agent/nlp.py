"""The planner's cost and constraints: the paper's NLP (sections IV and V-C/V-D), built once, re-solved.

Cost (paper, eq. for J with the slack of section V-D)::

    J = sum_{t=0}^{T-1} c(t)^T Lambda_tau c(t) + sum_{t=1}^{T} ds(t)^T Lambda_ref ds(t) + lambda_s s_psi^2

with ``ds(t) = s(t) - s_ref``, ``s_ref`` the floating buffer point (static over the horizon, section
V-B). The paper sums the state term over t = 0..T-1; ds(0) is fixed by the initial-state constraint, so
that term is a constant and is dropped, and the terminal state ds(T) is included instead (otherwise the
last control would be free of any state cost).

Constraints: dynamics ``s(t+1) = f(s(t), c(t))`` from :func:`atls_gym.dynamics.step` (Euler like the
paper, or RK4), control bounds (the RPM bound is the lower/upper bound of the decision variable, dropped
to 650 RPM in the loading phase without rebuilding), the initial state as an equality, and the docking
angle ``psi(T) = psi_d + s_psi``. The docking angle is "applied only when the docking point is within the
horizon" by passing ``lambda_s`` as a parameter: with ``lambda_s > 0`` the slack is penalised and the
constraint pulls psi(T) to psi_d; with ``lambda_s = 0`` the slack is free and the constraint is inert.

Layout for structure-exploiting solvers (fatrop): the decision vector is stage-ordered
``[s_0, c_0, s_1, c_1, ..., s_{N-1}, c_{N-1}, s_psi, s_N]`` (the slack is a third control of the last
stage), every cost term is stage-separable, and the terminal-angle constraint is written on stage N-1 as
``f(s_{N-1}, c_{N-1})[psi] - psi_d - s_psi`` (the same quantity as psi(T) once the dynamics hold), so
each constraint touches one stage only. Engine speed is scaled to thousands of RPM inside the NLP.

Frames: trailer frame (origin at the docking point of the bow, x up the ramp, y left, psi CCW); the
state is the CG pose and body velocities ``[x, y, psi, u, v, r]`` as in :mod:`atls_gym.dynamics`.
"""

from __future__ import annotations

import time
import warnings
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import casadi as ca
import numpy as np

from atls_gym.dynamics import step as dynamics_step
from atls_gym.layout import Layout
from atls_gym.params import BoatParams

from .compiled import CacheWarning, compiled_library
from .config import MPCConfig

__all__ = ["DockingNLP", "NLPProblem", "PlanInput", "Plan", "SolveStats", "RPM_SCALE", "PARAMETERS", "build_problem"]

RPM_SCALE = 1000.0
"""Engine speed is a decision variable in thousands of RPM (DESIGN.md 4: keeps the Hessian well scaled)."""

NX = 6
NU = 2
PARAMETERS = Layout("nlp_parameter", [("x0", NX), ("reference", NX), ("q", NX), ("r", NU), ("lambda_s", 1),
                                      ("psi_d", 1), ("wind", 2)])
"""The NLP's parameter vector ``p`` by name (as do-mpc's structured variables, kept simple): the fields
of :class:`PlanInput`, written by :meth:`PlanInput.parameter_vector` and read by :func:`build_problem`."""
N_PARAM = PARAMETERS.size


@dataclass(frozen=True)
class PlanInput:
    """What one re-plan needs (all trailer frame, SI units).

    :param x0: measured state ``[x, y, psi, u, v, r]`` (CG, m, rad, m/s, rad/s); psi unwrapped.
    :param reference: ``s_ref``, the buffer point as a full state ``[x, y, psi, u, v, r]``.
    :param q: diagonal of Lambda_ref (6 weights).
    :param r: diagonal of Lambda_tau on (RPM/1000, azimuth rad).
    :param lambda_s: slack weight; 0 switches the docking-angle constraint off.
    :param psi_d: docking heading [rad] on the same 2 pi branch as ``x0[2]``.
    :param wind: true wind ``(speed m/s, from_angle rad)`` the model sees.
    :param rpm_limit: bound on |RPM| for this plan.
    :param rpm_min: lower RPM bound (None: -rpm_limit). The loading phase keeps it just under the
        neutral threshold: the thrust law is flat at 0 RPM (F ~ |n| n, gated by neutral), a stationary
        point a gradient solver cannot leave once a plan coasts there.
    """

    x0: np.ndarray
    reference: np.ndarray
    q: np.ndarray
    r: np.ndarray
    lambda_s: float
    psi_d: float
    wind: tuple[float, float]
    rpm_limit: float
    rpm_min: float | None = None

    def parameter_vector(self) -> np.ndarray:
        """The NLP's parameters ``p`` (:data:`PARAMETERS`) from this input's fields of the same names.

        :raises ValueError: a field of the wrong size, or a value that is not finite."""
        p = np.empty(N_PARAM)
        for name in PARAMETERS.names:
            value = np.asarray(getattr(self, name), float).ravel()
            if value.size != PARAMETERS.widths[name]:
                raise ValueError(f"plan input {name} has {value.size} values, expected {PARAMETERS.widths[name]}")
            p[PARAMETERS.span(name)] = value
        if not np.all(np.isfinite(p)):
            raise ValueError(f"plan input is not finite: {p!r}")
        return p


@dataclass
class SolveStats:
    """``last_solve`` of the agent: wall time [s], iterations, solver used, status text, success flag."""

    time: float = 0.0
    iterations: int = 0
    solver: str = ""
    status: str = "not solved"
    success: bool = False
    fallback: str = ""  # "" (fresh solution), "shifted" (previous plan), "neutral"
    attempts: list[tuple[str, str, float]] = field(default_factory=list)
    deadline_missed: bool = False  # no fresh plan within MPCConfig.step_budget (stopped, skipped or late)


@dataclass
class Plan:
    """``last_plan`` of the agent: predicted states (N+1, 6) and controls (N, 2) in physical units.

    ``controls[:, 0]`` is RPM, ``controls[:, 1]`` azimuth [rad]; ``times`` [s] from the plan start.
    """

    states: np.ndarray
    controls: np.ndarray
    slack: float
    times: np.ndarray


@dataclass
class NLPProblem:
    """The symbolic NLP: ``nlp`` dict for ``nlpsol`` and the numeric layout around it."""

    nlp: dict[str, ca.SX]
    equality: list[bool]
    lbg: np.ndarray
    ubg: np.ndarray
    n_stages: int
    x_index: np.ndarray   # (N+1, 6) indices of the states in the decision vector
    u_index: np.ndarray   # (N, 2) indices of the controls
    s_index: int          # index of the slack
    g_gap_index: np.ndarray  # (N, 6) indices of the gap constraints (for shifting duals)
    dynamics: ca.Function    # F(s, c_scaled, wind) -> s_next, the discrete model used in the NLP


def discrete_dynamics(params: BoatParams, config: MPCConfig) -> ca.Function:
    """``F(s, c, wind) -> s_next`` over one stage, ``c = [RPM/1000, azimuth]``, from atls_gym.dynamics."""
    s = ca.SX.sym("s", NX)
    c = ca.SX.sym("c", NU)
    w = ca.SX.sym("wind", 2)
    control = ca.vertcat(RPM_SCALE * c[0], c[1])
    nxt = dynamics_step(s, control, params, wind=(w[0], w[1]), dt=config.dt, method=config.integrator,
                        neutral_blend_rpm=config.neutral_blend_rpm)
    return ca.Function("F", [s, c, w], [nxt], ["s", "c", "wind"], ["s_next"])


def build_problem(params: BoatParams, config: MPCConfig) -> NLPProblem:
    """The stage-ordered SX NLP of the module docstring (cost in this function)."""
    N = config.stages
    F = discrete_dynamics(params, config)
    P = ca.SX.sym("p", N_PARAM)
    x0p, sref, q, rw = (P[PARAMETERS[name]] for name in ("x0", "reference", "q", "r"))
    lam_s, psi_d, wind = (P[PARAMETERS[name]] for name in ("lambda_s", "psi_d", "wind"))

    xs = [ca.SX.sym(f"s{k}", NX) for k in range(N + 1)]
    us = [ca.SX.sym(f"c{k}", NU) for k in range(N)]
    slack = ca.SX.sym("s_psi")
    w: list[ca.SX] = []
    x_index = np.zeros((N + 1, NX), dtype=int)
    u_index = np.zeros((N, NU), dtype=int)
    offset = 0
    for k in range(N):
        w += [xs[k], us[k]]
        x_index[k] = np.arange(offset, offset + NX)
        u_index[k] = np.arange(offset + NX, offset + NX + NU)
        offset += NX + NU
    w.append(slack)
    s_index = offset
    offset += 1
    w.append(xs[N])
    x_index[N] = np.arange(offset, offset + NX)

    # --- the cost J: control effort, deviation from the buffer point, docking-angle slack ---
    J = 0
    for k in range(N):
        J += rw[0] * us[k][0] ** 2 + rw[1] * us[k][1] ** 2                  # c^T Lambda_tau c
        ds = xs[k + 1] - sref
        J += ca.dot(q, ds * ds)                                              # ds^T Lambda_ref ds
    # A tiny fixed weight keeps the slack's Hessian regular when lambda_s = 0 (constraint inert).
    J += (lam_s + 1e-6) * slack ** 2                                        # lambda_s s_psi^2

    g: list[ca.SX] = []
    equality: list[bool] = []
    g_gap_index = np.zeros((N, NX), dtype=int)
    row = 0
    for k in range(N):
        nxt = F(xs[k], us[k], wind)
        g.append(xs[k + 1] - nxt)                                            # dynamics (multiple shooting)
        g_gap_index[k] = np.arange(row, row + NX)
        row += NX
        equality += [True] * NX
        if k == 0:
            g.append(xs[0] - x0p)                                            # initial state
            row += NX
            equality += [True] * NX
        if k == N - 1:
            g.append(nxt[2] - psi_d - slack)                                 # psi(T) = psi_d + s_psi
            row += 1
            equality += [True]
    gv = ca.vertcat(*g)
    nlp = {"x": ca.vertcat(*w), "f": J, "g": gv, "p": P}
    zeros = np.zeros(gv.shape[0])
    return NLPProblem(nlp=nlp, equality=equality, lbg=zeros, ubg=zeros.copy(), n_stages=N,
                      x_index=x_index, u_index=u_index, s_index=s_index, g_gap_index=g_gap_index, dynamics=F)


FATROP_SHARE = 0.85
"""Share of the step budget left when fatrop starts that its iteration cap is sized for (the rest: the spread
of iteration times, and the plan's extraction)."""
CAP_RATIO = 0.7
"""Ratio of successive iteration caps of the compiled fatrop solvers (150, 105, 73, ... 1): a solve gets the
largest that fits the budget left."""
IPOPT_START_TIME = 0.01
"""Time [s] IPOPT takes to its first iteration (~8 ms, interpreted, here) until solves have measured it; it is
started only with 1.5 times the median of the last 8 left in the budget."""


class DeadlineStop(ca.Callback):
    """IPOPT's iteration callback: stop (``User_Requested_Stop``, current iterate returned) when the next
    iteration, as long as the longest one so far, would end past ``deadline`` (a ``time.perf_counter()``)."""

    def __init__(self, nw: int, ng: int, n_param: int) -> None:
        ca.Callback.__init__(self)
        self._sizes = {"x": nw, "f": 1, "g": ng, "lam_x": nw, "lam_g": ng, "lam_p": n_param}
        self.deadline = float("inf")
        self.first_call = 0.0  # [s] from start() to the first iteration, of the last solve
        self._last = 0.0
        self._longest = 0.0
        self._calls = 0
        self.construct("atls_mpc_deadline", {})

    def start(self, deadline: float) -> None:
        self.deadline = deadline
        self._last = time.perf_counter()
        self._longest = 0.0
        self._calls = 0

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "stop"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._sizes[ca.nlpsol_out(i)], 1)

    def eval(self, arg: Any) -> list[int]:
        now = time.perf_counter()
        if self._calls == 0:
            self.first_call = now - self._last
        else:
            self._longest = max(self._longest, now - self._last)
        self._calls += 1
        self._last = now
        return [int(now + self._longest > self.deadline)]


class DockingNLP:
    """The NLP built once, re-solved every control step from the shifted previous solution.

    ``solve(plan_input)`` never raises on a solver failure: it tries the configured solver (fatrop),
    then IPOPT, and returns ``(Plan, SolveStats)`` with ``stats.success`` False when both failed (the
    agent then falls back to the shifted previous plan, then to neutral).

    Built with ``config.step_budget`` (the default), a solve keeps the wall-clock ``deadline`` it is given (the
    agent gives its step's start plus the budget; without one a solve is unbounded). fatrop has no time limit
    of its own, so its iteration cap is sized from its time per iteration (:attr:`iteration_time`: timed on
    cold starts when the NLP is built, then tracked over the solves, so that it follows the machine's load):
    compiled, a ladder of fatrop solvers with caps ``max_iter``, x0.7, ... 1 is built (12 ms each) and each
    solve takes the largest cap that fits the budget left (:attr:`fatrop_cap`); interpreted (a build takes
    ~1 s), one more cap beside ``max_iter``, sized for the whole budget. IPOPT runs only with time left and is stopped at the
    deadline (:class:`DeadlineStop`). ``stats.deadline_missed`` tells a solve that was stopped, skipped or
    finished late; its last iterate is kept as the next warm start, so a cold start the budget cut short
    goes on at the next control step.
    """

    def __init__(self, params: BoatParams, config: MPCConfig | None = None) -> None:
        self.params = params
        self.config = config if config is not None else MPCConfig()
        self.problem = build_problem(params, self.config)
        self.n_stages = self.problem.n_stages
        self.nw = int(self.problem.nlp["x"].shape[0])
        self.ng = int(self.problem.nlp["g"].shape[0])
        self._solvers: dict[str, ca.Function] = {}
        self.library: Path | None = None  # the compiled NLP functions in use (None: interpreted)
        budget = self.config.step_budget
        self._deadline_stop = DeadlineStop(self.nw, self.ng, N_PARAM) if budget is not None else None
        self._ipopt_starts: deque[float] = deque([IPOPT_START_TIME], maxlen=8)  # [s], as measured
        order = ["fatrop", "ipopt"] if self.config.solver == "fatrop" else ["ipopt"]
        for name in order:
            # Only the primary solver is compiled: the fallback runs in ~1 re-plan in 1000.
            self._solvers[name] = self._make_solver(name, compile_=name == order[0] and self.config.jit != "off")
        self.order = order
        self._w: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._prev_plan: Plan | None = None
        self.dynamics = self.problem.dynamics
        max_iter = int(self.config.max_iter)
        self.fatrop_cap = max_iter
        """fatrop's iteration cap in the last solve: ``config.max_iter``, or fewer to fit the step budget."""
        self.iteration_time = float("nan")
        """fatrop's time per iteration [s] (with a step budget): a solve of n iterations takes about
        ``iteration_time * (n + 1)`` (the + 1: its set-up). The median over the last 16 solves, so that it
        follows the machine's load without jumping at one slow solve; timed on cold starts when built."""
        self._iteration_times: deque[float] = deque(maxlen=16)
        self._fatrop: dict[int, ca.Function] = {}  # by iteration cap, below the largest (with a step budget)
        self._top_cap = 0  # the largest cap, max_iter (0: no step budget)
        if budget is not None and "fatrop" in self._solvers:
            self._iteration_times.extend(self._time_fatrop_iteration())
            self.iteration_time = float(np.median(self._iteration_times))
            if self.library is not None:
                caps = {max(1, int(max_iter * CAP_RATIO ** k)) for k in range(64)}
            else:
                caps = {max(1, min(int(FATROP_SHARE * budget / self.iteration_time) - 1, max_iter))}
            # The largest cap is _solvers["fatrop"] itself (for solves without a deadline), the others beside it.
            source: Any = str(self.library) if self.library is not None else self.problem.nlp
            extra = {} if self.library is not None else {"expand": True}
            for cap in sorted(caps - {max_iter}):
                self._fatrop[cap] = ca.nlpsol("atls_mpc_fatrop", "fatrop", source,
                                              {**self._options("fatrop", max_iter=cap), **extra})
            self._top_cap = max_iter

    # ------------------------------------------------------------------ build
    def _options(self, name: str, max_iter: int | None = None) -> dict[str, Any]:
        cfg = self.config
        opts: dict[str, Any] = {"print_time": False, "error_on_fail": False}
        if name == "fatrop":
            cap = int(cfg.max_iter if max_iter is None else max_iter)
            opts.update({"structure_detection": "auto", "equality": self.problem.equality, "debug": False,
                         "fatrop": {"print_level": 0, "max_iter": cap, "tolerance": cfg.tol,
                                    # CasADi's fatrop interface ignores lam_g0/lam_x0 (checked: any
                                    # duals give the same iterates), so every solve starts at mu_init.
                                    # A small one suits the primal warm start of the re-plans (median
                                    # 4 iterations at 1e-5, 8 at 1e-3); cold starts take ~60-100.
                                    "mu_init": 1e-5, "bound_push": 1e-6, "bound_frac": 1e-6}})
        else:
            # The fallback: IPOPT's robust defaults (it runs only when fatrop failed), from the primal guess.
            opts.update({"ipopt": {"print_level": 0, "max_iter": int(max(cfg.max_iter, 200)), "tol": cfg.tol,
                                   "sb": "yes"}})
            if self._deadline_stop is not None:
                opts["iteration_callback"] = self._deadline_stop
        return opts

    def _make_solver(self, name: str, compile_: bool = False) -> ca.Function:
        cfg = self.config
        opts = self._options(name)
        solver = ca.nlpsol(f"atls_mpc_{name}", name, self.problem.nlp, {**opts, "expand": True})
        library = compiled_library(solver, required=cfg.jit == "on") if compile_ else None
        if library is None:
            return solver
        try:
            loaded = ca.nlpsol(f"atls_mpc_{name}", name, str(library), opts)
        except RuntimeError as exc:  # checked in a child process already: this is not expected
            if cfg.jit == "on":
                raise RuntimeError(f"loading the compiled planner library {library} failed: {exc}") from exc
            warnings.warn(f"mpc_agent: loading the compiled planner library {library} failed ({exc}); the "
                          f"planner stays interpreted (slower)", CacheWarning, stacklevel=2)
            return solver
        self.library = library
        return loaded

    def _time_fatrop_iteration(self) -> list[float]:
        """fatrop's time per iteration [s] (see :attr:`iteration_time`) in three cold starts of a cruise problem."""
        P, cfg = self.params, self.config
        inp = PlanInput(x0=np.array([-60.0, 3.0, 0.3, 1.5, 0.0, 0.0]),
                        reference=np.array([-40.0, 2.0, 0.1, cfg.cruise_speed, 0.0, 0.0]),
                        q=np.array([cfg.q_x, cfg.q_y, cfg.q_psi, cfg.q_u, cfg.q_v, cfg.q_r]),
                        r=np.array([cfg.r_rpm, cfg.r_azimuth]), lambda_s=0.0, psi_d=0.0, wind=(5.0, 1.0),
                        rpm_limit=P.rpm_max, rpm_min=P.neutral_rpm - cfg.loading_min_rpm_below_neutral)
        lbx, ubx = self.bounds(inp.rpm_limit, inp.rpm_min)
        w0 = np.clip(self.initial_guess(inp), lbx, ubx)
        solver = self._solvers["fatrop"]
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            solver(x0=w0, p=inp.parameter_vector(), lbx=lbx, ubx=ubx, lbg=self.problem.lbg, ubg=self.problem.ubg)
            times.append((time.perf_counter() - t0) / (max(int(solver.stats().get("iter_count", 1)), 0) + 1))
        return times

    # ------------------------------------------------------------------ warm start
    def reset(self) -> None:
        """Forget the warm start (start of an episode)."""
        self._w = None
        self._lam_g = None
        self._lam_x = None
        self._prev_plan = None

    def bounds(self, rpm_limit: float, rpm_min: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds: ``rpm_min`` (default -rpm_limit) <= RPM <= rpm_limit, |azimuth| <= azimuth_max,
        states and slack free."""
        lbx = np.full(self.nw, -np.inf)
        ubx = np.full(self.nw, np.inf)
        lim = float(min(rpm_limit, self.params.rpm_max)) / RPM_SCALE
        low = -lim if rpm_min is None else min(float(rpm_min) / RPM_SCALE, lim)
        lbx[self.problem.u_index[:, 0]] = low
        ubx[self.problem.u_index[:, 0]] = lim
        lbx[self.problem.u_index[:, 1]] = -self.params.azimuth_max
        ubx[self.problem.u_index[:, 1]] = self.params.azimuth_max
        return lbx, ubx

    def initial_guess(self, inp: PlanInput, rpm_guess: float = 900.0) -> np.ndarray:
        """A cold start: roll the model out from x0 at ``rpm_guess`` with a heading-hold on the azimuth.

        Starting at 0 RPM would be a saddle of the thrust law (F ~ |n| n, flat at 0 and gated by neutral),
        so a cold start is given some forward thrust.
        """
        w = np.zeros(self.nw)
        x = np.asarray(inp.x0, float).copy()
        rpm = float(np.clip(rpm_guess, -inp.rpm_limit if inp.rpm_min is None else inp.rpm_min, inp.rpm_limit))
        for k in range(self.n_stages):
            w[self.problem.x_index[k]] = x
            heading_err = np.arctan2(inp.reference[1] - x[1], inp.reference[0] - x[0]) - x[2]
            heading_err = (heading_err + np.pi) % (2 * np.pi) - np.pi
            alpha = float(np.clip(-1.0 * heading_err, -self.params.azimuth_max, self.params.azimuth_max))
            c = np.array([rpm / RPM_SCALE, alpha])
            w[self.problem.u_index[k]] = c
            x = np.asarray(self.dynamics(x, c, np.asarray(inp.wind, float))).ravel()
        w[self.problem.x_index[self.n_stages]] = x
        w[self.problem.s_index] = x[2] - inp.psi_d
        return w

    def _shifted_guess(self, inp: PlanInput) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        assert self._w is not None
        pb = self.problem
        w = self._w.copy()
        xs = self._w[pb.x_index]
        us = self._w[pb.u_index]
        xs = np.vstack([xs[1:], xs[-1:]])
        held = self.config.warm_start == "held"
        if not held:
            us = np.vstack([us[1:], us[-1:]])
        # The last state is extrapolated with the repeated last control so the guess is dynamically consistent.
        xs[-1] = np.asarray(self.dynamics(xs[-2], us[-1], np.asarray(inp.wind, float))).ravel()
        xs[0] = inp.x0
        w[pb.x_index] = xs
        w[pb.u_index] = us
        w[pb.s_index] = xs[-1][2] - inp.psi_d
        lam_g = None
        if self._lam_g is not None:
            lam_g = self._lam_g.copy()
            gaps = self._lam_g[pb.g_gap_index]
            lam_g[pb.g_gap_index] = np.vstack([gaps[1:], gaps[-1:]])
        lam_x = None
        if self._lam_x is not None:
            lam_x = self._lam_x.copy()
            if not held:
                lu = self._lam_x[pb.u_index]
                lam_x[pb.u_index] = np.vstack([lu[1:], lu[-1:]])
        return w, lam_g, lam_x

    # ------------------------------------------------------------------ solve
    def solve(self, inp: PlanInput, *, warm: bool = True, deadline: float | None = None) -> tuple[Plan, SolveStats]:
        """Solve for ``inp``; returns the plan (the guess if all solvers failed) and the statistics.

        :param deadline: ``time.perf_counter()`` by which the plan is due (the agent passes its step's start
            plus ``config.step_budget``); None: no deadline. Ignored when the NLP was built without a step
            budget (``config.step_budget=None``: nothing to keep it with).
        """
        if deadline is None or self.config.step_budget is None:
            deadline = float("inf")
        p = inp.parameter_vector()
        lbx, ubx = self.bounds(inp.rpm_limit, inp.rpm_min)
        if warm and self._w is not None:
            w0, lam_g0, lam_x0 = self._shifted_guess(inp)
            flat = (self.params.neutral_rpm - 2.0 * max(self.config.neutral_blend_rpm, 1.0)) / RPM_SCALE
            if np.all(np.abs(w0[self.problem.u_index[:, 0]]) < flat):
                # A plan coasting deep in neutral all the way sits where the thrust law has no gradient
                # (F ~ |n| n, gated): a stationary point the solver cannot leave. Reseed it with thrust.
                w0, lam_g0, lam_x0 = self.initial_guess(inp), None, None
        else:
            w0, lam_g0, lam_x0 = self.initial_guess(inp), None, None
        w0 = np.clip(w0, lbx, ubx)
        stats = SolveStats()
        t_start = time.perf_counter()
        max_iter = int(self.config.max_iter)
        stopped: np.ndarray | None = None  # the iterate a solver was stopped at by the deadline
        for name in self.order:
            t0 = time.perf_counter()
            solver = self._solvers[name]
            if name == "fatrop" and self._top_cap:
                allowed = FATROP_SHARE * (deadline - t0) / self.iteration_time - 1  # iterations that fit
                if allowed < 1:
                    stats.attempts.append((name, f"not started: {1e3 * (deadline - t0):.1f} ms of the step "
                                                 f"budget left", 0.0))
                    stats.deadline_missed = True
                    break
                caps = [self._top_cap, *self._fatrop]
                # (The smallest cap is taken even when it does not fit, interpreted: the best there is.)
                self.fatrop_cap = max([cap for cap in caps if cap <= allowed] or [min(caps)])
                if self.fatrop_cap != self._top_cap:
                    solver = self._fatrop[self.fatrop_cap]
            if name == "ipopt" and self._deadline_stop is not None:
                if deadline - t0 < 1.5 * float(np.median(self._ipopt_starts)):
                    stats.attempts.append((name, f"not started: {1e3 * (deadline - t0):.1f} ms of the step "
                                                 f"budget left", 0.0))
                    stats.deadline_missed = True
                    break
                self._deadline_stop.start(deadline)
            args: dict[str, Any] = {"x0": w0, "p": p, "lbx": lbx, "ubx": ubx,
                                    "lbg": self.problem.lbg, "ubg": self.problem.ubg}
            if lam_g0 is not None:
                args["lam_g0"] = lam_g0
            if lam_x0 is not None:
                args["lam_x0"] = lam_x0
            try:
                res = solver(**args)
                st = solver.stats()
                ok = bool(st.get("success", False))
                status = str(st.get("return_status", st.get("unified_return_status", "")))
                iters = int(st.get("iter_count", -1))
                w = np.asarray(res["x"]).ravel()
                if not np.all(np.isfinite(w)):
                    ok = False
                    status = f"non-finite solution ({status})"
            except Exception as exc:  # a solver crash must never end an episode
                ok, status, iters, res, w = False, f"exception: {exc}", -1, None, None
            took = time.perf_counter() - t0
            stats.attempts.append((name, status, took))
            if name == "fatrop" and self._top_cap and iters >= 0:
                self._iteration_times.append(took / (iters + 1))
                self.iteration_time = float(np.median(self._iteration_times))
            if name == "ipopt" and self._deadline_stop is not None and iters >= 0:
                # What IPOPT needs before its first iteration (for the next "not started").
                self._ipopt_starts.append(self._deadline_stop.first_call)
            cut = (name == "fatrop" and self.fatrop_cap < max_iter and iters >= self.fatrop_cap) or (
                name == "ipopt" and status == "User_Requested_Stop")
            if not ok and cut:
                stats.deadline_missed = True
                if w is not None and np.all(np.isfinite(w)):
                    stopped = w
                stats.iterations = iters
                break
            if ok:
                assert res is not None and w is not None
                self._w = w
                self._lam_g = np.asarray(res["lam_g"]).ravel()
                self._lam_x = np.asarray(res["lam_x"]).ravel()
                stats.solver, stats.status, stats.iterations, stats.success = name, status, iters, True
                break
            stats.iterations = iters
            # The dual warm start may be what made it fail: retry the fallback from the primal guess only.
            lam_g0, lam_x0 = None, None
            args.pop("lam_g0", None)
            args.pop("lam_x0", None)
        stats.time = time.perf_counter() - t_start
        if stats.success and time.perf_counter() > deadline:
            stats.deadline_missed = True  # a fresh plan, but late: the next step warm-starts from it
        if not stats.success:
            stats.solver = self.order[-1]
            stats.status = "; ".join(f"{n}: {s}" for n, s, _ in stats.attempts)
            if stopped is not None:
                # Go on from where the budget stopped it: a cold start may need more than one step.
                self._w, self._lam_g, self._lam_x = stopped, None, None
            plan = self._plan_from(w0)
            return plan, stats
        plan = self._plan_from(self._w)  # type: ignore[arg-type]
        self._prev_plan = plan
        return plan, stats

    def _plan_from(self, w: np.ndarray) -> Plan:
        xs = w[self.problem.x_index].copy()
        us = w[self.problem.u_index].copy()
        us[:, 0] *= RPM_SCALE
        times = np.arange(self.n_stages + 1) * self.config.dt
        return Plan(states=xs, controls=us, slack=float(w[self.problem.s_index]), times=times)

    def forget_solution(self) -> None:
        """Drop the stored solution (after a failure, so the next solve starts cold)."""
        self._w = None
        self._lam_g = None
        self._lam_x = None
