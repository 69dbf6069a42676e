"""The ``info`` of both envs, from the simulator's report (:data:`~atls_gym.layout.REPORT`).

:func:`report_info` builds every entry the report gives, the same way for one boat (the single env:
floats and arrays) and for N (the vector env: arrays over the boats). Each env then adds what it knows
besides the report (the episode's mean wind, the anemometer switch, ``is_success`` and the failure
reason, which Gymnasium's conventions give differently for a single and a vector env).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..layout import REPORT

__all__ = ["report_info"]

_R = REPORT.at
_TRUE_STATE, _ESTIMATED_STATE = REPORT["true_state"], REPORT["estimated_state"]
_WIND = slice(_R.wind_speed, _R.wind_from + 1)
_ESTIMATE_STD = REPORT["estimate_std"]


def report_info(columns: Sequence[Any], rows: np.ndarray) -> dict[str, Any]:
    """The ``info`` entries read from the report, without copying it (the caller passes a copy it owns).

    :param columns: ``columns[k]`` is report column ``k``: ``rows.tolist()`` for one boat (Python floats,
        cheaper than numpy scalars), ``rows.T`` for N boats (an array over the boats per column).
    :param rows: the report row of one boat (shape ``(REPORT.size,)`` or its first N_INFO columns) or of
        N boats ``(N, ...)``; the multi-column entries are its slices on the last axis.
    """
    return {
        "reward": columns[_R.reward],
        "true_state": rows[..., _TRUE_STATE],
        "estimated_state": rows[..., _ESTIMATED_STATE],
        "longitudinal_error": columns[_R.longitudinal_error],
        "lateral_error": columns[_R.lateral_error],
        "heading_error": columns[_R.heading_error],
        "distance": columns[_R.distance],
        "wind": rows[..., _WIND],
        "rpm": columns[_R.rpm],
        "azimuth": columns[_R.azimuth],
        "rpm_limit": columns[_R.rpm_limit],
        "in_loading_zone": columns[_R.in_loading_zone] > 0.5,
        "guide_on_impact": columns[_R.guide_on_impact],
        "estimate_std": rows[..., _ESTIMATE_STD],
        "bow_lateral_std": columns[_R.bow_lateral_std],
    }
