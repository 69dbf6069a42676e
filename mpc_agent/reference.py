"""Reference path (paper, sections II-D and V-A): a Dubins path to the extended docking point, then straight in.

Written here rather than taken from PyPI: the ``dubins`` package no longer builds on Python 3.11.

All six Dubins words (LSL, RSR, LSR, RSL, RLR, LRL; Dubins 1957, closed forms after Shkel & Lumelsky 2001)
are computed; the shortest feasible one is the path. ``L`` turns counter-clockwise (to port), ``R``
clockwise, ``S`` is straight; every arc has the same radius, the boat's turning radius (from its turning
capability, see :func:`mpc_agent.agent.turning_radius`).

Frames: trailer frame (origin at the docking point of the bow, x along the docking heading up the ramp,
y to the left, headings counter-clockwise from x, radians). Headings returned along a path are
continuous (not wrapped), starting from the start heading as given, so a planner can use them directly
against an unwrapped heading estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["WORDS", "DubinsPath", "dubins_word", "dubins_shortest", "ReferencePath", "reference_path"]

WORDS = ("LSL", "RSR", "LSR", "RSL", "RLR", "LRL")
_TWO_PI = 2.0 * math.pi


def _mod2pi(a: float) -> float:
    r = math.fmod(a, _TWO_PI)
    if r < 0:
        r += _TWO_PI
    # Round-off just below 2 pi would turn a zero-length arc into a full circle.
    return 0.0 if abs(r - _TWO_PI) < 1e-10 else r


def _word_params(word: str, a: float, b: float, d: float) -> list[tuple[float, float, float]]:
    """Normalised segment lengths (t, p, q) of ``word`` (radius 1), all solutions; [] if none.

    ``a, b`` are the start/goal headings relative to the line from start to goal, ``d`` the distance
    over the radius. For CSC words t and q are angles, p the straight length; for CCC all are angles.
    """
    sa, sb, ca, cb = math.sin(a), math.sin(b), math.cos(a), math.cos(b)
    cab = math.cos(a - b)
    out: list[tuple[float, float, float]] = []
    if word == "LSL":
        p2 = 2.0 + d * d - 2.0 * cab + 2.0 * d * (sa - sb)
        if p2 >= 0:
            th = math.atan2(cb - ca, d + sa - sb)
            out.append((_mod2pi(th - a), math.sqrt(p2), _mod2pi(b - th)))
    elif word == "RSR":
        p2 = 2.0 + d * d - 2.0 * cab + 2.0 * d * (sb - sa)
        if p2 >= 0:
            th = math.atan2(ca - cb, d - sa + sb)
            out.append((_mod2pi(a - th), math.sqrt(p2), _mod2pi(th - b)))
    elif word == "LSR":
        p2 = -2.0 + d * d + 2.0 * cab + 2.0 * d * (sa + sb)
        if p2 >= 0:
            p = math.sqrt(p2)
            th = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
            out.append((_mod2pi(th - a), p, _mod2pi(th - b)))
    elif word == "RSL":
        p2 = -2.0 + d * d + 2.0 * cab - 2.0 * d * (sa + sb)
        if p2 >= 0:
            p = math.sqrt(p2)
            th = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
            out.append((_mod2pi(a - th), p, _mod2pi(b - th)))
    elif word == "RLR":
        c = (6.0 - d * d + 2.0 * cab + 2.0 * d * (sa - sb)) / 8.0
        if abs(c) <= 1.0:
            phi = math.atan2(ca - cb, d - sa + sb)
            # Both middle-arc solutions: the classical formula keeps p > pi; the other can be the shorter RLR.
            for p in (_mod2pi(_TWO_PI - math.acos(c)), _mod2pi(math.acos(c))):
                t = _mod2pi(a - phi + 0.5 * p)
                out.append((t, p, _mod2pi(a - b - t + p)))
    elif word == "LRL":
        c = (6.0 - d * d + 2.0 * cab + 2.0 * d * (sb - sa)) / 8.0
        if abs(c) <= 1.0:
            phi = math.atan2(ca - cb, d + sa - sb)
            for p in (_mod2pi(_TWO_PI - math.acos(c)), _mod2pi(math.acos(c))):
                t = _mod2pi(-a - phi + 0.5 * p)
                out.append((t, p, _mod2pi(b - a - t + p)))
    else:
        raise ValueError(f"unknown Dubins word {word!r}; expected one of {WORDS}")
    return out


@dataclass(frozen=True)
class DubinsPath:
    """A Dubins path: start pose, radius [m], word and the three segment lengths [m] (arc lengths)."""

    start: tuple[float, float, float]
    radius: float
    word: str
    segments: tuple[float, float, float]

    @property
    def length(self) -> float:
        """Total length [m]."""
        return float(sum(self.segments))

    def curvatures(self) -> tuple[float, float, float]:
        """Signed curvature [1/m] of each segment (+ = left/CCW)."""
        k = 1.0 / self.radius
        return tuple({"L": k, "R": -k, "S": 0.0}[c] for c in self.word)  # type: ignore[return-value]

    def sample(self, s: float | Sequence[float] | np.ndarray) -> np.ndarray:
        """Poses ``(x, y, heading)`` at arc lengths ``s`` [m] (clipped to [0, length]); shape (..., 3).

        Headings are continuous: start heading plus the turning accumulated so far.
        """
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        x, y, th = (np.full(s.shape, v, dtype=float) for v in self.start)
        remaining = s.copy()
        for seg, kappa in zip(self.segments, self.curvatures()):
            ds = np.minimum(remaining, seg)
            x, y, th = _advance(x, y, th, ds, kappa)
            remaining = remaining - ds
        return np.stack([x, y, th], axis=-1)

    @property
    def end(self) -> np.ndarray:
        """Pose at the end of the path (heading continuous, not wrapped)."""
        return self.sample(self.length)


def _advance(x: np.ndarray, y: np.ndarray, th: np.ndarray, ds: np.ndarray, kappa: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if kappa == 0.0:
        return x + ds * np.cos(th), y + ds * np.sin(th), th
    dth = kappa * ds
    r = 1.0 / kappa
    return x + r * (np.sin(th + dth) - np.sin(th)), y - r * (np.cos(th + dth) - np.cos(th)), th + dth


def _check(start: Sequence[float], goal: Sequence[float], radius: float) -> None:
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"Dubins radius must be a positive number of metres, got {radius!r}")
    for name, pose in (("start", start), ("goal", goal)):
        if len(pose) != 3 or not all(math.isfinite(float(v)) for v in pose):
            raise ValueError(f"Dubins {name} must be a finite (x, y, heading), got {pose!r}")


def dubins_word(start: Sequence[float], goal: Sequence[float], radius: float, word: str) -> DubinsPath | None:
    """The shortest path of one ``word`` from ``start`` to ``goal`` poses ``(x, y, heading)``; None if none."""
    _check(start, goal, radius)
    dx, dy = float(goal[0]) - float(start[0]), float(goal[1]) - float(start[1])
    d = math.hypot(dx, dy) / radius
    theta = math.atan2(dy, dx) if d > 1e-12 else 0.0
    a = _mod2pi(float(start[2]) - theta)
    b = _mod2pi(float(goal[2]) - theta)
    best: DubinsPath | None = None
    for t, p, q in _word_params(word, a, b, d):
        path = DubinsPath(start=(float(start[0]), float(start[1]), float(start[2])), radius=float(radius),
                          word=word, segments=(t * radius, p * radius, q * radius))
        if best is None or path.length < best.length:
            best = path
    return best


def dubins_shortest(start: Sequence[float], goal: Sequence[float], radius: float,
                    words: Sequence[str] = WORDS) -> DubinsPath:
    """The shortest Dubins path over ``words`` (default all six); LSL/RSR always exist, so never None."""
    paths = [p for w in words if (p := dubins_word(start, goal, radius, w)) is not None]
    if not paths:
        raise ValueError(f"no Dubins path of words {tuple(words)} from {start!r} to {goal!r}")
    return min(paths, key=lambda p: p.length)


@dataclass(frozen=True)
class ReferencePath:
    """Dubins path from the boat's CG pose to the extended docking point, then the straight run in.

    ``dock`` is the CG pose when the bow is at the docking point (x = -bow_offset, y = 0, psi_d);
    ``extended`` the extended docking point, ``extended_distance`` [m] straight out from ``dock``.
    """

    dubins: DubinsPath
    dock: tuple[float, float, float]
    extended: tuple[float, float, float]

    @property
    def straight_length(self) -> float:
        return math.hypot(self.dock[0] - self.extended[0], self.dock[1] - self.extended[1])

    @property
    def length(self) -> float:
        """Total length [m] (Dubins part plus straight run)."""
        return self.dubins.length + self.straight_length

    def sample(self, s: float | Sequence[float] | np.ndarray) -> np.ndarray:
        """Poses ``(x, y, heading)`` at arc lengths ``s`` [m] along the whole path (clipped)."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        on_dubins = self.dubins.sample(np.minimum(s, self.dubins.length))
        end = self.dubins.end
        extra = np.maximum(s - self.dubins.length, 0.0)
        straight = np.stack([end[0] + extra * math.cos(end[2]), end[1] + extra * math.sin(end[2]),
                             np.full(extra.shape, end[2])], axis=-1)
        return np.where((s > self.dubins.length)[..., None], straight, on_dubins)

    def project(self, xy: Sequence[float], s_min: float = 0.0, s_max: float | None = None,
                step: float = 0.5) -> tuple[float, float]:
        """Arc length [m] of the path point nearest ``xy`` within ``[s_min, s_max]``, and that distance [m].

        The search window lets a caller keep its progress monotone (no jumping back across a loop).
        """
        hi = self.length if s_max is None else min(s_max, self.length)
        lo = min(max(s_min, 0.0), hi)
        n = max(2, int(math.ceil((hi - lo) / step)) + 1)
        s = np.linspace(lo, hi, n)
        pts = self.sample(s)
        d2 = (pts[:, 0] - xy[0]) ** 2 + (pts[:, 1] - xy[1]) ** 2
        i = int(np.argmin(d2))
        return float(s[i]), float(math.sqrt(d2[i]))


def reference_path(pose: Sequence[float], bow_offset: float, extended_distance: float, radius: float,
                   psi_d: float = 0.0, *, min_extended_distance: float | None = None,
                   length_slack: float = 15.0, candidates: int = 12) -> ReferencePath:
    """The reference path for the CG from ``pose = (x, y, psi)`` (trailer frame) into the trailer.

    The docking point is the trailer-frame origin (where the bow stops); with the docking heading
    ``psi_d`` the CG is then at ``-bow_offset`` along it, and the extended docking point
    ``extended_distance`` [m] further out (paper V-A).

    A boat that starts closer than that (or beside it) would need a loop to reach it. The paper does not
    say what to do then; here the extended point may slide in toward ``min_extended_distance`` (default:
    0.4 ``extended_distance``): among ``candidates`` distances the farthest is taken whose path
    is at most ``length_slack`` metres longer than the shortest, so the straight run is as long as it
    can be without a detour.
    """
    if not (math.isfinite(extended_distance) and extended_distance >= 0):
        raise ValueError(f"extended_distance must be >= 0 m, got {extended_distance!r}")
    if length_slack < 0 or candidates < 1:
        raise ValueError(f"length_slack must be >= 0 and candidates >= 1, got {length_slack!r}, {candidates!r}")
    lo = 0.4 * extended_distance if min_extended_distance is None else min(min_extended_distance,
                                                                              extended_distance)
    c, s = math.cos(psi_d), math.sin(psi_d)
    dock = (-bow_offset * c, -bow_offset * s, psi_d)
    start = (float(pose[0]), float(pose[1]), float(pose[2]))
    options: list[ReferencePath] = []
    for dist in np.linspace(extended_distance, lo, candidates) if candidates > 1 else [extended_distance]:
        ext = (dock[0] - dist * c, dock[1] - dist * s, psi_d)
        options.append(ReferencePath(dubins=dubins_shortest(start, ext, radius), dock=dock, extended=ext))
    shortest = min(p.length for p in options)
    return next(p for p in options if p.length <= shortest + length_slack)
