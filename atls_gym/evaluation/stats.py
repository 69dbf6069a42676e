"""Statistics for reporting: Wilson intervals for success rates, the interquartile mean across seeds."""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np
from scipy import stats

__all__ = ["wilson_ci", "iqm", "metric_stats"]


def wilson_ci(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval ``(lo, hi)`` for ``successes`` out of ``trials`` (scipy's binomtest)."""
    if not (isinstance(trials, (int, np.integer)) and trials > 0):
        raise ValueError(f"trials must be a positive integer, got {trials!r}")
    if not (isinstance(successes, (int, np.integer)) and 0 <= successes <= trials):
        raise ValueError(f"successes must be an integer in [0, {trials}], got {successes!r}")
    ci = stats.binomtest(int(successes), int(trials)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def iqm(values: Iterable[float]) -> float:
    """Interquartile mean: the mean of the middle 50 % (scipy's trim_mean with 25 % cut each side)."""
    arr = np.asarray(list(values), dtype=float)
    if arr.size == 0:
        raise ValueError("iqm of no values")
    return float(stats.trim_mean(arr, 0.25))


def metric_stats(values: Iterable[float | None]) -> dict[str, float | int | None]:
    """count, mean, median, std, p05, p95, min, max of the finite values (None/NaN skipped)."""
    arr = np.array([v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))], float)
    if arr.size == 0:
        return {"count": 0, "mean": None, "median": None, "std": None, "p05": None, "p95": None, "min": None,
                "max": None}
    return {"count": int(arr.size), "mean": float(arr.mean()), "median": float(np.median(arr)),
            "std": float(arr.std()), "p05": float(np.percentile(arr, 5)), "p95": float(np.percentile(arr, 95)),
            "min": float(arr.min()), "max": float(arr.max())}
