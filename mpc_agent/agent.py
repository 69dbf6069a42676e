"""``MPCAgent``: the paper's planner behind the SB3 ``predict`` API, and :func:`run_episode`.

Pipeline per control step (paper, Fig. 3 and sections IV-V), all in the trailer frame (origin at the
docking point of the bow, x up the ramp, y left, psi CCW):

1. Read the estimated state from the observation; convert the anemometer's apparent wind to the true
   wind (:mod:`mpc_agent.wind_estimate`); with the anemometer off the model sees no wind.
2. Follow the reference path (Dubins to the extended docking point, then straight in,
   :mod:`mpc_agent.reference`), re-planned when the boat is far off it.
3. Pick the buffer point (:mod:`mpc_agent.buffer_point`); once it is reached the docking point is the
   reference and the RPM bound drops to 650 (loading phase).
4. In the loading phase, check docking feasibility; bail (reverse) while infeasible (:mod:`mpc_agent.bail`).
5. Otherwise solve the NLP (:mod:`mpc_agent.nlp`) warm-started, and apply its first control. A failed
   solve falls back to the shifted previous plan, then to neutral; nothing raises inside an episode.
   So does a step whose plan is not ready within ``MPCConfig.step_budget`` of the step's start (a deadline
   miss, counted in ``stats["deadline_misses"]``).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict
from typing import Any

import numpy as np

from atls_gym.evaluation.episode import play_episode
from atls_gym.layout import OBS
from atls_gym.params import BoatParams

from .bail import SchmittTrigger, crab_angle, funnel_margin, stopping_distance, loading_capability, reverse_action, steady_turn, wind_drift
from .buffer_point import BufferPoint, buffer_point, clamp_arclength, projected_distance
from .config import MPCConfig
from .nlp import DockingNLP, Plan, PlanInput, SolveStats
from .reference import ReferencePath, reference_path
from .wind_estimate import WindFilter, true_wind

__all__ = ["MPCAgent", "turning_radius", "run_episode"]

OBS_SIZE = OBS.size
_O = OBS.at


def turning_radius(params: BoatParams, config: MPCConfig) -> float:
    """Dubins radius [m]: ``config.turning_radius`` or the margin times the steady full-lock turn radius
    at the RPM that gives the cruise speed (from the dynamics)."""
    if config.turning_radius is not None:
        return float(config.turning_radius)
    rpm = _rpm_for_speed(params, config.cruise_speed)
    u, _, r = steady_turn(params, rpm, params.azimuth_max)
    return float(config.turn_radius_margin * u / max(abs(r), 1e-6))


def _rpm_for_speed(params: BoatParams, speed: float) -> float:
    lo, hi = params.neutral_rpm, params.rpm_max
    if steady_turn(params, hi, 0.0)[0] <= speed:
        return hi
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if steady_turn(params, mid, 0.0, seconds=60.0)[0] < speed:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


class MPCAgent:
    """The paper's planner as an agent with Stable-Baselines3's ``predict`` API.

    :param env: a ``TrailerLoading-v0`` env (possibly wrapped); the boat (``env.unwrapped.params``), the
        trailer (``env.unwrapped.trailer``) and the step ``env.unwrapped.dt`` are read from it, so an
        identified boat file drives the planner too. ``None`` with ``params=`` for use without an env.
    :param config: an :class:`~mpc_agent.config.MPCConfig`; keyword arguments override its fields.

    Attributes for plots and logs: :attr:`last_plan` (predicted states and controls, physical units),
    :attr:`last_solve` (time, iterations, solver, status), :attr:`stats` (bails, solves, failures...),
    :attr:`last_reference` (the buffer point), :attr:`path` (the reference path).
    """

    def __init__(self, env: Any = None, *, params: BoatParams | None = None, config: MPCConfig | None = None,
                 **overrides: Any) -> None:
        base = env.unwrapped if env is not None else None
        if params is None:
            if base is None or not isinstance(getattr(base, "params", None), BoatParams):
                raise ValueError("MPCAgent needs an env with .unwrapped.params (a BoatParams) or params=")
            params = base.params
        self.params: BoatParams = params
        self.config = (config or MPCConfig()).replace(**overrides) if overrides else (config or MPCConfig())
        trailer = getattr(base, "trailer", None) if base is not None else None
        # The env's trailer, when it has one, says where the rails begin (the config's value otherwise).
        self.trailer_length = float(getattr(trailer, "length", self.config.trailer_entry))
        self.clearance = float(getattr(trailer, "clearance", 0.30))
        env_dt = float(getattr(base, "dt", self.config.dt)) if base is not None else self.config.dt
        if abs(env_dt - self.config.dt) > 1e-9:
            # The warm start shifts the plan by one stage per control step: the stage must be the step.
            self.config = self.config.replace(dt=env_dt, horizon=round(self.config.horizon / env_dt) * env_dt)
        self.dt = self.config.dt
        self.psi_d = 0.0  # the trailer frame's docking heading
        self.radius = turning_radius(self.params, self.config)
        self.capability = loading_capability(self.params, min(self.config.docking_rpm_limit, self.params.rpm_max))
        # The bail is pointless once the boat cannot stop before the rails: commit that far out.
        lim = min(self.config.docking_rpm_limit, self.params.rpm_max, abs(self.config.bail_rpm))
        self.commit_distance = self.trailer_length + (
            stopping_distance(self.params, self.capability.surge, lim, self.dt) if self.config.bail_commit_stop else 0.0)
        self.nlp = DockingNLP(self.params, self.config)
        self.reset()

    # ------------------------------------------------------------------ episode state
    def reset(self) -> None:
        """Start a new episode: forget the path, warm start, wind filter, bail state and statistics."""
        cfg = self.config
        self.nlp.reset()
        self.path: ReferencePath | None = None
        self._s_clamp = 0.0
        self._s_boat = 0.0
        self._psi_prev: float | None = None
        self._loading = False
        self._wind_filter = WindFilter(cfg.wind_filter_tau, self.dt)
        self._trigger = SchmittTrigger(cfg.bail_enter_margin, cfg.bail_exit_margin,
                                       max(1, cfg.bail_enter_dwell), max(1, cfg.bail_exit_dwell))
        self._psi_hold = 0.0
        self._plan_age = 0
        self._good_plan: Plan | None = None
        self.bailing = False
        self.last_plan: Plan | None = None
        self.last_solve = SolveStats()
        self.last_reference: BufferPoint | None = None
        self.last_margin = math.inf
        self.last_wind = (0.0, 0.0)
        self.stats: dict[str, Any] = {"bails": 0, "solves": 0, "solver_failures": 0, "fallback_shifted": 0,
                                      "fallback_neutral": 0, "ipopt_used": 0, "path_replans": 0, "deadline_misses": 0,
                                      "solve_times": [], "loading_since_step": None, "steps": 0}

    # ------------------------------------------------------------------ SB3 API
    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """The normalised action ``[rpm / rpm_max, azimuth / azimuth_max]`` (float32) for one observation.

        Like SB3: ``observation`` of shape (13,) or (1, 13) (one env; the planner keeps per-episode state),
        ``episode_start`` true resets it, ``state`` is passed through; the action has the batch shape of
        the observation. Never raises on a solver failure.
        """
        obs = np.asarray(observation, dtype=float)
        batched = obs.ndim == 2
        if batched:
            if obs.shape[0] != 1:
                raise ValueError(f"MPCAgent plans for one boat; got a batch of {obs.shape[0]} observations")
            obs = obs[0]
        if obs.shape != (OBS_SIZE,):
            raise ValueError(f"observation must have shape ({OBS_SIZE},), got {np.shape(observation)}")
        if episode_start is not None and bool(np.asarray(episode_start).ravel()[0]):
            self.reset()
        rpm, alpha = self._control(obs)
        action = np.array([rpm / self.params.rpm_max, alpha / self.params.azimuth_max], dtype=np.float32)
        action = np.clip(action, -1.0, 1.0)
        return (action[None, :] if batched else action), state

    # ------------------------------------------------------------------ the planner
    def _state_from(self, obs: np.ndarray) -> np.ndarray:
        psi = math.atan2(obs[_O.sin_psi], obs[_O.cos_psi])
        if self._psi_prev is not None:  # unwrap: the NLP's heading cost needs a continuous angle
            psi = self._psi_prev + math.atan2(math.sin(psi - self._psi_prev), math.cos(psi - self._psi_prev))
        self._psi_prev = psi
        return np.array([obs[_O.x], obs[_O.y], psi, obs[_O.u], obs[_O.v], obs[_O.r]], dtype=float)

    def _wind_from(self, obs: np.ndarray, x: np.ndarray) -> tuple[float, float]:
        speed, cos_wind, sin_wind = obs[_O.wind_speed], obs[_O.cos_wind], obs[_O.sin_wind]
        present = speed > 0 or cos_wind != 0 or sin_wind != 0
        if not (self.config.use_anemometer and present):
            return 0.0, 0.0  # the paper's ablation: without the anemometer the model sees no wind
        gamma = math.atan2(sin_wind, cos_wind)
        speed, frm = true_wind(float(speed), gamma, x[3], x[4], x[2])
        return self._wind_filter.update(speed, frm)

    def _control(self, obs: np.ndarray) -> tuple[float, float]:
        cfg, P = self.config, self.params
        deadline = None if cfg.step_budget is None else time.perf_counter() + cfg.step_budget
        self.stats["steps"] += 1
        x = self._state_from(obs)
        wind = self._wind_from(obs, x)
        self.last_wind = wind
        env_limit = float(obs[_O.rpm_limit]) * P.rpm_max
        bow_x = x[0] + P.bow_offset * math.cos(x[2])
        bow_y = x[1] + P.bow_offset * math.sin(x[2])

        # --- reference path and progress along it ---
        if self.path is None:
            self._new_path(x)
        assert self.path is not None
        s, dist = self.path.project(x[:2], self._s_boat - 2.0, self._s_boat + 40.0)
        if dist > cfg.replan_distance and not self._loading:
            self._new_path(x)
            s, dist = 0.0, 0.0
        self._s_boat = max(self._s_boat, s)
        in_zone = env_limit < P.rpm_max - 1e-6
        bp = buffer_point(self.path, self._s_boat, lookahead=cfg.lookahead, threshold=cfg.buffer_threshold,
                          bow_offset=P.bow_offset, wind_speed=wind[0], wind_from=wind[1],
                          gain=cfg.buffer_wind_gain, reached_tolerance=cfg.buffer_reached_tolerance,
                          s_clamp=self._s_clamp, psi_d=self.psi_d, force_loading=self._loading or in_zone)
        if bp.loading and not self._loading:
            self._loading = True
            self.stats["loading_since_step"] = self.stats["steps"]
        self.last_reference = bp

        # --- bail (loading phase only; committed once the boat could not stop before the rails) ---
        # A bail under way is not committed: it keeps reversing until the boat is feasible again (paper V-E),
        # though the boat coasts on past the commit line for a while after the reverse command.
        committed = bow_x > -self.commit_distance and not self.bailing
        if self._loading and cfg.bail and not committed:
            cap = self.capability
            drift = wind_drift(P, cap.surge, self.psi_d, wind[0], wind[1])
            # Aligned means holding the crab angle that keeps the track on the axis (the NLP crabs into
            # the wind by itself); measured from psi_d, a crab of 2-4 deg read as misaligned and bailed
            # boats that were on the axis a few metres before the rails.
            crab, drift = crab_angle(cap.surge, drift, cfg.max_crab)
            margin = funnel_margin(bow_x, bow_y, x[2] - crab, radius=cap.radius / cfg.bail_yaw_rate_fraction,
                                   surge=cap.surge, drift=drift, entry_x=-self.trailer_length,
                                   lateral_tolerance=max(self.clearance - 0.1, 0.0), psi_d=self.psi_d)
            self.last_margin = margin
            was = self.bailing
            if not was and self.stats["bails"] >= cfg.max_bails:
                self.bailing = False  # retries used up: keep trying to dock
            else:
                self.bailing = self._trigger.update(margin)
            if self.bailing and not was:
                self.stats["bails"] += 1
                self._psi_hold = x[2]
            if was and not self.bailing:
                self.nlp.reset()  # the old plan belongs to the abandoned attempt
                self._good_plan = None
                if cfg.bail_replan and not in_zone:
                    # Retry from a fresh approach: a new Dubins path to the extended point, cruising at the
                    # full RPM range. Staying in the loading phase (650 RPM, ~18 m turning radius) mostly
                    # re-enters the funnel's edge and bails again until the time runs out.
                    self._loading = False
                    self._new_path(x)
        elif self.bailing:
            self.bailing = False
            self._trigger.reset()
        if self.bailing:
            limit = min(env_limit, cfg.docking_rpm_limit)
            rpm_cmd = max(cfg.bail_rpm, -limit)
            return reverse_action(x[2], self._psi_hold, x[5], rpm_cmd, P)

        # --- the NLP ---
        inp = self._plan_input(x, bp, wind, env_limit, bow_x)
        plan, solve = self.nlp.solve(inp, deadline=deadline)
        self.stats["solves"] += 1
        self.stats["solve_times"].append(solve.time)
        self.last_solve = solve
        if solve.success and solve.solver == "ipopt":
            self.stats["ipopt_used"] += 1
        if solve.success and not solve.deadline_missed:
            self.last_plan = plan
            self._good_plan = plan
            self._plan_age = 0
            return float(plan.controls[0, 0]), float(plan.controls[0, 1])
        if solve.deadline_missed:
            self.stats["deadline_misses"] += 1  # the NLP keeps its last iterate as the next warm start
        else:
            self.stats["solver_failures"] += 1
            self.nlp.forget_solution()  # next step starts cold, not from a failed iterate
        self._plan_age += 1
        rpm, alpha = self._fallback(inp.rpm_limit, solve)
        if solve.success:  # late: too late for this step, the freshest plan for the next fallback
            self.last_plan = plan
            self._good_plan = plan
            self._plan_age = 0
        return rpm, alpha

    def _fallback(self, rpm_limit: float, solve: SolveStats) -> tuple[float, float]:
        """The shifted previous plan while it lasts, then neutral (no fresh plan this step)."""
        if self._good_plan is not None and self._plan_age < self._good_plan.controls.shape[0]:
            self.stats["fallback_shifted"] += 1
            solve.fallback = "shifted"
            c = self._good_plan.controls[self._plan_age]
            return float(np.clip(c[0], -rpm_limit, rpm_limit)), float(c[1])
        self.stats["fallback_neutral"] += 1
        solve.fallback = "neutral"
        return 0.0, 0.0

    def _new_path(self, x: np.ndarray) -> None:
        cfg = self.config
        self.path = reference_path(x[:3], self.params.bow_offset, cfg.extended_distance, self.radius, self.psi_d,
                                   min_extended_distance=cfg.min_extended_distance,
                                   length_slack=cfg.extended_slack)
        self._s_clamp = clamp_arclength(self.path, cfg.buffer_threshold, self.params.bow_offset, self.psi_d)
        self._s_boat = 0.0
        self.stats["path_replans"] += 1

    def _plan_input(self, x: np.ndarray, bp: BufferPoint, wind: tuple[float, float], env_limit: float,
                    bow_x: float) -> PlanInput:
        cfg, P = self.config, self.params
        # psi_d on the 2 pi branch of the boat's unwrapped heading.
        psi_d = self.psi_d + 2.0 * math.pi * round((x[2] - self.psi_d) / (2.0 * math.pi))
        if bp.loading:
            ref = np.array([bp.pose[0], bp.pose[1], psi_d, cfg.docking_speed, 0.0, 0.0])
            in_rails = bow_x > -self.trailer_length
            q = np.array([cfg.dock_q_x, cfg.rails_q_y if in_rails else cfg.dock_q_y,
                          cfg.rails_q_psi if in_rails else cfg.dock_q_psi, cfg.dock_q_u, cfg.dock_q_v, cfg.dock_q_r])
            limit = min(cfg.docking_rpm_limit, env_limit, P.rpm_max)
            # The docking point is "within the horizon" when the bow gets there in T at its current speed.
            to_go = projected_distance(bow_x, 0.0, self.psi_d)
            reach = max(x[3], cfg.docking_speed) * cfg.horizon
            lam = cfg.lambda_s if to_go <= reach else 0.0
            rpm_min = P.neutral_rpm - cfg.loading_min_rpm_below_neutral
        else:
            heading = bp.pose[2] + 2.0 * math.pi * round((x[2] - bp.pose[2]) / (2.0 * math.pi))
            ref = np.array([bp.pose[0], bp.pose[1], heading, cfg.cruise_speed, 0.0, 0.0])
            q = np.array([cfg.q_x, cfg.q_y, cfg.q_psi, cfg.q_u, cfg.q_v, cfg.q_r])
            limit = min(env_limit, P.rpm_max)
            lam = 0.0
            rpm_min = None if cfg.allow_reverse else P.neutral_rpm - cfg.loading_min_rpm_below_neutral
        return PlanInput(x0=x, reference=ref, q=q, r=np.array([cfg.r_rpm, cfg.r_azimuth]), lambda_s=lam,
                         psi_d=psi_d, wind=wind, rpm_limit=limit, rpm_min=rpm_min)

    @property
    def loading(self) -> bool:
        """True once the buffer point has been reached (docking point as reference, RPM limited)."""
        return self._loading

    @property
    def path_progress(self) -> float:
        """The boat's progress [m] along the current reference path."""
        return self._s_boat


def run_episode(env: Any, agent: MPCAgent, seed: int | None = None, options: dict[str, Any] | None = None,
                max_steps: int | None = None, record: bool = True) -> dict[str, Any]:
    """Run one episode of ``agent`` in ``env``; returns a results dict (JSON-friendly but for arrays).

    Keys: ``success``, ``first_attempt_success`` (loaded without a bail), ``bails``, ``failure_reason``,
    ``steps``, ``sim_time`` [s], ``final_bow`` (x, y) [m], ``final_heading`` [rad], ``final_speed`` [m/s],
    ``miss`` (|y| of the bow [m] when it reached the trailer's end, else at its closest approach),
    ``solve_time_median``/``solve_time_p99`` [s], ``solver_failures``, ``deadline_misses``, ``ipopt_used``, and with
    ``record`` the arrays ``true_states`` (T+1, 6), ``estimated_states``, ``actions`` (T, 2),
    ``loading`` and ``bailing`` flags (T,), ``wind`` (T, 2) true wind and ``solve_times`` (solves,).
    """
    P = agent.params
    loading: list[bool] = []
    bailing: list[bool] = []
    winds: list[np.ndarray] = []
    miss = None
    best = (math.inf, math.nan)

    def on_step(k: int, action: np.ndarray, before: dict[str, Any], info: dict[str, Any]) -> None:
        nonlocal miss, best
        ts = np.asarray(info["true_state"], float)
        bx = ts[0] + P.bow_offset * math.cos(ts[2])
        by = ts[1] + P.bow_offset * math.sin(ts[2])
        if miss is None and bx >= -agent.trailer_length:
            miss = abs(by)
        d = math.hypot(bx, by)
        if d < best[0]:
            best = (d, abs(by))
        if record:
            loading.append(agent.loading)
            bailing.append(agent.bailing)
            winds.append(np.asarray(info.get("wind", (0.0, 0.0)), float).copy())

    run = play_episode(agent, env, seed, options, max_steps=max_steps, on_step=on_step, record=record)
    info, steps, truncated = run.info, run.steps, run.truncated
    limit = max_steps if max_steps is not None else 10 ** 9
    ts = np.asarray(info["true_state"], float)
    times = np.asarray(agent.stats["solve_times"], float)
    success = bool(info.get("is_success", False))
    result: dict[str, Any] = {
        "seed": seed,
        "success": success,
        "first_attempt_success": success and agent.stats["bails"] == 0,
        "bails": int(agent.stats["bails"]),
        "failure_reason": None if success else info.get("failure_reason") or (
            "timeout" if truncated else "step_limit" if steps >= limit else "unknown"),
        "steps": steps,
        "sim_time": steps * agent.dt,
        "wall_time": run.wall_time,
        "final_bow": (float(ts[0] + P.bow_offset * math.cos(ts[2])), float(ts[1] + P.bow_offset * math.sin(ts[2]))),
        "final_heading": float(math.atan2(math.sin(ts[2]), math.cos(ts[2]))),
        "final_speed": float(ts[3]),
        "miss": float(miss if miss is not None else best[1]),
        "solve_time_median": float(np.median(times)) if times.size else math.nan,
        "solve_time_p99": float(np.percentile(times, 99)) if times.size else math.nan,
        "solves": int(agent.stats["solves"]),
        "solver_failures": int(agent.stats["solver_failures"]),
        "deadline_misses": int(agent.stats["deadline_misses"]),
        "ipopt_used": int(agent.stats["ipopt_used"]),
        "config": asdict(agent.config),
    }
    if record:
        result.update(true_states=run.true_states, estimated_states=run.estimated_states,
                      actions=run.actions.astype(float), loading=np.array(loading, bool),
                      bailing=np.array(bailing, bool), wind=np.array(winds).reshape(-1, 2), solve_times=times)
    return result
