"""Campaign figures (PNG, headless): trajectories like the paper's Fig. 9, controls, wind, success vs wind."""

from __future__ import annotations

import math
import os
from typing import Any, Sequence

import numpy as np

from ..files import save_figure
from ..params import PREMIER_INTRIGUE
from ..trailer import TrailerParams, guide_on_outlines
from .stats import wilson_ci

__all__ = ["plot_campaign", "success_by_wind"]


def _figure(size: tuple[float, float]):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    return Figure(figsize=size, dpi=110)


def _save(fig: Any, path: str) -> None:
    fig.tight_layout()
    save_figure(fig, path)


def _site(ax: Any, trailer: TrailerParams = TrailerParams(), beam: float = PREMIER_INTRIGUE.beam) -> None:
    for outline in guide_on_outlines(beam, trailer):
        ax.fill(outline[:, 0], outline[:, 1], color="black")
    ax.axvline(trailer.shore_x, color="#c8b27d", lw=3)
    ax.plot([-trailer.zone_length, 0, 0, -trailer.zone_length, -trailer.zone_length],
            [-trailer.zone_half_width, -trailer.zone_half_width, trailer.zone_half_width,
             trailer.zone_half_width, -trailer.zone_half_width], "--", color="#e0a800", lw=0.8)
    ax.plot([0], [0], "rx")


def _wind_arrow(ax: Any, x: float, y: float, speed: float, from_deg: float, scale: float) -> None:
    d = math.radians(from_deg)
    ax.annotate("", xy=(x - scale * math.cos(d), y - scale * math.sin(d)), xytext=(x, y),
                arrowprops=dict(arrowstyle="-|>", color="purple", lw=2))
    ax.text(x, y, f"{speed:.1f} m/s", color="purple", fontsize=7, ha="center", va="bottom")


def plot_campaign(rows: list[dict[str, Any]], series_dir: str, out: str, title: str = "",
                  trailer: TrailerParams = TrailerParams()) -> list[str]:
    """Write ``trajectories.png``, ``trajectory_examples.png``, ``controls.png``, ``wind.png`` and
    ``success_vs_wind.png`` into ``out`` (the site drawn with ``trailer``); returns their paths."""
    series = {}
    for r in rows:
        path = os.path.join(series_dir, f"episode_{r['seed']}.npz")
        if os.path.exists(path):
            with np.load(path) as data:
                series[r["seed"]] = {k: data[k] for k in data.files}
    written = []
    if not rows or not series:
        return written
    # all tracks
    fig = _figure((7, 6))
    ax = fig.add_subplot(1, 1, 1)
    _site(ax, trailer)
    for r in rows:
        s = series.get(r["seed"])
        if s is not None and len(s["x"]):
            ax.plot(s["x"], s["y"], lw=0.8, alpha=0.7, color="tab:green" if r["success"] else "tab:red")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m] (trailer frame)")
    ax.set_ylabel("y [m]")
    k = sum(r["success"] for r in rows)
    ax.set_title(f"{title}: {k}/{len(rows)} loaded (green), failures red", fontsize=9)
    written.append(os.path.join(out, "trajectories.png"))
    _save(fig, written[-1])
    # three examples with their mean wind, like the paper's Fig. 9
    picks = rows[:3]
    fig = _figure((12, 4.2))
    for i, r in enumerate(picks):
        s = series.get(r["seed"])
        ax = fig.add_subplot(1, len(picks), i + 1)
        _site(ax, trailer)
        if s is not None and len(s["x"]):
            ax.plot(s["x"], s["y"], color="tab:blue")
            span = max(np.ptp(s["x"]), np.ptp(s["y"]), 20.0)
            _wind_arrow(ax, float(s["x"].min()), float(s["y"].max()) + 0.1 * span, r["wind_mean_speed"],
                        r["wind_mean_from_deg"], 0.15 * span)
        ax.set_aspect("equal", adjustable="datalim")
        outcome = "loaded" if r["success"] else r["failure_reason"]
        ax.set_title(f"seed {r['seed']}: {outcome}", fontsize=9)
        ax.set_xlabel("x [m]")
    written.append(os.path.join(out, "trajectory_examples.png"))
    _save(fig, written[-1])
    # controls and wind of the first episode
    r = rows[0]
    s = series.get(r["seed"])
    if s is not None and len(s["t"]):
        fig = _figure((8, 5))
        a1 = fig.add_subplot(2, 1, 1)
        a1.plot(s["t"], s["rpm"], label="engine RPM")
        a1.plot(s["t"], s["rpm_limit"], "--", color="tab:orange", label="RPM limit (650 in the loading zone)")
        a1.plot(s["t"], -s["rpm_limit"], "--", color="tab:orange")
        a1.axhspan(-PREMIER_INTRIGUE.neutral_rpm, PREMIER_INTRIGUE.neutral_rpm, color="grey", alpha=0.2,
                   label="neutral (< 630 RPM)")
        a1.set_ylabel("RPM")
        a1.legend(fontsize=7)
        a1.set_title(f"controls, seed {r['seed']}", fontsize=9)
        a2 = fig.add_subplot(2, 1, 2)
        a2.plot(s["t"], np.degrees(s["azimuth"]))
        a2.set_ylabel("azimuth [deg]")
        a2.set_xlabel("time [s]")
        written.append(os.path.join(out, "controls.png"))
        _save(fig, written[-1])
        fig = _figure((8, 4))
        a1 = fig.add_subplot(2, 1, 1)
        a1.plot(s["t"], s["wind_speed"])
        a1.set_ylabel("wind speed [m/s]")
        a1.set_title(f"true wind (with gusts), seed {r['seed']}", fontsize=9)
        a2 = fig.add_subplot(2, 1, 2)
        a2.plot(s["t"], np.degrees(np.unwrap(s["wind_from"])))
        a2.set_ylabel("from [deg]")
        a2.set_xlabel("time [s]")
        written.append(os.path.join(out, "wind.png"))
        _save(fig, written[-1])
    # success rate against mean wind speed, binned, with Wilson intervals
    bins = success_by_wind(rows)
    centers = [b[0] for b in bins]
    rates = [b[2] / b[1] for b in bins]
    los = [b[2] / b[1] - b[3] for b in bins]
    his = [b[4] - b[2] / b[1] for b in bins]
    fig = _figure((6, 4))
    ax = fig.add_subplot(1, 1, 1)
    ax.errorbar(centers, rates, yerr=[los, his], fmt="o-", capsize=3)
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("mean wind speed [m/s]")
    ax.set_ylabel("success rate (Wilson 95 %)")
    ax.set_title(title, fontsize=9)
    written.append(os.path.join(out, "success_vs_wind.png"))
    _save(fig, written[-1])
    return written


def success_by_wind(rows: Sequence[dict[str, Any]], width: float = 2.0) -> list[tuple[float, int, int, float, float]]:
    """Episodes binned by mean wind speed [m/s] in bins of ``width`` from 0 (the last holds the largest):
    (bin centre, episodes, successes, Wilson 95 % low, high) for each non-empty bin."""
    speeds = np.array([r["wind_mean_speed"] for r in rows], dtype=float)
    ok = np.array([bool(r["success"]) for r in rows])
    out = []
    for j in range(int(speeds.max() // width) + 1):
        sel = (speeds >= j * width) & (speeds < (j + 1) * width)
        if sel.any():
            n, k = int(sel.sum()), int(ok[sel].sum())
            out.append(((j + 0.5) * width, n, k, *wilson_ci(k, n)))
    return out
