"""The floating reference point, "buffer point" (paper, section V-B), and the loading-phase switch (V-C).

Rules (trailer frame: origin at the docking point of the bow, x up the ramp, y left):

* The buffer point is a look-ahead point ``lookahead`` metres (the paper's N) further along the reference
  path than the boat's own progress, held static over one planning horizon.
* It is shifted **against** the wind, toward where the wind comes from, by ``gain x measured wind speed``
  metres, so the planner aims upwind and the wind carries the boat back onto the path.
* Its projected distance from the trailer (distance behind the docking point along the docking heading,
  counted for the bow, like the boat's) is never below ``threshold`` (50 m in the paper): it stops at the
  point of the path where the final approach crosses that distance, and an upwind shift is cut back to it.
  (Exception, an assumption: when the reference path only straightens out inside the threshold - a boat
  starting close or far to the side - the point follows the path to the start of the straight run.)
* Once that clamped point is reached, the docking point itself is the reference (loading phase) and the
  planner's RPM bound drops (to 650 RPM), see :class:`BufferPoint.loading`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .reference import ReferencePath

__all__ = ["BufferPoint", "buffer_point", "clamp_arclength", "projected_distance"]


def projected_distance(x: float, y: float, psi_d: float = 0.0) -> float:
    """Distance [m] of the point (x, y) behind the docking point, along the docking heading ``psi_d``."""
    return -(x * math.cos(psi_d) + y * math.sin(psi_d))


@dataclass(frozen=True)
class BufferPoint:
    """The reference of one planning horizon.

    :ivar pose: ``(x, y, heading)`` of the reference for the CG [m, m, rad], heading continuous.
    :ivar loading: True when the docking point is the reference (buffer point reached, RPM limited).
    :ivar s_target: arc length [m] on the path of the unshifted point (the docking end in loading).
    :ivar shift: ``(dx, dy)`` [m] of the upwind shift applied.
    """

    pose: tuple[float, float, float]
    loading: bool
    s_target: float
    shift: tuple[float, float]


def clamp_arclength(path: ReferencePath, threshold: float, bow_offset: float, psi_d: float = 0.0,
                    step: float = 0.25) -> float:
    """Arc length [m] where the buffer point stops: where the path's final approach crosses ``threshold``
    projected distance (for the bow), but not before the start of the straight run.

    The reference is for the CG; the bow is ``bow_offset`` ahead of it along the path heading.
    """
    n = max(2, int(math.ceil(path.length / step)) + 1)
    s = np.linspace(0.0, path.length, n)
    pts = path.sample(s)
    bow_x = pts[:, 0] + bow_offset * np.cos(pts[:, 2])
    bow_y = pts[:, 1] + bow_offset * np.sin(pts[:, 2])
    d = -(bow_x * math.cos(psi_d) + bow_y * math.sin(psi_d))
    outside = np.nonzero(d > threshold)[0]
    straight_start = float(path.dubins.length)
    if outside.size == 0:
        s_cross = 0.0
    else:
        i = int(outside[-1])
        if i + 1 >= n:
            return float(path.length)
        # Linear interpolation of the last crossing between samples i (outside) and i+1 (inside).
        frac = (d[i] - threshold) / max(d[i] - d[i + 1], 1e-12)
        s_cross = float(s[i] + frac * (s[i + 1] - s[i]))
    # The paper's case: the threshold lies on the straight run, the boat is lined up when it gets there.
    # A boat that starts close (the path straightens only inside the threshold) would otherwise switch to
    # the docking point in mid-turn; it follows the path to the extended point first (an assumption: the
    # paper's trials started far out).
    return max(s_cross, straight_start)


def buffer_point(path: ReferencePath, s_boat: float, *, lookahead: float, threshold: float,
                 bow_offset: float, wind_speed: float, wind_from: float, gain: float,
                 reached_tolerance: float = 3.0, s_clamp: float | None = None, psi_d: float = 0.0,
                 force_loading: bool = False) -> BufferPoint:
    """The buffer point for a boat whose progress along ``path`` is ``s_boat`` [m].

    :param lookahead: N, metres ahead along the path.
    :param threshold: minimum projected distance [m] of the buffer point from the trailer (bow).
    :param wind_speed: measured true wind speed [m/s] (0 with the anemometer off: no shift).
    :param wind_from: direction the wind comes from [rad, trailer frame].
    :param gain: upwind shift per m/s of wind [m/(m/s)].
    :param reached_tolerance: the clamped point counts as reached this many metres [m] before it.
    :param s_clamp: precomputed :func:`clamp_arclength` (computed here if None).
    :param force_loading: the boat is already in the loading zone (the docking point is the reference).
    """
    if lookahead <= 0 or threshold <= 0 or gain < 0 or wind_speed < 0:
        raise ValueError(f"buffer_point: need lookahead > 0, threshold > 0, gain >= 0, wind_speed >= 0; got "
                         f"{lookahead!r}, {threshold!r}, {gain!r}, {wind_speed!r}")
    if s_clamp is None:
        s_clamp = clamp_arclength(path, threshold, bow_offset, psi_d)
    if force_loading or s_boat >= s_clamp - reached_tolerance:
        dock = path.dock
        return BufferPoint(pose=(dock[0], dock[1], dock[2]), loading=True, s_target=path.length,
                           shift=(0.0, 0.0))
    s_target = min(s_boat + lookahead, s_clamp)
    x, y, heading = (float(v) for v in path.sample(s_target))
    dx = gain * wind_speed * math.cos(wind_from)
    dy = gain * wind_speed * math.sin(wind_from)
    bx, by = x + dx, y + dy
    # The shift must not bring the point inside the threshold: cut it back along the docking heading
    # (never further back than where the unshifted point lies).
    floor = min(threshold, projected_distance(x + bow_offset * math.cos(heading),
                                              y + bow_offset * math.sin(heading), psi_d))
    bow_d = projected_distance(bx + bow_offset * math.cos(heading), by + bow_offset * math.sin(heading), psi_d)
    if bow_d < floor:
        back = floor - bow_d
        bx -= back * math.cos(psi_d)
        by -= back * math.sin(psi_d)
    return BufferPoint(pose=(bx, by, heading), loading=False, s_target=float(s_target),
                       shift=(bx - x, by - y))
