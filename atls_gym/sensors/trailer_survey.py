"""The trailer's pose, fixed once at the start from RTK and AHRS (paper III-C, step (i)).

Before an approach the trailer's docking point is surveyed with an RTK GNSS receiver (centimetres) and
its heading with an AHRS (degrees: a magnetometer next to a steel trailer and its truck). Every GNSS/INS
fix of the boat is then expressed in this *surveyed* trailer frame; the camera, which sees the tag on
the trailer itself, measures in the *true* one. The survey error is drawn once per episode and held.

Frames (DESIGN.md section 2): trailer frame with origin at the docking point, x up the ramp, y to the
left, angles counter-clockwise from x. The surveyed frame is the true one displaced by
``(dx, dy)`` [m] and turned by ``dpsi`` [rad]. On the boat the same :func:`pose_in_frame` turns a
local-level (east, north, yaw-from-east) GNSS/INS pose into the trailer frame, with the surveyed
docking point and heading as the frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..backend import atan2, cos, model_function, sin
from ._base import ParamBlock

__all__ = ["SurveyParams", "pose_in_frame", "velocity_in_frame", "draw_survey_error"]


@dataclass(frozen=True)
class SurveyParams(ParamBlock):
    """Errors of the one-off trailer survey (each a 1-sigma, drawn once per episode)."""

    PREFIX = "survey"

    position_sigma: float = 0.02
    """RTK fix of the docking point, per axis [m] (RTK fixed solution: ~2 cm)."""
    heading_sigma: float = math.radians(3.0)
    """AHRS heading of the trailer [rad]. A MEMS AHRS is good to ~1 deg in clean surroundings; on a steel
    trailer hitched to a truck its magnetometer is disturbed (assumed 3 deg). This offset is the main
    heading error of the estimate beyond camera range."""


@model_function
def pose_in_frame(x: Any, y: Any, psi: Any, ox: Any, oy: Any, opsi: Any) -> tuple[Any, Any, Any]:
    """The pose ``(x, y, psi)`` [m, m, rad] of a reference frame expressed in the frame whose origin is at
    ``(ox, oy)`` with heading ``opsi`` in that reference frame; the heading wrapped to (-pi, pi]."""
    c = cos(opsi)
    s = sin(opsi)
    dx = x - ox
    dy = y - oy
    rel = psi - opsi
    return c * dx + s * dy, -s * dx + c * dy, atan2(sin(rel), cos(rel))


@model_function
def velocity_in_frame(vx: Any, vy: Any, opsi: Any) -> tuple[Any, Any]:
    """A velocity ``(vx, vy)`` [m/s] of the reference frame in a frame turned by ``opsi`` [rad]."""
    c = cos(opsi)
    s = sin(opsi)
    return c * vx + s * vy, -s * vx + c * vy


def draw_survey_error(z: np.ndarray, params: SurveyParams) -> tuple[float, float, float]:
    """The survey error ``(dx [m], dy [m], dpsi [rad])`` from three standard normals ``z``."""
    return (float(z[0]) * params.position_sigma, float(z[1]) * params.position_sigma,
            float(z[2]) * params.heading_sigma)
