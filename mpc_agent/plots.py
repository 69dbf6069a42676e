"""Trajectory plot and results file of one :func:`~mpc_agent.run_episode` result (for ``make demo``)."""

from __future__ import annotations

import json
import math
import os
from typing import Any

import numpy as np

__all__ = ["plot_episode", "save_results"]


def plot_episode(result: dict[str, Any], path: str | os.PathLike[str], title: str | None = None,
                 bow_offset: float = 4.18, trailer_length: float = 7.0, half_width: float = 1.85) -> None:
    """Write a PNG: the true (and estimated) track in the trailer frame, the trailer, RPM and azimuth.

    ``result`` must come from ``run_episode(..., record=True)``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ts = np.asarray(result["true_states"])
    es = np.asarray(result["estimated_states"])
    acts = np.asarray(result["actions"])
    bail = np.asarray(result["bailing"], bool)
    fig, (ax, axc) = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1.6, 1]})
    ax.plot(ts[:, 0], ts[:, 1], "b-", lw=1.5, label="CG, true")
    ax.plot(es[:, 0], es[:, 1], "c.", ms=1.5, label="CG, estimated")
    if bail.any():
        idx = np.flatnonzero(bail) + 1
        ax.plot(ts[idx, 0], ts[idx, 1], "r.", ms=3, label="bailing")
    ax.plot([-trailer_length, 0, 0, -trailer_length], [half_width, half_width, -half_width, -half_width],
            "k-", lw=2, label="trailer rails")
    # Hull outline at the end.
    x, y, psi = ts[-1, :3]
    c, s = math.cos(psi), math.sin(psi)
    hull = np.array([[bow_offset, 1.55], [bow_offset, -1.55], [-bow_offset, -1.55], [-bow_offset, 1.55],
                     [bow_offset, 1.55]])
    ax.plot(x + c * hull[:, 0] - s * hull[:, 1], y + s * hull[:, 0] + c * hull[:, 1], "b-", lw=1)
    w = np.asarray(result.get("wind", np.zeros((1, 2))))
    if w.size and np.nanmax(w[:, 0]) > 0:
        ws, wf = float(np.mean(w[:, 0])), float(np.arctan2(np.mean(np.sin(w[:, 1])), np.mean(np.cos(w[:, 1]))))
        x0, y0 = ax.get_xlim()[0] + 5, ax.get_ylim()[1] - 5
        ax.annotate("", xy=(x0 - 3 * ws * math.cos(wf) + 15, y0 - 3 * ws * math.sin(wf)),
                    xytext=(x0 + 15, y0), arrowprops=dict(arrowstyle="->", color="purple"))
        ax.text(x0, y0, f"wind {ws:.1f} m/s", color="purple")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (trailer frame, up the ramp)")
    ax.set_ylabel("y [m]")
    outcome = "loaded" if result["success"] else f"failed: {result.get('failure_reason')}"
    ax.set_title(title or f"MPC agent, seed {result.get('seed')}: {outcome}, bails {result['bails']}")
    ax.legend(loc="lower left", fontsize=8)
    ax.grid(alpha=0.3)
    t = np.arange(acts.shape[0]) * 0.1
    axc.plot(t, acts[:, 0] * 2000.0, "k-", lw=1, label="RPM command")
    axc.set_ylabel("RPM")
    axc.set_xlabel("t [s]")
    ax2 = axc.twinx()
    ax2.plot(t, np.degrees(acts[:, 1] * math.radians(35.0)), "g-", lw=1, label="azimuth")
    ax2.set_ylabel("azimuth [deg]", color="g")
    axc.grid(alpha=0.3)
    axc.set_title("controls (normalised action x limits)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def save_results(result: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """Write the scalar results of an episode as JSON (arrays are left out)."""
    out = {k: v for k, v in result.items() if not isinstance(v, np.ndarray)}
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(out, fh, indent=2, default=float)
