"""Statistics for reporting: Wilson intervals for success rates, the interquartile mean across seeds and
its stratified bootstrap interval (Agarwal et al. 2021, "Deep RL at the Edge of the Statistical
Precipice": the computation of the ``rliable`` package, whose dependency ``arch`` does not import with
pandas 3)."""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np
from scipy import stats

__all__ = ["wilson_ci", "success_floor", "iqm", "iqm_bootstrap_ci", "metric_stats"]


def wilson_ci(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval ``(lo, hi)`` for ``successes`` out of ``trials`` (scipy's binomtest)."""
    if not (isinstance(trials, (int, np.integer)) and trials > 0):
        raise ValueError(f"trials must be a positive integer, got {trials!r}")
    if not (isinstance(successes, (int, np.integer)) and 0 <= successes <= trials):
        raise ValueError(f"successes must be an integer in [0, {trials}], got {successes!r}")
    ci = stats.binomtest(int(successes), int(trials)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def success_floor(successes: int, trials: int, episodes: int, alpha: float = 0.01) -> int:
    """The fewest successes a regression check of ``episodes`` episodes should see, given a measured
    ``successes``/``trials``: the binomial ``alpha`` quantile at the lower end of that figure's Wilson 95 %
    interval. An agent at least as good as the interval's lower end falls below it with probability under
    ``alpha``; one that broke (loads much less) falls below it.
    """
    if not (isinstance(episodes, (int, np.integer)) and episodes > 0):
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha!r}")
    lo, _ = wilson_ci(successes, trials)
    return int(stats.binom.ppf(alpha, int(episodes), lo))


def iqm(values: Iterable[float]) -> float:
    """Interquartile mean: the mean of the middle 50 % (scipy's trim_mean with 25 % cut each side)."""
    arr = np.asarray(list(values), dtype=float)
    if arr.size == 0:
        raise ValueError("iqm of no values")
    return float(stats.trim_mean(arr, 0.25))


def iqm_bootstrap_ci(scores: np.ndarray | Iterable[Iterable[float]], reps: int = 2000, confidence: float = 0.95,
                     seed: int = 0) -> tuple[float, float, float]:
    """(IQM, lo, hi) of ``scores`` (runs x tasks, e.g. seeds x evaluation points) with a stratified
    bootstrap percentile interval, as ``rliable.library.get_interval_estimates`` with
    ``metrics.aggregate_iqm``: each replicate draws, task by task, as many runs with replacement as there are
    and takes the IQM of all the scores drawn.

    :param scores: a 2-D array, one row per run (seed), one column per task; a 1-D array is one task
    :param reps: bootstrap replicates
    :param confidence: of the interval, in (0, 1)
    :param seed: of the resampling
    """
    arr = np.asarray(scores, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.size == 0 or not np.all(np.isfinite(arr)):
        raise ValueError(f"scores must be a non-empty, finite runs x tasks array, got shape {arr.shape}")
    if isinstance(reps, bool) or not isinstance(reps, (int, np.integer)) or reps < 1:
        raise ValueError(f"reps must be a positive integer, got {reps!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    runs, tasks = arr.shape
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, runs, size=(reps, runs, tasks))          # per task (stratum), runs drawn anew
    resampled = arr[picks, np.arange(tasks)[None, None, :]].reshape(reps, -1)
    estimates = stats.trim_mean(resampled, 0.25, axis=1)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.percentile(estimates, [100 * alpha, 100 * (1 - alpha)])
    return iqm(arr.ravel()), float(lo), float(hi)


def metric_stats(values: Iterable[float | None]) -> dict[str, float | int | None]:
    """count, mean, median, std, p05, p95, min, max of the finite values (None/NaN skipped)."""
    arr = np.array([v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))], float)
    if arr.size == 0:
        return {"count": 0, "mean": None, "median": None, "std": None, "p05": None, "p95": None, "min": None,
                "max": None}
    return {"count": int(arr.size), "mean": float(arr.mean()), "median": float(np.median(arr)),
            "std": float(arr.std()), "p05": float(np.percentile(arr, 5)), "p95": float(np.percentile(arr, 95)),
            "min": float(arr.min()), "max": float(arr.max())}
