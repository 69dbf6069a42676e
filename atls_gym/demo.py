"""``atls demo``: one episode of an agent on a scenario, with its picture, trajectory plot and results.

This is what ``make demo`` runs. Outputs in ``--out``: ``episode.png`` (the env's top-down rendering of
the last frame), ``trajectory.png`` (track, controls and wind over time) and ``results.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from . import ENV_ID

__all__ = ["EpisodeLog", "run_episode", "plot_episode", "register"]

Policy = Callable[[np.ndarray], np.ndarray]


@dataclass
class EpisodeLog:
    """Time series of one episode (trailer frame, SI units; RPM for the engines)."""

    t: list[float] = field(default_factory=list)
    true_state: list[list[float]] = field(default_factory=list)
    estimated_state: list[list[float]] = field(default_factory=list)
    action: list[list[float]] = field(default_factory=list)
    rpm: list[float] = field(default_factory=list)
    azimuth: list[float] = field(default_factory=list)
    rpm_limit: list[float] = field(default_factory=list)
    wind: list[list[float]] = field(default_factory=list)
    compute_s: list[float] = field(default_factory=list)
    result: dict[str, Any] = field(default_factory=dict)


def run_episode(env: gym.Env, policy: Policy, seed: int, options: dict[str, Any] | None = None) -> EpisodeLog:
    """Run ``policy`` (observation -> action) for one episode of ``env`` from ``seed``; log everything."""
    obs, info = env.reset(seed=seed, options=options)
    log = EpisodeLog()
    dt = env.unwrapped.dt
    total, steps = 0.0, 0
    terminated = truncated = False
    while not (terminated or truncated):
        start = time.perf_counter()
        action = np.asarray(policy(obs), dtype=np.float32)
        log.compute_s.append(time.perf_counter() - start)
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        total += float(reward)
        log.t.append(steps * dt)
        log.true_state.append([float(v) for v in info["true_state"]])
        log.estimated_state.append([float(v) for v in info["estimated_state"]])
        log.action.append([float(v) for v in action])
        log.rpm.append(float(info["rpm"]))
        log.azimuth.append(float(info["azimuth"]))
        log.rpm_limit.append(float(info["rpm_limit"]))
        log.wind.append([float(v) for v in info["wind"]])
    compute = np.array(log.compute_s)
    log.result = {
        "seed": seed,
        "success": bool(info["is_success"]),
        "failure_reason": info.get("failure_reason", "timeout" if truncated else None),
        "duration_s": steps * dt,
        "return": total,
        "longitudinal_error_m": float(info["longitudinal_error"]),
        "lateral_error_m": float(info["lateral_error"]),
        "heading_error_deg": math.degrees(float(info["heading_error"])),
        "wind_mean": {"speed_m_s": float(info["wind_mean"][0]), "from_deg": math.degrees(float(info["wind_mean"][1]))},
        "anemometer": bool(info["anemometer"]),
        "compute_per_step_ms": {"median": float(np.median(compute) * 1e3), "p99": float(np.percentile(compute, 99) * 1e3)},
    }
    return log


def plot_episode(log: EpisodeLog, env: gym.Env, path: str, title: str = "") -> None:
    """Track with trailer and wind, controls (RPM with its limit, azimuth) and wind over time."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    from .render import hull_outline

    base = env.unwrapped
    p, trl = base.params, base.trailer
    s = np.array(log.true_state)
    e = np.array(log.estimated_state)
    t = np.array(log.t)
    fig = Figure(figsize=(11, 7), dpi=110)
    ax = fig.add_subplot(1, 2, 1)
    half = 0.5 * p.beam + trl.clearance
    for y0 in (half, -half - trl.rail_width):
        ax.fill_between([-trl.length, 0], y0, y0 + trl.rail_width, color="black")
    ax.axvline(trl.shore_x, color="#c8b27d", lw=3, label="shore")
    ax.plot([-trl.zone_length, 0, 0, -trl.zone_length, -trl.zone_length],
            [-trl.zone_half_width, -trl.zone_half_width, trl.zone_half_width, trl.zone_half_width,
             -trl.zone_half_width], "--", color="#e0a800", lw=1, label="loading zone (650 RPM)")
    ax.plot(e[:, 0], e[:, 1], color="tab:orange", lw=0.8, alpha=0.7, label="estimate")
    ax.plot(s[:, 0], s[:, 1], color="tab:blue", lw=1.5, label="true track (CG)")
    for k in np.linspace(0, len(s) - 1, 8).astype(int):
        hull = hull_outline(s[k, 0], s[k, 1], s[k, 2], p)
        ax.fill(hull[:, 0], hull[:, 1], fc="none", ec="tab:blue", lw=0.6)
    wind = log.result["wind_mean"]
    if wind["speed_m_s"] > 0:
        span = max(np.ptp(s[:, 0]), np.ptp(s[:, 1]), 20.0)
        ox, oy = s[:, 0].min(), s[:, 1].max() + 0.1 * span
        d = math.radians(wind["from_deg"])
        ax.annotate(f"mean wind {wind['speed_m_s']:.1f} m/s", xy=(ox - 0.15 * span * math.cos(d),
                    oy - 0.15 * span * math.sin(d)), xytext=(ox, oy), color="purple",
                    arrowprops=dict(arrowstyle="-|>", color="purple", lw=2))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m] (trailer frame)")
    ax.set_ylabel("y [m]")
    ax.legend(loc="lower left", fontsize=7)
    ax.set_title(title or "trajectory", fontsize=9)
    a1 = fig.add_subplot(3, 2, 2)
    a1.plot(t, log.rpm, label="engine RPM")
    a1.plot(t, log.rpm_limit, "--", label="RPM limit")
    a1.plot(t, -np.array(log.rpm_limit), "--", color="tab:orange")
    a1.axhspan(-p.neutral_rpm, p.neutral_rpm, color="grey", alpha=0.2, label="neutral")
    a1.set_ylabel("RPM")
    a1.legend(fontsize=7)
    a2 = fig.add_subplot(3, 2, 4)
    a2.plot(t, np.degrees(log.azimuth))
    a2.set_ylabel("azimuth [deg]")
    a3 = fig.add_subplot(3, 2, 6)
    w = np.array(log.wind)
    a3.plot(t, w[:, 0], label="speed [m/s]")
    a3b = a3.twinx()
    a3b.plot(t, np.degrees(w[:, 1]), color="tab:purple", lw=0.8)
    a3b.set_ylabel("from [deg]", color="tab:purple")
    a3.set_ylabel("wind [m/s]")
    a3.set_xlabel("time [s]")
    fig.tight_layout()
    tmp = f"{path}.tmp-{os.getpid()}.png"
    fig.savefig(tmp)
    os.replace(tmp, path)


def _make_policy(name: str, env: gym.Env, seed: int) -> tuple[Policy, Any]:
    if name == "random":
        space = env.action_space
        space.seed(seed)
        return (lambda obs: space.sample()), None
    if name == "mpc":
        from mpc_agent import MPCAgent

        agent = MPCAgent(env)
        agent.reset()
        return (lambda obs: agent.predict(obs, deterministic=True)[0]), agent
    raise ValueError(f"unknown agent {name!r}; choose 'mpc' or 'random'")


def _write_json(path: str, data: dict[str, Any]) -> None:
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=2)
        fh.write("\n")
    os.replace(tmp, path)


def main(args: argparse.Namespace) -> int:
    os.makedirs(args.out, exist_ok=True)
    env = gym.make(ENV_ID, scenario=args.scenario, render_mode="rgb_array")
    policy, _ = _make_policy(args.agent, env, args.seed)
    log = run_episode(env, policy, args.seed)
    frame = env.render()
    from matplotlib.image import imsave

    tmp = os.path.join(args.out, f".episode.tmp-{os.getpid()}.png")
    imsave(tmp, frame)
    os.replace(tmp, os.path.join(args.out, "episode.png"))
    r = log.result
    outcome = "loaded" if r["success"] else f"not loaded ({r['failure_reason']})"
    plot_episode(log, env, os.path.join(args.out, "trajectory.png"),
                 title=f"{args.agent} agent, scenario {args.scenario!r}, seed {args.seed}: {outcome}")
    _write_json(os.path.join(args.out, "results.json"), {"agent": args.agent, "scenario": args.scenario, **r})
    _write_json(os.path.join(args.out, "episode_log.json"), asdict(log))
    print(f"{args.agent} agent on {args.scenario!r} (seed {args.seed}): {outcome} after {r['duration_s']:.1f} s; "
          f"final errors: longitudinal {r['longitudinal_error_m']:.2f} m, lateral {r['lateral_error_m']:.2f} m, "
          f"heading {r['heading_error_deg']:.1f} deg")
    print(f"wrote {args.out}/episode.png, trajectory.png, results.json, episode_log.json")
    env.close()
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("demo", help="run one episode and write its picture, plot and results")
    p.add_argument("--agent", default="random", help="mpc or random (default: random)")
    p.add_argument("--scenario", default="paper", help="paper, calm or strong (default: paper)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="results/demo", help="output directory (default: results/demo)")
    p.set_defaults(func=main)
