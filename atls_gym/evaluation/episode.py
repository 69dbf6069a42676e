"""One episode: :func:`play_episode` runs an agent and times its ``predict`` (the one episode loop of
ATLS-Gym: campaigns and :func:`mpc_agent.run_episode` both use it); :func:`run_evaluation_episode`
measures what a campaign reports."""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..localization import ego_frame_errors
from ..record import EpisodeWriter
from ..trailer import docking_errors

__all__ = ["play_episode", "EpisodeRun", "run_evaluation_episode", "CSV_FIELDS", "SERIES_FIELDS"]

CSV_FIELDS = ("seed", "scenario", "agent", "x0", "y0", "psi0_deg", "distance0", "wind_mean_speed",
              "wind_mean_from_deg", "wind_max_speed", "anemometer", "success", "failure_reason",
              "longitudinal_error", "lateral_error", "heading_error_deg", "miss_distance", "min_clearance",
              "duration_s", "bails", "loc_long_err_0_23", "loc_lat_err_0_23", "loc_heading_err_deg_0_23",
              "compute_median_ms", "compute_p99_ms")
"""Columns of ``episodes.csv`` (lengths in m, angles in deg where the name says so, times in s or ms)."""

SERIES_FIELDS = ("t", "x", "y", "psi", "rpm", "azimuth", "rpm_limit", "wind_speed", "wind_from")
"""Per-step series saved for the plots (trailer frame; RPM; rad; m/s)."""


def _min_clearance(states: np.ndarray, params: Any, trailer: Any) -> float | None:
    """Smallest gap [m] between the hull's sides and the guide-ons while any of the hull is between them."""
    half = 0.5 * params.beam + trailer.clearance
    stern = params.bow_offset - params.loa
    gaps = []
    for x, y, psi in states[:, :3]:
        c, s = math.cos(psi), math.sin(psi)
        for lx in (params.bow_offset, stern):
            for ly in (0.5 * params.beam, -0.5 * params.beam):
                px, py = x + c * lx - s * ly, y + s * lx + c * ly
                if -trailer.length <= px <= 0.0:
                    gaps.append(half - abs(py))
    return float(min(gaps)) if gaps else None


def _miss_distance(states: np.ndarray, params: Any, trailer: Any) -> float | None:
    """|lateral offset| [m] of the bow at the trailer's mouth (the line x_bow = -length, trailer frame).

    The paper's anemometer-off run 'missed the trailer by approximately 2 m'; this is that miss. It is taken
    where the bow first reaches the mouth's line or, for a bow that stops short of it (aground on the ramp
    beside the trailer, or against a guide-on's end post), where it came closest to the line (its largest
    x_bow). None when the bow never came within one trailer length of the mouth (e.g. a time-out out on
    the water), where there is no miss to speak of.
    """
    bx, by, _, _ = docking_errors(states[:, 0], states[:, 1], states[:, 2], params)
    if not len(bx):
        return None
    idx = np.flatnonzero(bx >= -trailer.length)
    if idx.size:
        return float(abs(by[idx[0]]))
    k = int(np.argmax(bx))
    return float(abs(by[k])) if bx[k] >= -2.0 * trailer.length else None


def _localization_near(true: np.ndarray, est: np.ndarray, params: Any, radius: float = 23.0) -> tuple:
    """Mean |error| of the estimate within ``radius`` of the docking point (bow distance) as the paper's
    Fig. 7 measures it (:func:`~atls_gym.localization.ego_frame_errors`: the docking point seen from the
    bow, longitudinal and lateral target distance [m], relative heading [deg])."""
    e_lon, e_lat, e_head, dist = ego_frame_errors(est[:, 0], est[:, 1], est[:, 2], true[:, 0], true[:, 1],
                                                  true[:, 2], params)
    near = dist <= radius
    if not near.any():
        return None, None, None
    return (float(np.abs(e_lon[near]).mean()), float(np.abs(e_lat[near]).mean()),
            float(np.degrees(np.abs(e_head[near]).mean())))


def _json_value(value: Any) -> Any:
    """A reset option as JSON keeps it (tuples as lists, numpy scalars as numbers); anything else as text."""
    if isinstance(value, (tuple, list, np.ndarray)):
        return [_json_value(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value if value is None or isinstance(value, (bool, int, float, str)) else str(value)


@dataclass
class EpisodeRun:
    """What :func:`play_episode` saw: steps taken, how the episode ended, the first and last ``info``, and
    per step (trailer frame, SI units) the true and estimated states (T+1, 6), the actions (T, 2,
    normalised, float32 as sent) and the agent's compute time [s] per ``predict`` (T,)."""

    steps: int
    terminated: bool
    truncated: bool
    first_info: dict[str, Any]
    info: dict[str, Any]
    true_states: np.ndarray
    estimated_states: np.ndarray
    actions: np.ndarray
    compute: np.ndarray
    wall_time: float = field(default=0.0)


def play_episode(agent: Any, env: Any, seed: int | None = None, options: dict[str, Any] | None = None, *,
                 max_steps: int | None = None,
                 on_step: Callable[[int, np.ndarray, dict[str, Any], dict[str, Any]], None] | None = None,
                 record: bool = True) -> EpisodeRun:
    """Run one episode of ``agent`` (SB3's ``predict``, deterministic) on ``env`` reset with ``seed`` and
    ``options``, until it terminates, is truncated or has taken ``max_steps`` steps.

    The agent is seeded (``agent.seed(seed)``, if it has one) and reset before the env. ``on_step(k,
    action, before, after)`` is called after step ``k`` (from 0) with the action sent (float32), the
    ``info`` the agent acted on and the step's ``info``. ``record=False`` keeps only the compute times
    (the state arrays are then empty).
    """
    if seed is not None and hasattr(agent, "seed"):
        agent.seed(seed)
    agent.reset()
    obs, info = env.reset(seed=seed, options=options)
    first = info
    true, est, actions, compute = [np.array(info["true_state"])], [np.array(info["estimated_state"])], [], []
    terminated = truncated = False
    steps = 0
    limit = math.inf if max_steps is None else max_steps
    start = time.perf_counter()
    while not (terminated or truncated) and steps < limit:
        t0 = time.perf_counter()
        action, _ = agent.predict(obs, deterministic=True)
        compute.append(time.perf_counter() - t0)
        action = np.asarray(action, dtype=np.float32)
        before = info
        obs, _, terminated, truncated, info = env.step(action)
        if record:
            true.append(np.array(info["true_state"]))
            est.append(np.array(info["estimated_state"]))
            actions.append(action)
        if on_step is not None:
            on_step(steps, action, before, info)
        steps += 1
    if not record:
        true, est = true[:0], est[:0]
    return EpisodeRun(steps=steps, terminated=bool(terminated), truncated=bool(truncated), first_info=first,
                      info=info, true_states=np.array(true).reshape(-1, 6), estimated_states=np.array(est).reshape(-1, 6),
                      actions=np.array(actions, dtype=np.float32).reshape(-1, 2), compute=np.array(compute),
                      wall_time=time.perf_counter() - start)


def run_evaluation_episode(agent: Any, env: Any, seed: int, *, scenario: str, agent_name: str,
                           options: dict[str, Any] | None = None,
                           record_path: str | os.PathLike[str] | None = None) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Run one episode of ``agent`` on ``env`` from ``seed``; return its CSV row and its series.

    With ``record_path`` the actions and state estimates are recorded in the ``atls-episode`` format
    (:mod:`atls_gym.record`) that ``atls replay`` sends to the boat.
    """
    base = env.unwrapped
    params, trailer = base.params, base.trailer
    writer = None
    if record_path is not None:
        writer = EpisodeWriter(record_path, boat=params.name, control_rate_hz=1.0 / base.dt, rpm_max=params.rpm_max,
                               azimuth_max=params.azimuth_max,
                               meta={"env": "TrailerLoading-v0", "seed": seed, "scenario": scenario,
                                     "agent": agent_name, "options": {k: _json_value(v) for k, v in (options or {}).items()}})
    series: list[tuple[float, ...]] = []

    def on_step(k: int, action: np.ndarray, before: dict[str, Any], info: dict[str, Any]) -> None:
        if writer is not None:
            writer.step(k * base.dt, np.clip(action, -1.0, 1.0), np.array(before["estimated_state"]))
        series.append(((k + 1) * base.dt, *info["true_state"][:3], info["rpm"], info["azimuth"], info["rpm_limit"],
                       *info["wind"]))

    try:
        run = play_episode(agent, env, seed, options, on_step=on_step)
        info, steps, truncated = run.info, run.steps, run.truncated
        outcome = {"is_success": bool(info["is_success"]),
                   "failure_reason": info.get("failure_reason", "timeout" if truncated else None)}
        if writer is not None:
            writer.set_outcome(outcome)
            writer.close()
    except BaseException:
        if writer is not None:
            writer.discard()
        raise
    start_state = run.true_states[0]
    true_arr = run.true_states
    ser = np.array(series, dtype=np.float64).reshape(-1, len(SERIES_FIELDS))
    loc = _localization_near(true_arr, run.estimated_states, params)
    compute_ms = run.compute * 1e3
    stats = getattr(agent, "stats", None)
    row = {
        "seed": seed, "scenario": scenario, "agent": agent_name,
        "x0": start_state[0], "y0": start_state[1], "psi0_deg": math.degrees(start_state[2]),
        "distance0": float(np.hypot(start_state[0], start_state[1])),
        "wind_mean_speed": float(info["wind_mean"][0]), "wind_mean_from_deg": math.degrees(float(info["wind_mean"][1])),
        "wind_max_speed": float(ser[:, 7].max()) if len(ser) else float(info["wind"][0]),
        "anemometer": bool(info["anemometer"]),
        "success": outcome["is_success"], "failure_reason": outcome["failure_reason"] or "",
        "longitudinal_error": float(info["longitudinal_error"]), "lateral_error": float(info["lateral_error"]),
        "heading_error_deg": math.degrees(float(info["heading_error"])),
        "miss_distance": _miss_distance(true_arr, params, trailer),
        "min_clearance": _min_clearance(true_arr, params, trailer),
        "duration_s": steps * base.dt,
        "bails": int(stats["bails"]) if isinstance(stats, dict) and "bails" in stats else 0,
        "loc_long_err_0_23": loc[0], "loc_lat_err_0_23": loc[1], "loc_heading_err_deg_0_23": loc[2],
        "compute_median_ms": float(np.median(compute_ms)), "compute_p99_ms": float(np.percentile(compute_ms, 99)),
    }
    return row, {name: ser[:, i].astype(np.float32) for i, name in enumerate(SERIES_FIELDS)}
