"""Boat parameters: Table I of the paper and every value the paper leaves open, in one frozen dataclass.

Every field carries its unit and the source of its value in ``field.metadata`` (shown by
``atls params``-style tools and by :func:`describe`). ``PREMIER_INTRIGUE`` is the paper's test boat and the
default everywhere. Other boats come from TOML files (:meth:`BoatParams.from_toml`), for instance the one
``atls sysid fit`` writes.

Conventions (see DESIGN.md section 2): SI units, angles in radians, engine speed in RPM.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .files import atomic_write_text, read_toml, toml_string
from .layout import flat_record

__all__ = ["BoatParams", "PREMIER_INTRIGUE", "describe"]

TABLE_I = "Table I of the paper (system identification)"


def _p(default: float, unit: str, source: str, *, positive: bool = False) -> Any:
    return field(default=default, metadata={"unit": unit, "source": source, "positive": positive})


@dataclass(frozen=True)
class BoatParams:
    """Parameters of one boat for the Fossen 3-DOF model with twin outboards and Blendermann wind.

    Field names follow the paper where it names the quantity (``m11`` ... ``KT``); units and sources are in
    each field's metadata. Construction validates: every value must be finite, and masses, densities,
    lengths, areas, limits and time constants positive; a bad value raises ``ValueError`` naming the field.
    """

    name: str = field(default="Premier Intrigue (2022)", metadata={"unit": "", "source": "paper, Fig. 2"})

    # --- Table I: inertia (rigid body + added mass) ---
    m11: float = _p(5251.26, "kg", TABLE_I, positive=True)
    m22: float = _p(4077.23, "kg", TABLE_I, positive=True)
    m23: float = _p(13.29, "kg m", TABLE_I)
    m32: float = _p(1251.01, "kg m", TABLE_I)
    m33: float = _p(16373.0, "kg m^2", TABLE_I, positive=True)
    # --- Table I: damping. The paper prints kg/s for all; quadratic terms are really kg/m (X_|u|u) etc. ---
    Xu: float = _p(-40.0, "kg/s", TABLE_I)
    Xuu: float = _p(-288.8, "kg/m", TABLE_I)
    Yv: float = _p(-2159.93, "kg/s", TABLE_I)
    Yvv: float = _p(-1958.61, "kg/m", TABLE_I)
    Yr: float = _p(-1121.8, "kg m/s", TABLE_I)
    Nv: float = _p(-2300.0, "kg m/s", TABLE_I)
    Nvv: float = _p(3190.9, "kg", TABLE_I)
    Nr: float = _p(-14208.2, "kg m^2/s", TABLE_I)
    Nrr: float = _p(-53206.72, "kg m^2", TABLE_I)
    rho: float = _p(998.12, "kg/m^3", TABLE_I + " (water)", positive=True)
    KT: float = _p(0.44, "-", TABLE_I + " (propeller open-water thrust coefficient)", positive=True)

    # --- propulsion: left open by the paper (DESIGN.md section 3) ---
    prop_diameter: float = _p(0.394, "m", "assumed: 15.5 in, a common Honda BF250 propeller", positive=True)
    gear_ratio: float = _p(2.14, "-", "assumed: BF250 lower unit; 650 RPM then gives ~1.3 m/s, the paper's "
                           "'approx. 1 m/s'", positive=True)
    lever_x: float = _p(3.9, "m", "assumed: outboards on the transom of the 8.36 m hull, aft of CG",
                        positive=True)
    lever_y: float = _p(0.4, "m", "assumed: half the spacing of the twin outboards")
    rpm_max: float = _p(2000.0, "RPM", "assumed: manoeuvring range, ~4 m/s top speed with Table I damping",
                        positive=True)
    azimuth_max: float = _p(math.radians(35.0), "rad", "assumed: typical outboard steering lock (35 deg)",
                            positive=True)
    neutral_rpm: float = _p(630.0, "RPM", "paper, section V-C: neutral gear below 630 RPM", positive=True)
    rpm_time_constant: float = _p(0.6, "s", "assumed: first-order lag of engine speed (spool-up)",
                                  positive=True)
    azimuth_rate: float = _p(math.radians(30.0), "rad/s", "assumed: hydraulic steering, ~2.3 s lock to lock",
                             positive=True)

    # --- hull and windage: left open by the paper ---
    loa: float = _p(8.36, "m", "paper, Fig. 2: length overall", positive=True)
    beam: float = _p(3.1, "m", "paper, Fig. 2: beam", positive=True)
    bow_offset: float = _p(4.18, "m", "assumed: CG at mid-length, so the bow is loa/2 ahead of it",
                           positive=True)
    area_frontal: float = _p(5.6, "m^2", "assumed: beam x canopy height (A_Fw)", positive=True)
    area_lateral: float = _p(13.4, "m^2", "assumed: length x side height (A_Lw)", positive=True)
    windage_sL: float = _p(0.0, "m", "assumed: centroid of the lateral area at mid-length (s_L, forward +)")
    rho_air: float = _p(1.225, "kg/m^3", "assumed: air at 15 degC", positive=True)
    cdt: float = _p(0.90, "-", "Blendermann (1994), 'speed boat' row: transverse drag CDt", positive=True)
    cdl_af_bow: float = _p(0.55, "-", "Blendermann (1994), 'speed boat' row: CDl_AF, wind from ahead",
                           positive=True)
    cdl_af_stern: float = _p(0.60, "-", "Blendermann (1994), 'speed boat' row: CDl_AF, wind from astern",
                             positive=True)
    delta: float = _p(0.60, "-", "Blendermann (1994), 'speed boat' row: cross-force parameter delta")
    kappa: float = _p(1.1, "-", "Blendermann (1994), 'speed boat' row: roll parameter (3-DOF: unused, kept "
                      "so the row is complete)")

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise ValueError(f"BoatParams.name must be a string, got {self.name!r}")
        for f in fields(self):
            if f.name == "name":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ValueError(f"BoatParams.{f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"BoatParams.{f.name} must be finite, got {value!r}")
            if f.metadata["positive"] and value <= 0:
                raise ValueError(f"BoatParams.{f.name} must be positive ({f.metadata['unit']}), got {value!r}")
            object.__setattr__(self, f.name, float(value))
        det = self.m22 * self.m33 - self.m23 * self.m32
        if det <= 0:
            raise ValueError(f"BoatParams: the sway-yaw inertia block is singular or indefinite "
                             f"(m22*m33 - m23*m32 = {det!r})")

    # ------------------------------------------------------------------ I/O
    @classmethod
    def numeric_fields(cls) -> tuple[str, ...]:
        """Names of the numeric fields, in declaration order."""
        return tuple(f.name for f in fields(cls) if f.name != "name")

    def replace(self, **changes: Any) -> "BoatParams":
        """A copy with some fields changed (validated like a new instance)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"unknown BoatParams field(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any], base: "BoatParams | None" = None) -> "BoatParams":
        """Build from a mapping; missing fields are taken from ``base`` (default: ``PREMIER_INTRIGUE``)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown boat parameter(s): {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        base = PREMIER_INTRIGUE if base is None else base
        return dataclasses.replace(base, **data)

    @classmethod
    def from_toml(cls, path: str | os.PathLike[str]) -> "BoatParams":
        """Load a boat from a TOML file of ``field = value`` lines (top level or a ``[boat]`` table).

        Fields not in the file keep the Premier Intrigue values. Angles are in radians, like the fields.
        """
        data = read_toml(path, "boat parameter file")
        if "boat" in data and isinstance(data["boat"], dict):
            data = data["boat"]
        try:
            return cls.from_dict(data)
        except ValueError as exc:
            raise ValueError(f"{os.fspath(path)}: {exc}") from exc

    def to_toml(self, path: str | os.PathLike[str]) -> None:
        """Write all fields to ``path`` (a ``[boat]`` table, units and sources as comments).

        The file is written to a temporary name and renamed, so a failure never leaves half a file.
        """
        lines = ["# ATLS-Gym boat parameters (SI units, angles in rad, engine speed in RPM)", "[boat]"]
        for f in fields(self):
            value = getattr(self, f.name)
            text = toml_string(value) if isinstance(value, str) else repr(float(value))
            unit = f.metadata.get("unit", "")
            lines.append(f"{f.name} = {text}  # [{unit}] {f.metadata.get('source', '')}".rstrip())
        atomic_write_text(path, "\n".join(lines) + "\n")

    def as_record(self) -> np.ndarray:
        """The numeric fields as a one-element numpy record array (what the compiled kernels read)."""
        return flat_record((n, getattr(self, n)) for n in self.numeric_fields())




PREMIER_INTRIGUE = BoatParams()
"""The paper's test boat (Premier Intrigue pontoon, twin Honda BF250) with the DESIGN.md assumptions."""


def describe(params: BoatParams = PREMIER_INTRIGUE) -> str:
    """A table of every parameter with its value, unit and source."""
    rows = [f"{'name':<18} {'value':>12}  {'unit':<9} source"]
    for f in fields(params):
        value = getattr(params, f.name)
        shown = value if isinstance(value, str) else f"{value:.6g}"
        rows.append(f"{f.name:<18} {shown:>12}  {f.metadata.get('unit', ''):<9} {f.metadata.get('source', '')}")
    return "\n".join(rows)
