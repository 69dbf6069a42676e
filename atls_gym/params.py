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

__all__ = ["BoatParams", "PREMIER_INTRIGUE", "describe", "resolve_preset", "MAX_RPM", "MAX_THRUST_ACCELERATION", "MAX_TOP_SPEED",
           "MAX_DAMPING_RATE"]

TABLE_I = "Table I of the paper (system identification)"

# Physical validation (issue 20): a boat outside these limits is not one the model describes, and each of
# them made the simulated state overflow to NaN before it was checked.
MAX_RPM = 10000.0
"""Largest ``rpm_max`` [RPM]: no outboard turns faster (the BF250's limit is 6000)."""
G = 9.80665
MAX_THRUST_ACCELERATION = 2.0 * G
"""Largest full-thrust surge acceleration of the boat at rest, ``2 F(rpm_max) / m11`` [m/s^2] (2 g)."""
MAX_TOP_SPEED = 10.0
"""Largest steady surge speed at full thrust [m/s]: the env's observation bound (the paper's boat: 4.1)."""
SPEED_ENVELOPE = (10.0, 10.0, 3.0)
"""Speeds (u, v [m/s], r [rad/s]) the damping-rate check assumes: the env's observation bounds."""
MAX_DAMPING_RATE = 27.0
"""Largest rate [1/s] of the unforced velocity dynamics across the speed envelope: on each axis the damping
per inertia ``(|linear| + 2 |quadratic| speed) / inertia`` (the paper's boat: 1.1 surge, 10.1 sway, 20.4
yaw at 3 rad/s), and the largest eigenvalue modulus of ``d(nu_dot)/d(nu)`` with the Coriolis and cross
terms (the paper's boat: 25.0, at u = v = -10 m/s, r = -3 rad/s). Faster is not a hull in water, and the
simulator's explicit RK4 at its largest sub-step (0.1 s, stable to 27.8/s) would diverge on it."""
MAX_LENGTH = 50.0
"""Largest hull length [m] (``loa``; ``beam``, the bow and the engines lie within the hull): the world is 250 m."""
MAX_DRAG_COEFFICIENT = 2.0
"""Largest Blendermann drag coefficient (``cdt``, ``cdl_af_bow``, ``cdl_af_stern``): a flat plate's ~2."""
DRIFT_WIND = 60.0
"""Wind [m/s] at which the windage check takes the boat's drift: the anemometer observation's bound; gusts on
the strongest mean wind a reset accepts (30 m/s) stay below it."""
_ENVELOPE_GRID = np.array(np.meshgrid(*(np.linspace(-e, e, 5) for e in SPEED_ENVELOPE), indexing="ij")).reshape(3, -1)


def resolve_preset(value: Any, presets: dict[str, Any], cls: type, default: str, kind: str, argument: str) -> Any:
    """``value`` as a ``cls``: a name of ``presets``, an instance, or None (the ``default`` preset); anything
    else is a ``ValueError`` naming it (``kind``: what the presets are of; ``argument``: the keyword)."""
    if value is None:
        return presets[default]
    if isinstance(value, cls):
        return value
    names = ", ".join(presets)
    if isinstance(value, str):
        if value not in presets:
            raise ValueError(f"unknown {kind} preset {value!r}; choose one of {names} or pass a {cls.__name__}")
        return presets[value]
    raise ValueError(f"{argument} must be a preset name ({names}), a {cls.__name__} or None, "
                     f"got {type(value).__name__} {value!r}")


def _p(default: float, unit: str, source: str, *, positive: bool = False) -> Any:
    return field(default=default, metadata={"unit": unit, "source": source, "positive": positive})


@dataclass(frozen=True)
class BoatParams:
    """Parameters of one boat for the Fossen 3-DOF model with twin outboards and Blendermann wind.

    Field names follow the paper where it names the quantity (``m11`` ... ``KT``); units and sources are in
    each field's metadata. Construction validates: every value must be finite, and masses, densities,
    lengths, areas, limits and time constants positive; and the boat must be physical: M positive definite
    (Cholesky of its symmetric part), the diagonal damping terms (``Xu``, ``Yv``, ``Nr`` and the quadratic
    ``Xuu``, ``Yvv``, ``Nrr``) opposing the motion, ``rpm_max`` at most :data:`MAX_RPM` and above
    ``neutral_rpm``, full thrust within :data:`MAX_THRUST_ACCELERATION` and :data:`MAX_TOP_SPEED`, damping
    within :data:`MAX_DAMPING_RATE`. A bad value raises ``ValueError`` naming the field.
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
        self._check_physics()

    def _check_physics(self) -> None:
        """Limits that keep the model a boat (see the module constants); ``ValueError`` naming the field."""
        inertia = np.array([[self.m11, 0.0, 0.0], [0.0, self.m22, self.m23], [0.0, self.m32, self.m33]])
        try:
            # x^T M x > 0 for every velocity x: kinetic energy stays positive (M need not be symmetric).
            with np.errstate(all="ignore"):
                symmetric = 0.5 * inertia + 0.5 * inertia.T
            if not np.all(np.isfinite(np.linalg.cholesky(symmetric))):
                raise np.linalg.LinAlgError("overflow")
        except np.linalg.LinAlgError:
            raise ValueError(f"BoatParams.m23, m32: the inertia matrix M is not positive definite (its "
                             f"symmetric part has no Cholesky factor; m22={self.m22!r}, m33={self.m33!r}, "
                             f"m23={self.m23!r}, m32={self.m32!r})") from None
        for name in ("Xu", "Yv", "Nr"):
            if getattr(self, name) > 0:
                raise ValueError(f"BoatParams.{name} must be <= 0 (linear damping opposes the motion), got "
                                 f"{getattr(self, name)!r}")
        for name in ("Xuu", "Yvv", "Nrr"):
            if getattr(self, name) >= 0:
                raise ValueError(f"BoatParams.{name} must be < 0 (quadratic damping opposes the motion and "
                                 f"bounds the speed), got {getattr(self, name)!r}")
        if self.rpm_max > MAX_RPM:
            raise ValueError(f"BoatParams.rpm_max must be at most {MAX_RPM:g} RPM (no outboard turns faster), "
                             f"got {self.rpm_max!r}")
        if self.neutral_rpm >= self.rpm_max:
            raise ValueError(f"BoatParams.neutral_rpm ({self.neutral_rpm!r}) must be below rpm_max "
                             f"({self.rpm_max!r}), or the engines never engage")
        n = self.rpm_max / 60.0 / self.gear_ratio
        d2 = self.prop_diameter * self.prop_diameter
        thrust = 2.0 * self.rho * self.KT * d2 * d2 * n * n  # both engines, newtons
        if not thrust / self.m11 <= MAX_THRUST_ACCELERATION:  # (not <=: NaN fails too)
            raise ValueError(f"BoatParams.rpm_max: full thrust ({thrust:.4g} N from rpm_max, gear_ratio, "
                             f"prop_diameter, KT, rho) accelerates the boat (m11) at {thrust / self.m11:.4g} "
                             f"m/s^2, more than {MAX_THRUST_ACCELERATION:.3g} (2 g)")
        # Steady surge at full thrust: Xu u + Xuu u^2 + thrust = 0.
        top = (self.Xu + math.sqrt(self.Xu * self.Xu - 4.0 * self.Xuu * thrust)) / (-2.0 * self.Xuu)
        if not top <= MAX_TOP_SPEED:
            raise ValueError(f"BoatParams.rpm_max: full thrust (rpm_max, gear_ratio, prop_diameter, KT, rho) "
                             f"against the surge damping (Xu, Xuu) drives the boat at {top:.4g} m/s, beyond the "
                             f"{MAX_TOP_SPEED:g} m/s the model and the env's observation are built for")
        self._check_geometry()
        axes = (("m11", "Xu", "Xuu", SPEED_ENVELOPE[0]), ("m22", "Yv", "Yvv", SPEED_ENVELOPE[1]),
                ("m33", "Nr", "Nrr", SPEED_ENVELOPE[2]))
        for mass, linear, quadratic, speed in axes:
            rate = (abs(getattr(self, linear)) + 2.0 * abs(getattr(self, quadratic)) * speed) / getattr(self, mass)
            if not rate <= MAX_DAMPING_RATE:
                raise ValueError(f"BoatParams.{quadratic}, {linear}: damping per inertia ({mass}) of "
                                 f"{rate:.4g}/s at {speed:g} {'rad/s' if mass == 'm33' else 'm/s'}, more than "
                                 f"{MAX_DAMPING_RATE:g}/s: not a hull in water (and beyond what the simulator "
                                 f"integrates stably)")
        rate, (u, v, r) = self._fastest_rate()
        if not rate <= MAX_DAMPING_RATE:
            raise ValueError(f"BoatParams.m11, m22, m23, m32, m33 with the damping Xu, Xuu, Yv, Yvv, Yr, Nv, Nvv, "
                             f"Nr, Nrr: the velocity dynamics (inertia, Coriolis, damping) have a rate of {rate:.4g}/s at u={u:g} m/s, v={v:g} m/s, "
                             f"r={r:g} rad/s, more than {MAX_DAMPING_RATE:g}/s: not a hull in water (and beyond "
                             f"what the simulator integrates stably)")

    def _check_geometry(self) -> None:
        """Hull, engines and windage of a boat (``ValueError`` naming the field)."""
        within = (("loa", self.loa, MAX_LENGTH, f"at most {MAX_LENGTH:g} m (the world is 250 m)"),
                  ("beam", self.beam, self.loa, "at most loa"),
                  ("bow_offset", self.bow_offset, self.loa, "at most loa (the bow is on the hull)"),
                  ("lever_x", self.lever_x, self.loa, "at most loa (the engines are on the hull)"),
                  ("lever_y", abs(self.lever_y), 0.5 * self.beam, "within +-beam/2"),
                  ("windage_sL", abs(self.windage_sL), 0.5 * self.loa, "within +-loa/2"),
                  ("prop_diameter", self.prop_diameter, self.beam, "at most beam"),
                  ("azimuth_max", self.azimuth_max, 0.5 * math.pi, "at most pi/2 rad (thrust athwartships)"),
                  ("delta", abs(self.delta - 0.5), 0.5, "in [0, 1] (Blendermann's range; beyond it C_Y divides by 0)"),
                  *((name, getattr(self, name), MAX_DRAG_COEFFICIENT, f"at most {MAX_DRAG_COEFFICIENT:g}")
                    for name in ("cdt", "cdl_af_bow", "cdl_af_stern")))
        for name, value, bound, what in within:
            if not value <= bound:
                raise ValueError(f"BoatParams.{name} must be {what}, got {getattr(self, name)!r}")
        # The steady drift a DRIFT_WIND wind gives the boat against its quadratic damping, per axis, must stay
        # inside the speed envelope (a sail, not a hull, otherwise). Blendermann's |C_X| <= max C_Dl_AF, |C_Y|
        # <= C_Dt / (1 - delta/2) and |C_N| <= (|s_L| / L_oa + 0.18 pi/2) |C_Y| bound the loads.
        q = 0.5 * self.rho_air * DRIFT_WIND * DRIFT_WIND
        c_y = self.cdt / (1.0 - 0.5 * self.delta)
        loads = (("area_frontal, cdl_af_bow, cdl_af_stern, rho_air", "Xuu",
                  q * self.area_frontal * max(self.cdl_af_bow, self.cdl_af_stern), SPEED_ENVELOPE[0], "m/s"),
                 ("area_lateral, cdt, delta, rho_air", "Yvv", q * self.area_lateral * c_y, SPEED_ENVELOPE[1], "m/s"),
                 ("area_lateral, loa, windage_sL, cdt, delta, rho_air", "Nrr",
                  q * self.area_lateral * self.loa * (abs(self.windage_sL) / self.loa + 0.09 * math.pi) * c_y,
                  SPEED_ENVELOPE[2], "rad/s"))
        for names, damping, load, envelope, unit in loads:
            drift = math.sqrt(load / -getattr(self, damping))
            if not drift <= envelope:
                raise ValueError(f"BoatParams.{names}: a {DRIFT_WIND:g} m/s wind would drive the boat at {drift:.4g} "
                                 f"{unit} against {damping}, beyond {envelope:g} {unit}: a sail, not a hull")

    def _fastest_rate(self) -> tuple[float, tuple[float, float, float]]:
        """The largest eigenvalue modulus [1/s] of d(nu_dot)/d(nu) of the unforced model
        (:func:`atls_gym.dynamics.body_acceleration`) over the speed envelope, and where it is."""
        u, v, r = _ENVELOPE_GRID
        zero = np.zeros_like(u)
        # Rows: derivatives of f = -C(nu) nu - D(nu) nu (the forces of body_acceleration) by (u, v, r).
        df = np.array([
            [self.Xu + 2.0 * self.Xuu * np.abs(u), self.m22 * r, self.m22 * v + 2.0 * self.m23 * r],
            [-self.m11 * r, self.Yv + 2.0 * self.Yvv * np.abs(v) + zero, self.Yr - self.m11 * u],
            [(self.m11 - self.m22) * v - self.m23 * r, (self.m11 - self.m22) * u + self.Nv + 2.0 * self.Nvv * np.abs(v),
             self.Nr + 2.0 * self.Nrr * np.abs(r) - self.m23 * u],
        ]).transpose(2, 0, 1)
        inertia = np.array([[self.m11, 0.0, 0.0], [0.0, self.m22, self.m23], [0.0, self.m32, self.m33]])
        with np.errstate(all="ignore"):
            jacobian = np.linalg.solve(inertia, df)
        if not np.all(np.isfinite(jacobian)):  # overflowed: as fast as it gets
            return math.inf, (float(u[0]), float(v[0]), float(r[0]))
        rates = np.abs(np.linalg.eigvals(jacobian)).max(axis=1)
        k = int(np.argmax(rates))
        return float(rates[k]), (float(u[k]), float(v[k]), float(r[k]))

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
