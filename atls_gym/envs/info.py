"""The ``info`` of both envs, from the simulator's report (:data:`~atls_gym.layout.REPORT`).

:func:`report_info` builds every entry, the same way for one boat (the single env: floats and arrays)
and for N (the vector env: arrays over the boats), from the report and the few things the env knows
besides it (the status in the env's type, ``is_success``, the episode's mean wind, the anemometer
switch). The failure reason each env adds itself: Gymnasium's conventions give it differently for a
single and a vector env.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..layout import REPORT

__all__ = ["report_info"]

_R = REPORT.at
_ONE = (REPORT["true_state"], REPORT["estimated_state"], slice(_R.wind_speed, _R.wind_from + 1), REPORT["estimate_std"])
_MANY = tuple((slice(None), columns) for columns in _ONE)
"""The multi-column entries' indices into one boat's row and into the rows of N boats (precomputed: an
``info`` is built every step, and ``rows[..., s]`` costs more than either)."""
# The one-column entries' columns as plain module ints: a named tuple's attribute costs a property call
# each, a sizeable part of the single env's step.
(_REWARD, _LONGITUDINAL, _LATERAL, _HEADING, _DISTANCE, _RPM, _AZIMUTH, _RPM_LIMIT, _ZONE, _IMPACT,
 _BOW_LATERAL_STD) = (REPORT[name] for name in ("reward", "longitudinal_error", "lateral_error", "heading_error",
                                                "distance", "rpm", "azimuth", "rpm_limit", "in_loading_zone",
                                                "guide_on_impact", "bow_lateral_std"))


def report_info(columns: Sequence[Any], rows: np.ndarray, batched: bool, status: Any, is_success: Any,
                wind_mean: Any, measured_wind: Any, anemometer: Any) -> dict[str, Any]:
    """The ``info`` of one boat or of N (``batched``), from the report and what the env adds; the report
    is not copied (the caller passes a copy it owns).

    :param columns: ``columns[k]`` is report column ``k``: ``rows.tolist()`` for one boat (Python floats,
        cheaper than numpy scalars), ``rows.T`` for N boats (an array over the boats per column).
    :param rows: the report row of one boat (shape ``(REPORT.size,)`` or its first N_INFO columns), or of N
        boats (``batched``, shape ``(N, REPORT.size)``).
    :param status: the :mod:`~atls_gym.trailer` status code(s), as the env wants them (an int, an int array).
    :param is_success: loaded (a bool; for N boats, masked by the boats the step concerns).
    :param wind_mean: the episode's mean wind ``(speed m/s, from rad)`` (N, 2 for N boats).
    :param measured_wind: the anemometer's true-wind estimate (a tuple for one boat, as the single env has
        always given it; (N, 2) for N).
    :param anemometer: whether the anemometer is on (bool, or bool array).

    The keys are those of the env's docstring; ``failure_reason`` is the env's to add (Gymnasium gives it
    differently for a single and a vector env).
    """
    true_state, estimated_state, wind, estimate_std = _MANY if batched else _ONE
    return {
        "status": status,
        "reward": columns[_REWARD],
        "is_success": is_success,
        "true_state": rows[true_state],
        "estimated_state": rows[estimated_state],
        "longitudinal_error": columns[_LONGITUDINAL],
        "lateral_error": columns[_LATERAL],
        "heading_error": columns[_HEADING],
        "distance": columns[_DISTANCE],
        "wind": rows[wind],
        "wind_mean": wind_mean,
        "measured_wind": measured_wind,
        "anemometer": anemometer,
        "rpm": columns[_RPM],
        "azimuth": columns[_AZIMUTH],
        "rpm_limit": columns[_RPM_LIMIT],
        "in_loading_zone": columns[_ZONE] > 0.5,
        "guide_on_impact": columns[_IMPACT],
        "estimate_std": rows[estimate_std],
        "bow_lateral_std": columns[_BOW_LATERAL_STD],
    }
