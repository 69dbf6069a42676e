"""The trailer, the ramp and the loading zone, and the checks that end an episode.

Trailer frame (DESIGN.md section 2): origin at the docking point, where the bow stops against the winch
stand; x along the docking heading, up the ramp; y to the left. Layout, seen from above::

      y ^                    | shore (land) for x > shore_x
        |   ramp (shallow)   |
        |  ================  |  guide-on rail, y = +(beam/2 + clearance) .. + rail_width
        |        bunks      *|  <- docking point (0, 0), winch stand
        |  ================  |  guide-on rail, y = -(beam/2 + clearance)
        |   ramp (shallow)   |
    ----+--------------------+--> x
     -length                 0
     water (deep) for x < -length; loading zone: bow within zone_length behind the docking point

The trailer is sized to the hull: the guide-ons stand the paper's 30 cm clearance outside the beam on
each side (section III-A). The site rule of the paper (section V-C) caps |RPM| at 650 in the loading zone.

The check functions are model functions (:mod:`atls_gym.backend`): numpy here, compiled in the env.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .backend import atan2, cos, fabs, model_function, sin, sqrt

__all__ = ["TrailerParams", "Status", "FAILURE_REASONS", "RUNNING", "LOADED", "COLLISION", "MISALIGNED",
           "TOO_FAST", "GROUNDED", "OUT_OF_BOUNDS", "bow_position", "docking_errors",
           "in_loading_zone", "trailer_status"]


# Episode status codes written by the step kernel (module constants: the compiled kernels read them).
RUNNING = 0
LOADED = 1
COLLISION = 2        # a hull point inside a guide-on rail, or a rail post inside the hull
MISALIGNED = 3       # bow at the winch stop outside the lateral clearance or heading tolerance
TOO_FAST = 4         # bow at the winch stop faster than the boat can load with
GROUNDED = 5         # on the ramp beside the trailer, or on the shore
OUT_OF_BOUNDS = 6    # farther than arena_radius from the docking point


class Status:
    """Names for the status codes (``info["failure_reason"]`` gives :data:`FAILURE_REASONS` of them)."""

    RUNNING = RUNNING
    LOADED = LOADED
    COLLISION = COLLISION
    MISALIGNED = MISALIGNED
    TOO_FAST = TOO_FAST
    GROUNDED = GROUNDED
    OUT_OF_BOUNDS = OUT_OF_BOUNDS


FAILURE_REASONS = {COLLISION: "collision", MISALIGNED: "misaligned", TOO_FAST: "too_fast",
                   GROUNDED: "grounded", OUT_OF_BOUNDS: "out_of_bounds"}


@dataclass(frozen=True)
class TrailerParams:
    """Geometry of the trailer and ramp, the loading-zone rule, and the loading thresholds.

    Lengths in m, angles in rad, speeds in m/s.
    """

    clearance: float = 0.30
    """Gap between hull side and guide-on, each side (paper III-A: 'a 30 cm clearance')."""
    length: float = 7.0
    """Length of the guide-on rails behind the docking point (assumed: a trailer for an 8 m hull)."""
    rail_width: float = 0.10
    """Width of a guide-on rail (assumed)."""
    shore_x: float = 1.0
    """Land begins this far beyond the docking point (assumed)."""
    zone_length: float = 20.0
    """The loading zone: the bow within this distance behind the docking point (assumed)..."""
    zone_half_width: float = 8.0
    """... and within this distance of the trailer axis (assumed)."""
    zone_rpm_limit: float = 650.0
    """|RPM| cap in the loading zone [RPM] (paper V-C: 650, just above the 630 RPM neutral threshold)."""
    arena_radius: float = 250.0
    """The episode ends out of bounds beyond this distance from the docking point."""
    longitudinal_tolerance: float = 0.5
    """The bow counts as at the winch stop within this distance of the docking point."""
    heading_tolerance: float = math.radians(5.0)
    """Largest heading error that loads (paper: 'heading angle aligned'; Table II asks for 3 deg accuracy)."""
    min_loading_speed: float = 0.3
    """Slowest surge speed that rides the hull up the bunks (paper V-C: 'approx. 1 m/s' is targeted)."""
    max_loading_speed: float = 2.0
    """Fastest surge speed the winch stand takes without damage (assumed)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value <= 0:
                raise ValueError(f"TrailerParams.{f.name} must be a positive finite number, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        if self.min_loading_speed >= self.max_loading_speed:
            raise ValueError(f"TrailerParams.min_loading_speed ({self.min_loading_speed}) must be below "
                             f"max_loading_speed ({self.max_loading_speed})")
        if self.zone_length <= self.length:
            raise ValueError(f"TrailerParams.zone_length ({self.zone_length}) must exceed the trailer length "
                             f"({self.length}): the zone is where the boat approaches the trailer")

    def as_record(self) -> np.ndarray:
        """The fields as a one-element numpy record array (what the compiled kernels read)."""
        rec = np.zeros(1, dtype=[(f.name, np.float64) for f in fields(self)])
        for f in fields(self):
            rec[0][f.name] = getattr(self, f.name)
        return rec


@model_function
def bow_position(x: Any, y: Any, psi: Any, p: Any) -> tuple[Any, Any]:
    """Bow position [m] in the trailer frame of a boat whose CG is at (x, y) with heading psi."""
    return x + p.bow_offset * cos(psi), y + p.bow_offset * sin(psi)


@model_function
def docking_errors(x: Any, y: Any, psi: Any, p: Any) -> tuple[Any, Any, Any, Any]:
    """Errors of the bow to the docking point: (longitudinal [m], lateral [m], heading [rad], distance [m]).

    Longitudinal is x of the bow (negative while short of the winch stop), lateral y of the bow, heading
    psi wrapped to (-pi, pi] (the docking heading is 0), distance the bow's range to the docking point.
    """
    bx, by = bow_position(x, y, psi, p)
    return bx, by, atan2(sin(psi), cos(psi)), sqrt(bx * bx + by * by)


@model_function
def in_loading_zone(x: Any, y: Any, psi: Any, p: Any, t: Any) -> Any:
    """True where the bow is in the loading zone, in which |RPM| is capped at ``t.zone_rpm_limit``."""
    bx, by = bow_position(x, y, psi, p)
    return (bx >= -t.zone_length) & (fabs(by) <= t.zone_half_width)


@model_function
def _hull_point_contacts(px: Any, py: Any, half_width: Any, t: Any) -> tuple[Any, Any]:
    """(in a guide-on rail, aground) for one hull point at (px, py)."""
    on_trailer = (px >= -t.length) & (px <= 0.0)
    in_rail = on_trailer & (fabs(py) >= half_width) & (fabs(py) <= half_width + t.rail_width)
    on_ramp = (px >= -t.length) & (fabs(py) > half_width + t.rail_width)
    return in_rail, on_ramp | (px > t.shore_x)


@model_function
def trailer_status(x: Any, y: Any, psi: Any, u: Any, p: Any, t: Any) -> Any:
    """The status code of a boat with CG at (x, y), heading psi [rad] and surge speed u [m/s].

    Hull: a rectangle loa x beam with the bow ``p.bow_offset`` ahead of the CG, checked at its corners and
    side mid-points; the rear posts of the rails are also checked against the hull, so a hull sliding
    across a rail end is caught. Order of precedence: out of bounds; bow at the winch stop between the
    guide-ons (loaded, misaligned, too fast; a boat creeping in slower than ``min_loading_speed`` keeps
    going); collision; grounding. Arithmetic on 0/1 rather than ``~`` (in compiled code ~True is -2).
    """
    c = cos(psi)
    s = sin(psi)
    half_width = 0.5 * p.beam + t.clearance
    bx, by, heading, dist = docking_errors(x, y, psi, p)
    aligned = (fabs(by) <= t.clearance) & (fabs(heading) <= t.heading_tolerance)
    at_stop = (bx >= -t.longitudinal_tolerance) & (fabs(by) <= half_width)
    stop_status = ((aligned & (u >= t.min_loading_speed) & (u <= t.max_loading_speed)) * LOADED
                   + (aligned & (u > t.max_loading_speed)) * TOO_FAST
                   + (1 - aligned) * MISALIGNED)
    stern = p.bow_offset - p.loa
    hb = 0.5 * p.beam
    hit = 0 * x
    aground = 0 * x
    for lx, ly in ((p.bow_offset, hb), (p.bow_offset, -hb), (stern, hb), (stern, -hb),
                   (0.5 * (p.bow_offset + stern), hb), (0.5 * (p.bow_offset + stern), -hb)):
        in_rail, grounded = _hull_point_contacts(x + c * lx - s * ly, y + s * lx + c * ly, half_width, t)
        hit = hit + in_rail
        aground = aground + grounded
    for post_y in (half_width + 0.5 * t.rail_width, -half_width - 0.5 * t.rail_width):
        dx = -t.length - x
        dy = post_y - y
        along = c * dx + s * dy          # the post in the body frame
        across = -s * dx + c * dy
        hit = hit + ((along <= p.bow_offset) & (along >= stern) & (fabs(across) <= hb))
    collided = hit > 0
    hull = collided * COLLISION + (1 - collided) * (aground > 0) * GROUNDED
    out = dist > t.arena_radius
    return out * OUT_OF_BOUNDS + (1 - out) * (at_stop * stop_status + (1 - at_stop) * hull)
