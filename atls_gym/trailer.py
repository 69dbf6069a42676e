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

Guide-ons (:func:`guide_on_contact`): padded rails that a hull may lean on, as on a real trailer. A hull
that touches a rail's inner face, or the rear end post of a rail, is pushed back out of it by an impulse
(restitution and Coulomb friction against the boat's inertia matrix M, added mass included); only an
impact faster than ``guide_on_max_impact`` (normal speed of the hull point) is a collision. The trailer's
mouth still takes the paper's precision: a bow more than the clearance off the axis meets a rail's end
post head-on at the approach speed, a collision, unless the guide-ons are flared (``flare_width``: their
rear ends bent out, so that the slanted face takes such a bow at a glancing angle and steers it in; off by
default). ``guide_on_max_impact = 0`` makes the guide-ons rigid:
any contact is a collision (the strictest reading of the 30 cm clearance; a crabbing boat cannot enter).

The check functions are model functions (:mod:`atls_gym.backend`): numpy here, compiled in the env.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .backend import atan2, cos, fabs, fmax, fmin, model_function, select, sin, sqrt
from .layout import flat_record

__all__ = ["TrailerParams", "Status", "FAILURE_REASONS", "RUNNING", "LOADED", "COLLISION", "MISALIGNED",
           "TOO_FAST", "GROUNDED", "OUT_OF_BOUNDS", "DIVERGED", "bow_position", "docking_errors",
           "in_loading_zone", "trailer_status", "guide_on_contact", "guide_on_outlines"]


# Episode status codes written by the step kernel (module constants: the compiled kernels read them).
RUNNING = 0
LOADED = 1
COLLISION = 2        # a guide-on impact over guide_on_max_impact, a wedged hull (rigid guide-ons: any contact)
MISALIGNED = 3       # bow at the winch stop outside the lateral clearance or heading tolerance
TOO_FAST = 4         # bow at the winch stop faster than the boat can load with
GROUNDED = 5         # on the ramp beside the trailer, or on the shore
OUT_OF_BOUNDS = 6    # farther than arena_radius from the docking point
DIVERGED = 7         # a NaN or inf in the boat's state: the model has left the numbers (the kernel's guard)


class Status:
    """Names for the status codes (``info["failure_reason"]`` gives :data:`FAILURE_REASONS` of them)."""

    RUNNING = RUNNING
    LOADED = LOADED
    COLLISION = COLLISION
    MISALIGNED = MISALIGNED
    TOO_FAST = TOO_FAST
    GROUNDED = GROUNDED
    OUT_OF_BOUNDS = OUT_OF_BOUNDS
    DIVERGED = DIVERGED


FAILURE_REASONS = {COLLISION: "collision", MISALIGNED: "misaligned", TOO_FAST: "too_fast",
                   GROUNDED: "grounded", OUT_OF_BOUNDS: "out_of_bounds", DIVERGED: "diverged"}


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
    guide_on_max_impact: float = 0.5
    """Fastest normal speed [m/s] of a hull point into a guide-on that its padding takes without damage
    (assumed: a bump at walking pace, routine when loading in a cross wind); faster is a collision.
    0 = rigid guide-ons: any contact is a collision."""
    guide_on_restitution: float = 0.2
    """Coefficient of restitution of a hull bumping a padded guide-on (assumed), in [0, 1]."""
    guide_on_friction: float = 0.25
    """Coulomb friction coefficient of the hull sliding along a guide-on (assumed: wet carpet or PVC)."""
    flare_width: float = 0.0
    """How far [m] each guide-on's rear end stands out beyond its face: a flared entrance that takes a bow
    up to ``clearance + flare_width`` off the axis and steers it in along the slanted face (many
    guide-ons are bent out so). 0 (default): straight rails, the paper's 30 cm at the mouth."""
    flare_length: float = 1.5
    """Length [m] of the flared part of each guide-on, forward from its rear end (assumed)."""

    def __post_init__(self) -> None:
        may_be_zero = ("guide_on_max_impact", "guide_on_restitution", "guide_on_friction", "flare_width")
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0 or (value == 0 and f.name not in may_be_zero):
                kind = "a non-negative" if f.name in may_be_zero else "a positive"
                raise ValueError(f"TrailerParams.{f.name} must be {kind} finite number, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        if self.guide_on_restitution > 1:
            raise ValueError(f"TrailerParams.guide_on_restitution must be in [0, 1], got {self.guide_on_restitution!r}")
        if self.min_loading_speed >= self.max_loading_speed:
            raise ValueError(f"TrailerParams.min_loading_speed ({self.min_loading_speed}) must be below "
                             f"max_loading_speed ({self.max_loading_speed})")
        if self.flare_length >= self.length:
            raise ValueError(f"TrailerParams.flare_length ({self.flare_length}) must be shorter than the guide-ons "
                             f"(length {self.length})")
        if self.zone_length <= self.length:
            raise ValueError(f"TrailerParams.zone_length ({self.zone_length}) must exceed the trailer length "
                             f"({self.length}): the zone is where the boat approaches the trailer")

    def as_record(self) -> np.ndarray:
        """The fields as a one-element numpy record array (what the compiled kernels read)."""
        return flat_record((f.name, getattr(self, f.name)) for f in fields(self))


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


def guide_on_outlines(beam: float, t: TrailerParams) -> tuple[np.ndarray, np.ndarray]:
    """The port and starboard guide-ons as polygons (vertices (k, 2), trailer frame [m]), for plots."""
    half = 0.5 * beam + t.clearance
    xs = np.array([-t.length, -t.length + t.flare_length, 0.0])
    face = half + t.flare_width * np.array([1.0, 0.0, 0.0])
    port = np.concatenate([np.column_stack([xs, face]), np.column_stack([xs, face + t.rail_width])[::-1]])
    return port, port * np.array([1.0, -1.0])


@model_function
def _rail_face(px: Any, half_width: Any, t: Any) -> tuple[Any, Any]:
    """(|y| of a guide-on's inner face at x = px [m], the face's slope toward the axis per metre forward).

    Straight at ``half_width`` except over the flare: from the rails' rear end (|y| = half_width +
    flare_width) it runs in linearly to half_width over ``flare_length``."""
    ahead = -t.length + t.flare_length - px          # > 0 in the flared part
    frac = fmin(fmax(ahead / t.flare_length, 0.0), 1.0)
    slope = select(ahead > 0.0, t.flare_width / t.flare_length + 0.0 * px, 0.0 * px)
    return half_width + t.flare_width * frac, slope


@model_function
def _hull_point_contacts(px: Any, py: Any, face: Any, t: Any) -> tuple[Any, Any]:
    """(in a guide-on rail, aground) for one hull point at (px, py); ``face`` is :func:`_rail_face` there."""
    on_trailer = (px >= -t.length) & (px <= 0.0)
    in_rail = on_trailer & (fabs(py) >= face) & (fabs(py) <= face + t.rail_width)
    on_ramp = (px >= -t.length) & (fabs(py) > face + t.rail_width)
    return in_rail, on_ramp | (px > t.shore_x)


@model_function
def _hull_points(p: Any) -> tuple[tuple[Any, Any], ...]:
    """The hull points checked against the rails, body frame [m]: the corners and side mid-points of the
    loa x beam rectangle whose bow is ``p.bow_offset`` ahead of the CG."""
    hb = 0.5 * p.beam
    stern = p.bow_offset - p.loa
    mid = 0.5 * (p.bow_offset + stern)
    return ((p.bow_offset, hb), (p.bow_offset, -hb), (stern, hb), (stern, -hb), (mid, hb), (mid, -hb))


@model_function
def _post_in_body_frame(x: Any, y: Any, c: Any, s: Any, rail: Any, half_width: Any, t: Any) -> tuple[Any, Any]:
    """(along, across) [m] of a rail's rear end post (``rail`` 1: port, -1: starboard) in the body frame
    of a boat at (x, y) with heading cos c, sin s."""
    dx = -t.length - x
    dy = rail * (half_width + t.flare_width + 0.5 * t.rail_width) - y
    return c * dx + s * dy, -s * dx + c * dy


_FLOAT_MAX = sys.float_info.max   # (the numba version reads it as a constant)


@model_function
def trailer_status(x: Any, y: Any, psi: Any, u: Any, p: Any, t: Any, v: Any = 0.0, r: Any = 0.0) -> Any:
    """The status code of a boat with CG at (x, y), heading psi [rad] and surge speed u [m/s]; sway v
    [m/s] and yaw rate r [rad/s] count only for :data:`DIVERGED`.

    Hull: a rectangle loa x beam with the bow ``p.bow_offset`` ahead of the CG, checked at its corners and
    side mid-points; the rear posts of the rails are also checked against the hull, so a hull sliding
    across a rail end is caught. Order of precedence: out of bounds; bow at the winch stop between the
    guide-ons (loaded, misaligned, too fast; a boat creeping in slower than ``min_loading_speed`` keeps
    going, and runs aground once its bow passes ``shore_x``); collision; grounding. Before all of them:
    a state with a NaN or inf in it is :data:`DIVERGED` (the step kernel's guard: such a boat's episode
    ends there, whatever its numbers would say). Arithmetic on 0/1 rather than ``~`` (in compiled code
    ~True is -2).
    This is the rigid-guide-on check: with padded guide-ons the env first resolves the contacts
    (:func:`guide_on_contact`), so a hull point still inside a rail here is a hull wedged between them.
    """
    c = cos(psi)
    s = sin(psi)
    half_width = 0.5 * p.beam + t.clearance
    bx, by, heading, dist = docking_errors(x, y, psi, p)
    # Inside the clearance: both bow corners between the guide-ons' faces (|by| <= clearance when lined
    # up; a hull leaning on a guide-on has a corner on its face, 1e-6 m for the contact's projection).
    aligned = (fabs(by) + 0.5 * p.beam * fabs(c) <= half_width + 1e-6) & (fabs(heading) <= t.heading_tolerance)
    # (Up to the shore: a boat creeping past the stop slower than min_loading_speed runs aground there.)
    at_stop = (bx >= -t.longitudinal_tolerance) & (bx <= t.shore_x) & (fabs(by) <= half_width)
    stop_status = ((aligned & (u >= t.min_loading_speed) & (u <= t.max_loading_speed)) * LOADED
                   + (aligned & (u > t.max_loading_speed)) * TOO_FAST
                   + (1 - aligned) * MISALIGNED)
    stern = p.bow_offset - p.loa
    hb = 0.5 * p.beam
    hit = 0 * x
    aground = 0 * x
    for lx, ly in _hull_points(p):
        px = x + c * lx - s * ly
        face, _ = _rail_face(px, half_width, t)
        in_rail, grounded = _hull_point_contacts(px, y + s * lx + c * ly, face, t)
        hit = hit + in_rail
        aground = aground + grounded
    for rail in (1.0, -1.0):
        along, across = _post_in_body_frame(x, y, c, s, rail, half_width, t)
        hit = hit + ((along <= p.bow_offset) & (along >= stern) & (fabs(across) <= hb))
    collided = hit > 0
    hull = collided * COLLISION + (1 - collided) * (aground > 0) * GROUNDED
    out = 1 - (dist <= t.arena_radius)
    # (No isfinite on every backend: |z| <= the largest float is false for NaN and inf alone.)
    finite = ((fabs(x) <= _FLOAT_MAX) & (fabs(y) <= _FLOAT_MAX) & (fabs(psi) <= _FLOAT_MAX) & (fabs(u) <= _FLOAT_MAX)
              & (fabs(v) <= _FLOAT_MAX) & (fabs(r) <= _FLOAT_MAX))
    return (1 - finite) * DIVERGED + finite * (out * OUT_OF_BOUNDS + (1 - out) * (at_stop * stop_status
                                                                                    + (1 - at_stop) * hull))


@model_function
def _contact_impulse(u: Any, v: Any, r: Any, lx: Any, ly: Any, nx: Any, ny: Any, active: Any, p: Any,
                     t: Any) -> tuple[Any, Any, Any, Any]:
    """Velocities (u, v, r) after a contact at body point (lx, ly) [m] whose normal (nx, ny) (body frame,
    the way the hull is pushed) carries an impulse, and the impact speed [m/s] (0 if not approaching).

    Newton's restitution on the normal speed of the point, then Coulomb friction on its tangential speed,
    both against the boat's inertia M = [[m11, 0, 0], [0, m22, m23], [0, m32, m33]] (paper eq. 2).
    """
    det = p.m22 * p.m33 - p.m23 * p.m32
    # Normal direction: generalised impulse q = (nx, ny, lx ny - ly nx), velocity change M^-1 q.
    q2 = lx * ny - ly * nx
    a, b, c = nx / p.m11, (p.m33 * ny - p.m23 * q2) / det, (p.m22 * q2 - p.m32 * ny) / det
    vn = nx * (u - r * ly) + ny * (v + r * lx)
    approaching = active & (vn < 0.0)
    jn = select(approaching, -(1.0 + t.guide_on_restitution) * vn / (nx * a + ny * b + q2 * c), 0.0 * vn)
    u, v, r = u + jn * a, v + jn * b, r + jn * c
    # Tangential direction (ny, -nx): friction up to mu * jn, at most stopping the sliding.
    tx, ty = -ny, nx
    t2 = lx * ty - ly * tx
    at, bt, ct = tx / p.m11, (p.m33 * ty - p.m23 * t2) / det, (p.m22 * t2 - p.m32 * ty) / det
    vt = tx * (u - r * ly) + ty * (v + r * lx)
    limit = t.guide_on_friction * jn
    jt = fmin(fmax(-vt / (tx * at + ty * bt + t2 * ct), -limit), limit)
    return u + jt * at, v + jt * bt, r + jt * ct, select(approaching, -vn, 0.0 * vn)


@model_function
def guide_on_contact(x: Any, y: Any, psi: Any, u: Any, v: Any, r: Any, p: Any,
                     t: Any) -> tuple[Any, Any, Any, Any, Any, Any]:
    """Resolve the hull's contacts with the guide-ons: ``(x, y, u, v, r, impact)`` after the contacts.

    State as in :mod:`atls_gym.dynamics` (trailer frame CG position [m], heading [rad], body velocities
    [m/s, rad/s]); ``impact`` [m/s] is the fastest normal speed of a hull point into a guide-on (0 without
    contact), which the caller compares with ``t.guide_on_max_impact``. Contacts: each hull point of
    :func:`trailer_status` inside a rail (pushed back to the rail's inner face, normal across the trailer)
    and each rail's rear end post inside the hull (the hull pushed off it through the nearest side, bow or
    stern face). Positions are projected out of the rail (no rotation), velocities get an impulse
    (:func:`_contact_impulse`), one pass over the contacts in a fixed order. Called after every physics
    sub-step by the env when ``t.guide_on_max_impact > 0``.
    """
    half_width = 0.5 * p.beam + t.clearance
    hb = 0.5 * p.beam
    stern = p.bow_offset - p.loa
    impact = 0.0 * x
    eps = 1e-9  # leave the hull just clear of the face, so the status check sees no contact
    c, s = cos(psi), sin(psi)   # (the contacts move the hull, they do not turn it)
    for lx, ly in _hull_points(p):
        px = x + c * lx - s * ly
        py = y + s * lx + c * ly
        face, slope = _rail_face(px, half_width, t)
        in_rail, _ = _hull_point_contacts(px, py, face, t)
        side = select(py > 0.0, 1.0, -1.0)   # the rail the point is in; the face pushes towards the axis
        y = y - select(in_rail, side * (fabs(py) - face + eps), 0.0 * y)
        # The face's normal (trailer frame): across the trailer, tilted back on the flare, in the body frame.
        norm = sqrt(1.0 + slope * slope)
        ntx, nty = -slope / norm, -side / norm
        u, v, r, hit = _contact_impulse(u, v, r, lx, ly, c * ntx + s * nty, -s * ntx + c * nty, in_rail, p, t)
        impact = fmax(impact, hit)
    for rail in (1.0, -1.0):
        along, across = _post_in_body_frame(x, y, c, s, rail, half_width, t)
        inside = (along <= p.bow_offset) & (along >= stern) & (fabs(across) <= hb)
        d_side = hb - fabs(across)
        d_bow = p.bow_offset - along
        d_stern = along - stern
        by_side = (d_side <= d_bow) & (d_side <= d_stern)
        by_bow = d_bow <= d_stern
        nx = select(by_side, 0.0 * x, select(by_bow, -1.0 + 0.0 * x, 1.0 + 0.0 * x))
        ny = select(by_side, select(across > 0.0, -1.0, 1.0) + 0.0 * x, 0.0 * x)
        depth = select(inside, fmin(d_side, fmin(d_bow, d_stern)) + eps, 0.0 * x)
        x = x + depth * (c * nx - s * ny)
        y = y + depth * (s * nx + c * ny)
        u, v, r, hit = _contact_impulse(u, v, r, along, across, nx, ny, inside, p, t)
        impact = fmax(impact, hit)
    return x, y, u, v, r, impact
