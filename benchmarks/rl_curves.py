"""Learning curves of ``atls train`` runs: success rate against env steps and against training wall time.

    python benchmarks/rl_curves.py --runs runs/ppo_calm_s0 runs/ppo_calm_s1 runs/ppo_calm_s2 \\
        --label "PPO calm truth" --out docs/rl_curves_calm.png

Each run's ``eval/curve.csv`` (written by ``atls train`` after every evaluation: timesteps, training wall
time, deterministic success rate on the evaluation episodes) gives one curve per seed. Across the seeds,
at every evaluation point, the curve shows the interquartile mean and its 95 % stratified bootstrap
interval (:func:`atls_gym.evaluation.stats.iqm_bootstrap_ci`). Against wall time the seeds are sampled on
a common grid, each at its latest evaluation so far (the success a run had reached by then). Several
``--runs ... --label ...`` groups may be given, one curve each.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from atls_gym.evaluation.stats import iqm_bootstrap_ci  # noqa: E402


def read_curve(run: str | Path) -> np.ndarray:
    """(timesteps, wall_time_s, success_rate) rows of ``run/eval/curve.csv``."""
    path = Path(run) / "eval" / "curve.csv"
    with open(path, newline="", encoding="utf-8") as fh:
        rows = [(float(r["timesteps"]), float(r["wall_time_s"]), float(r["success_rate"])) for r in csv.DictReader(fh)]
    if not rows:
        raise ValueError(f"{path} has no evaluations")
    return np.array(rows)


def aggregate(curves: list[np.ndarray], axis: int, grid: np.ndarray | None = None,
              reps: int = 2000) -> np.ndarray:
    """(x, IQM, lo, hi) rows across the seeds' ``curves`` against column ``axis`` (0 steps, 1 wall time).

    Against steps (every run evaluated at the same timesteps) the points are the common timesteps; else
    each run is sampled on ``grid`` at its latest evaluation at or before the point (points before a run's
    first evaluation are skipped)."""
    if grid is None:
        common = sorted(set.intersection(*(set(c[:, axis]) for c in curves)))
        grid = np.array(common)
    out = []
    for x in grid:
        values = []
        for c in curves:
            done = np.flatnonzero(c[:, axis] <= x + 1e-9)
            if done.size == 0:
                break
            values.append(c[done[-1], 2])
        else:
            out.append((x, *iqm_bootstrap_ci(np.array(values), reps=reps)))
    return np.array(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="+", action="append", required=True, help="run directories (one group)")
    parser.add_argument("--label", action="append", default=None, help="label of each --runs group")
    parser.add_argument("--out", required=True, help="PNG to write")
    args = parser.parse_args(argv)
    labels = args.label or [f"group {i + 1}" for i in range(len(args.runs))]
    if len(labels) != len(args.runs):
        parser.error("give one --label per --runs group")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for runs, label in zip(args.runs, labels):
        curves = [read_curve(r) for r in runs]
        by_steps = aggregate(curves, 0)
        wall_end = max(c[-1, 1] for c in curves)
        by_wall = aggregate(curves, 1, grid=np.linspace(0.0, wall_end, 200))
        for ax, agg, scale in ((axes[0], by_steps, 1e6), (axes[1], by_wall, 60.0)):
            line, = ax.plot(agg[:, 0] / scale, agg[:, 1], label=f"{label} (IQM of {len(runs)} seeds)")
            ax.fill_between(agg[:, 0] / scale, agg[:, 2], agg[:, 3], color=line.get_color(), alpha=0.25, lw=0)
        last = by_steps[-1]
        print(f"{label}: at {last[0]:.0f} steps IQM success {last[1]:.1%} (95 % CI {last[2]:.1%}-{last[3]:.1%}), "
              f"seeds' wall time {', '.join(f'{c[-1, 1] / 60:.1f}' for c in curves)} min")
    axes[0].set_xlabel("env steps (millions)")
    axes[1].set_xlabel("training wall time (min)")
    axes[0].set_ylabel("deterministic success rate (evaluation episodes)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.set_ylim(-0.02, 1.02)
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle("TrailerLoading-v0: IQM across seeds, 95 % stratified bootstrap CI")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
