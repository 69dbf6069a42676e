"""Configuration of the paper's planner (:class:`MPCConfig`), every field with its unit and default.

Weights follow the paper's cost (section IV, eq. for J and its slack form in V-D):
``Lambda_ref = diag(q_x, q_y, q_psi, q_u, q_v, q_r)`` on the deviation of the predicted state from the
(buffer-point) reference, ``Lambda_tau = diag(r_rpm, r_azimuth)`` on the controls (RPM in thousands,
azimuth in rad, the scaling the NLP uses) and ``lambda_s`` on the docking-angle slack. Two sets of state
weights exist: one while cruising toward the buffer point, one in the loading phase (docking point as the
reference, RPM limited to ``docking_rpm_limit``). The paper does not publish its weights; these were tuned
in the simulator (see ``benchmarks/mpc_success.py``).

Positions are in the trailer frame: origin at the docking point where the bow stops, x along the docking
heading (up the ramp), y to the left, psi counter-clockwise.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any

from atls_gym.dynamics import INTEGRATORS as DYNAMICS_INTEGRATORS, integrator_step

__all__ = ["MPCConfig", "PRESETS", "SOLVERS", "INTEGRATORS", "JIT_MODES", "WARM_STARTS"]

PRESETS = ("paper",)
"""Named planners: ``"paper"``, the paper's planner as published (feedforward, bail as in section V)."""
SOLVERS = ("fatrop", "ipopt")
INTEGRATORS = tuple(DYNAMICS_INTEGRATORS)
"""The integrators the NLP may discretise with: those of :data:`atls_gym.dynamics.INTEGRATORS`."""
JIT_MODES = ("auto", "on", "off")
WARM_STARTS = ("shifted", "held")
"""How a re-plan's initial guess is made from the previous plan (:attr:`MPCConfig.warm_start`)."""


def _f(default: Any, doc: str) -> Any:
    return field(default=default, metadata={"doc": doc})


@dataclass(frozen=True)
class MPCConfig:
    """All tunables of :class:`~mpc_agent.MPCAgent`; construction validates and raises ``ValueError``.

    Units: metres, seconds, radians, RPM (engine), m/s. Pass fields as keyword arguments to
    ``MPCAgent(env, **config)`` or build one and pass ``config=MPCConfig(...)``.
    """

    preset: str = _f("paper", "which planner: 'paper' is the paper's as published (feedforward plans, the bail "
                     "of section V); the fields below tune it")
    # --- horizon and model ---
    horizon: float = _f(8.0, "planning horizon T [s] (paper: 8 s)")
    dt: float = _f(0.1, "stage length [s] (paper: 10 Hz); horizon/dt stages (default 80)")
    integrator: str = _f("euler", "discretisation of the dynamics in the NLP: 'euler' (paper, IV-B) or 'rk4'")
    neutral_blend_rpm: float = _f(
        40.0, "width [RPM] of the smooth neutral-gear gate in the NLP. The real gearbox is a step at "
        "neutral_rpm: its zero gradient below 630 RPM would leave a gradient solver stuck in neutral and its "
        "jump breaks Newton convergence; 40 RPM keeps gradients informative while the gate is > 0.7 open at "
        "the 650 RPM loading limit")
    # --- solver ---
    solver: str = _f("fatrop", "'fatrop' (structure-exploiting interior point; IPOPT as fallback) or 'ipopt'")
    max_iter: int = _f(150, "fatrop's iteration cap per solve (warm-started re-plans need a median of 4, cold "
                       "starts 60-100); IPOPT, the fallback (or solver='ipopt'), gets at least 200")
    tol: float = _f(1e-4, "solver convergence tolerance")
    warm_start: str = _f("shifted", "a re-plan's initial guess from the previous plan: 'shifted' moves states and "
                         "controls one stage ahead (the textbook shift); 'held' shifts the states and keeps the "
                         "controls stage for stage, where a cruise plan's switch from full RPM to neutral sits "
                         "(a fixed number of stages before the horizon's end): p99 iterations 54 -> 24 on "
                         "replayed re-plans, but 98 against 103 of 200 paper episodes loaded (README 'Speed')")
    jit: str = _f("auto", "compile the NLP functions to C, cached per machine (mpc_agent.compiled; ~2x faster "
                  "re-plans): 'auto' when a C compiler is found, else interpreted; 'on' requires one; 'off'")
    step_budget: float | None = _f(
        0.08, "wall-clock budget [s] of the planner per control step, below the 10 Hz period: fatrop's "
        "iteration cap is sized from its time per iteration (timed when the agent is built, then tracked), "
        "IPOPT is stopped at the budget; a step without a fresh plan in time falls back to the shifted "
        "previous plan, then neutral, as for a failed solve (stats['deadline_misses']); None = unbounded")
    # --- cost: Lambda_tau (controls) ---
    r_rpm: float = _f(0.5, "Lambda_tau weight on engine speed [per (1000 RPM)^2]")
    r_azimuth: float = _f(2.0, "Lambda_tau weight on azimuth [per rad^2]")
    # --- cost: Lambda_ref while cruising to the buffer point ---
    q_x: float = _f(0.05, "Lambda_ref weight on x error [1/m^2], cruise")
    q_y: float = _f(0.05, "Lambda_ref weight on y error [1/m^2], cruise")
    q_psi: float = _f(2.0, "Lambda_ref weight on heading error [1/rad^2], cruise")
    q_u: float = _f(0.5, "Lambda_ref weight on surge-speed error [s^2/m^2], cruise")
    q_v: float = _f(0.0, "Lambda_ref weight on sway speed [s^2/m^2] (reference 0), cruise")
    q_r: float = _f(1.0, "Lambda_ref weight on yaw rate [s^2/rad^2] (reference 0), cruise")
    cruise_speed: float = _f(2.0, "surge-speed reference [m/s] while cruising")
    # --- cost: Lambda_ref in the loading phase (docking point is the reference) ---
    dock_q_x: float = _f(0.02, "Lambda_ref weight on x error [1/m^2], loading phase")
    dock_q_y: float = _f(2.0, "Lambda_ref weight on y error [1/m^2], loading phase")
    dock_q_psi: float = _f(20.0, "Lambda_ref weight on heading error [1/rad^2], loading phase")
    dock_q_u: float = _f(2.0, "Lambda_ref weight on surge-speed error [s^2/m^2], loading phase")
    dock_q_v: float = _f(0.0, "Lambda_ref weight on sway speed [s^2/m^2], loading phase")
    dock_q_r: float = _f(5.0, "Lambda_ref weight on yaw rate [s^2/rad^2], loading phase")
    docking_speed: float = _f(1.2, "surge-speed reference [m/s] in the loading phase (paper V-C: ~1 m/s)")
    rails_q_y: float = _f(0.0, "Lambda_ref weight on y error [1/m^2] once the bow is between the guide-ons "
                          "(bow within trailer_entry of the docking point): the rails hold the boat across, "
                          "so the NLP must not crab against the wind to hold y - a crab beyond ~4 deg wedges "
                          "the hull between the rails")
    rails_q_psi: float = _f(100.0, "Lambda_ref weight on heading error [1/rad^2] between the guide-ons")
    lambda_s: float = _f(200.0, "lambda_s: weight on the docking-angle slack s_psi^2 [1/rad^2]")
    # --- reference path and buffer point ---
    extended_distance: float = _f(75.0, "distance [m] of the extended docking point straight out from the "
                                  "docking point along the docking heading (paper V-A). 75 m, not 60: the "
                                  "boat must be lined up before the 50 m buffer threshold, where the RPM drops "
                                  "to 650 and the turning radius grows to ~18 m; with 60 m (slid in to 24 m "
                                  "for boats starting beside the trailer) it reached the threshold still "
                                  "20-30 deg off the axis")
    min_extended_distance: float = _f(65.0, "closest [m] the extended point may slide in for a boat starting "
                                      "close or beside the trailer; kept beyond buffer_threshold so the "
                                      "straight run always begins before the loading phase")
    extended_slack: float = _f(15.0, "a boat already closer than the extended point: the point slides in, "
                               "keeping the farthest whose path is at most this much [m] longer than the "
                               "shortest (no detour loops)")
    turning_radius: float | None = _f(None, "Dubins turning radius [m]; None = turn_radius_margin x the "
                                      "boat's steady full-lock turn radius at cruise RPM, from the dynamics")
    turn_radius_margin: float = _f(1.5, "factor on the boat's minimum turn radius for the Dubins path")
    lookahead: float = _f(25.0, "N: look-ahead distance [m] of the buffer point along the reference path")
    buffer_wind_gain: float = _f(0.5, "upwind shift of the buffer point per m/s of measured wind [m/(m/s)]")
    buffer_threshold: float = _f(50.0, "projected distance [m] from the trailer the buffer point never "
                                 "comes closer than; inside it the docking point is the reference (paper V-B)")
    buffer_reached_tolerance: float = _f(3.0, "the buffer point counts as reached within this path "
                                         "distance [m] of its 50 m clamp")
    replan_distance: float = _f(15.0, "re-plan the Dubins path when the boat is this far [m] off it")
    docking_rpm_limit: float = _f(650.0, "RPM bound once the buffer point is reached (paper V-C: 650)")
    allow_reverse: bool = _f(False, "let the NLP plan reverse RPM while cruising; False keeps RPM >= the "
                             "neutral band's lower edge everywhere (coasting, not reversing: no flat thrust "
                             "law at 0 RPM for the solver to get stuck on); the bail reverses regardless")
    loading_min_rpm_below_neutral: float = _f(
        60.0, "in the loading phase RPM stays >= neutral_rpm minus this (570 RPM): the boat keeps a small "
        "throttle (paper V-C) and coasts in neutral (570-630 RPM is neutral for the engine) but does not "
        "reverse; keeps the NLP off the flat thrust law at 0 RPM")
    wind_filter_tau: float = _f(1.0, "time constant [s] of the low-pass filter on the wind estimate; 0 = none")
    use_anemometer: bool = _f(True, "feed the measured wind to the model; False = the model sees no wind")
    # --- bail (paper V-E) ---
    bail: bool = _f(True, "enable the bailing mechanism")
    bail_rpm: float = _f(-1000.0, "fixed reverse RPM while bailing (clipped by the RPM limit in force)")
    bail_enter_margin: float = _f(0.0, "enter the bail when the funnel margin [m] falls below this")
    bail_exit_margin: float = _f(6.0, "leave the bail when the funnel margin [m] rises above this")
    bail_enter_dwell: int = _f(3, "control steps the margin must stay below the enter threshold")
    bail_exit_dwell: int = _f(5, "control steps the margin must stay above the exit threshold")
    bail_replan: bool = _f(True, "after a bail that ends outside the env's loading zone, leave the loading "
                           "phase and re-plan the Dubins path (retry from the extended point); False = resume "
                           "the loading phase where the reverse stopped")
    max_bails: int = _f(3, "cap on bails per episode; after it the agent keeps trying to dock")
    bail_yaw_rate_fraction: float = _f(0.8, "fraction of the boat's max yaw rate the feasibility funnel "
                                       "assumes (margin for the model error)")
    max_crab: float = _f(math.radians(3.0), "largest crab angle [rad] into the wind the bail funnel counts as "
                         "aligned (the hull must clear the rails: ~4 deg at most, heading tolerance 5 deg)")
    bail_commit_stop: bool = _f(True, "commit (no bail) once the bow is within the trailer length plus the "
                                "reverse stopping distance (~7 m at 650 RPM) of the docking point: a bail "
                                "started there still ends on the rails, and disturbed (False: commit at the rails)")
    trailer_entry: float = _f(7.0, "distance [m] behind the docking point where the bow enters the rails; "
                              "the funnel must align the boat by then (used only when the env has no trailer: "
                              "otherwise its TrailerParams.length)")

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("preset", "solver", "integrator", "jit", "warm_start"):
                continue
            if f.name in ("turning_radius", "step_budget") and value is None:
                continue
            if f.name in ("use_anemometer", "bail", "allow_reverse", "bail_replan", "bail_commit_stop"):
                if not isinstance(value, bool):
                    raise ValueError(f"MPCConfig.{f.name} must be True or False, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"MPCConfig.{f.name} must be a finite number, got {value!r}")
        if self.preset not in PRESETS:
            raise ValueError(f"MPCConfig.preset must be one of {PRESETS}, got {self.preset!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"MPCConfig.solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.warm_start not in WARM_STARTS:
            raise ValueError(f"MPCConfig.warm_start must be one of {WARM_STARTS}, got {self.warm_start!r}")
        if self.jit not in JIT_MODES:
            raise ValueError(f"MPCConfig.jit must be one of {JIT_MODES}, got {self.jit!r}")
        integrator_step(self.integrator, "MPCConfig.integrator")
        positive = ("horizon", "dt", "tol", "lookahead", "buffer_threshold", "turn_radius_margin",
                    "docking_rpm_limit", "replan_distance", "bail_yaw_rate_fraction", "docking_speed")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"MPCConfig.{name} must be positive, got {getattr(self, name)!r}")
        nonneg = ("neutral_blend_rpm", "r_rpm", "r_azimuth", "q_x", "q_y", "q_psi", "q_u", "q_v", "q_r",
                  "dock_q_x", "dock_q_y", "dock_q_psi", "dock_q_u", "dock_q_v", "dock_q_r", "lambda_s",
                  "rails_q_y", "rails_q_psi",
                  "cruise_speed", "extended_distance", "min_extended_distance", "extended_slack", "buffer_wind_gain",
                  "buffer_reached_tolerance", "wind_filter_tau", "loading_min_rpm_below_neutral",
                  "bail_enter_dwell", "bail_exit_dwell", "max_bails", "trailer_entry", "max_crab")
        for name in nonneg:
            if getattr(self, name) < 0:
                raise ValueError(f"MPCConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        stages = self.horizon / self.dt
        if abs(stages - round(stages)) > 1e-6 or round(stages) < 2:
            raise ValueError(f"MPCConfig.horizon / dt must be an integer >= 2 (stages), got "
                             f"{self.horizon!r} / {self.dt!r} = {stages!r}")
        for name in ("max_iter", "bail_enter_dwell", "bail_exit_dwell", "max_bails"):
            if int(getattr(self, name)) != getattr(self, name):
                raise ValueError(f"MPCConfig.{name} must be an integer, got {getattr(self, name)!r}")
        if not self.max_crab < 0.5 * math.pi:
            raise ValueError(f"MPCConfig.max_crab must be below pi/2 rad (90 deg), got {self.max_crab!r}")
        if self.max_iter < 1:
            raise ValueError(f"MPCConfig.max_iter must be >= 1, got {self.max_iter!r}")
        if self.step_budget is not None and not 0 < self.step_budget <= 10.0:
            raise ValueError(f"MPCConfig.step_budget must be in (0, 10] s or None, got {self.step_budget!r}")
        if self.turning_radius is not None and self.turning_radius <= 0:
            raise ValueError(f"MPCConfig.turning_radius must be positive or None, got {self.turning_radius!r}")
        if self.bail_rpm >= 0:
            raise ValueError(f"MPCConfig.bail_rpm must be negative (reverse), got {self.bail_rpm!r}")
        if self.bail_exit_margin < self.bail_enter_margin:
            raise ValueError(f"MPCConfig.bail_exit_margin ({self.bail_exit_margin!r}) must be >= "
                             f"bail_enter_margin ({self.bail_enter_margin!r}): the hysteresis band")
        if not 0 < self.bail_yaw_rate_fraction <= 1:
            raise ValueError(f"MPCConfig.bail_yaw_rate_fraction must be in (0, 1], got "
                             f"{self.bail_yaw_rate_fraction!r}")

    @property
    def stages(self) -> int:
        """Number of shooting intervals N = horizon / dt."""
        return int(round(self.horizon / self.dt))

    def replace(self, **changes: Any) -> "MPCConfig":
        """A validated copy with some fields changed; unknown names raise ``ValueError``."""
        unknown = sorted(set(changes) - {f.name for f in fields(self)})
        if unknown:
            raise ValueError(f"unknown MPCConfig field(s): {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)

    @classmethod
    def describe(cls) -> str:
        """A table of every field with its default and meaning."""
        return "\n".join(f"{f.name:<26} {f.default!r:<10} {f.metadata['doc']}" for f in fields(cls))
