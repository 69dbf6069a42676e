"""Recorded episodes: what ``atls evaluate --record`` writes and ``atls replay`` sends to the boat.

Format ``atls-episode`` version 1, JSON Lines (UTF-8, one JSON object per line):

1. Header: ``{"format": "atls-episode", "version": 1, "boat": str, "control_rate_hz": float,
   "rpm_max": float, "azimuth_max": float, "meta": {...}}`` - ``rpm_max`` [RPM] and ``azimuth_max``
   [rad] are the boat's action scaling (:class:`~atls_gym.params.BoatParams`); ``meta`` is free-form
   (env id, seed, scenario, agent...).
2. One line per control step: ``{"t": s, "action": [a0, a1], "rpm": RPM, "azimuth_rad": rad,
   "state_estimate": [x, y, psi, u, v, r]}`` - ``t`` [s] from the start of the episode (monotonic,
   strictly increasing, starting at >= 0); ``action`` the env action in [-1, 1]; ``rpm`` = a0 * rpm_max
   (negative = reverse) and ``azimuth_rad`` = a1 * azimuth_max, the command the action stands for;
   ``state_estimate`` the estimated state the agent acted on, in the trailer frame (origin at the docking
   point, x up the ramp, y left, psi CCW [rad]; u, v [m/s], r [rad/s] in the body frame).
3. Footer: ``{"end": true, "steps": N, "outcome": {...}}`` - ``steps`` must equal the number of step
   lines, so a truncated copy is recognised; ``outcome`` is free-form (is_success, failure_reason...).

:class:`EpisodeWriter` writes to a temporary file and renames it into place on :meth:`~EpisodeWriter.close`,
so a crash never leaves half a file under the final name. :func:`read_episode` validates the whole
file before returning anything; the first problem raises :class:`RecordError` naming the line and field.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

__all__ = ["FORMAT", "VERSION", "RecordError", "Episode", "EpisodeWriter", "read_episode"]

FORMAT = "atls-episode"
VERSION = 1
_CONSISTENCY_TOL = 1e-6  # relative: rpm and azimuth_rad must be the action times the scaling


class RecordError(ValueError):
    """A recorded episode is invalid; the message names the file, line and field."""


@dataclass(frozen=True)
class Episode:
    """A validated recorded episode; arrays have one row per control step."""

    boat: str
    control_rate_hz: float
    rpm_max: float
    azimuth_max: float
    t: np.ndarray               # (N,) s from episode start
    action: np.ndarray          # (N, 2) in [-1, 1]
    rpm: np.ndarray             # (N,) RPM
    azimuth: np.ndarray         # (N,) rad
    state_estimate: np.ndarray  # (N, 6) [x, y, psi, u, v, r]
    meta: dict[str, Any] = field(default_factory=dict)
    outcome: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)


def _finite_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _vector(value: Any, n: int) -> bool:
    return isinstance(value, list) and len(value) == n and all(_finite_number(v) for v in value)


def _check_header(h: Any, where: str) -> dict[str, Any]:
    if not isinstance(h, dict):
        raise RecordError(f"{where}: the header must be a JSON object")
    if h.get("format") != FORMAT:
        raise RecordError(f"{where}: field 'format' must be {FORMAT!r}, got {h.get('format')!r}")
    if type(h.get("version")) is not int or h.get("version") != VERSION:   # (True == 1 in Python)
        raise RecordError(f"{where}: field 'version' must be {VERSION}, got {h.get('version')!r} "
                          f"(this reader knows version {VERSION} only)")
    if not isinstance(h.get("boat"), str):
        raise RecordError(f"{where}: field 'boat' must be a string, got {h.get('boat')!r}")
    for key in ("control_rate_hz", "rpm_max", "azimuth_max"):
        if not (_finite_number(h.get(key)) and h[key] > 0):
            raise RecordError(f"{where}: field {key!r} must be a positive number, got {h.get(key)!r}")
    if not isinstance(h.get("meta", {}), dict):
        raise RecordError(f"{where}: field 'meta' must be an object, got {h.get('meta')!r}")
    extra = set(h) - {"format", "version", "boat", "control_rate_hz", "rpm_max", "azimuth_max", "meta"}
    if extra:
        raise RecordError(f"{where}: unknown header field(s) {', '.join(sorted(extra))}")
    return h


def _check_step(s: Any, where: str, rpm_max: float, azimuth_max: float, t_prev: float | None) -> None:
    if not isinstance(s, dict):
        raise RecordError(f"{where}: a step must be a JSON object")
    extra = set(s) - {"t", "action", "rpm", "azimuth_rad", "state_estimate"}
    if extra:
        raise RecordError(f"{where}: unknown step field(s) {', '.join(sorted(extra))}")
    t = s.get("t")
    if not _finite_number(t):
        raise RecordError(f"{where}: field 't' must be a finite number of seconds, got {t!r}")
    if t_prev is None and t < 0:
        raise RecordError(f"{where}: field 't' must start at >= 0 s, got {t!r}")
    if t_prev is not None and not t > t_prev:
        raise RecordError(f"{where}: field 't' must increase strictly, got {t!r} after {t_prev!r}")
    a = s.get("action")
    if not _vector(a, 2):
        raise RecordError(f"{where}: field 'action' must be 2 finite numbers, got {a!r}")
    if not all(-1.0 <= v <= 1.0 for v in a):
        raise RecordError(f"{where}: field 'action' must lie in [-1, 1], got {a!r}")
    for key, value, scale in (("rpm", s.get("rpm"), rpm_max), ("azimuth_rad", s.get("azimuth_rad"), azimuth_max)):
        if not _finite_number(value):
            raise RecordError(f"{where}: field {key!r} must be a finite number, got {value!r}")
        expected = (a[0] if key == "rpm" else a[1]) * scale
        if abs(value - expected) > _CONSISTENCY_TOL * scale:
            raise RecordError(f"{where}: field {key!r} = {value!r} disagrees with the action "
                              f"({expected!r} expected from the header's scaling)")
    if not _vector(s.get("state_estimate"), 6):
        raise RecordError(f"{where}: field 'state_estimate' must be 6 finite numbers [x, y, psi, u, v, r], "
                          f"got {s.get('state_estimate')!r}")


def read_episode(path: str | os.PathLike[str]) -> Episode:
    """Read and validate a recorded episode (the whole file, before anything is returned).

    :raises RecordError: unreadable file, bad JSON, a bad header, step or footer (naming line and field),
        no steps, or a missing/contradicting footer (a truncated file).
    """
    name = os.fspath(path)
    try:
        with open(name, "r", encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordError(f"cannot read episode file {name!r}: {exc}") from exc
    if not lines:
        raise RecordError(f"{name}: empty file (no header)")
    parsed: list[Any] = []
    for i, line in enumerate(lines, start=1):
        try:
            parsed.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise RecordError(f"{name}:{i}: not valid JSON: {exc}") from None
    header = _check_header(parsed[0], f"{name}:1")
    rpm_max, az_max = float(header["rpm_max"]), float(header["azimuth_max"])
    last = parsed[-1]
    if not (isinstance(last, dict) and last.get("end") is True):
        raise RecordError(f"{name}:{len(lines)}: missing footer {{\"end\": true, ...}}: the file is truncated")
    steps = parsed[1:-1]
    t_prev: float | None = None
    for i, s in enumerate(steps, start=2):
        if isinstance(s, dict) and "end" in s:
            raise RecordError(f"{name}:{i}: footer before the last line")
        _check_step(s, f"{name}:{i}", rpm_max, az_max, t_prev)
        t_prev = s["t"]
    extra = set(last) - {"end", "steps", "outcome"}
    if extra:
        raise RecordError(f"{name}:{len(lines)}: unknown footer field(s) {', '.join(sorted(extra))}")
    if type(last.get("steps")) is not int or last.get("steps") != len(steps):
        raise RecordError(f"{name}:{len(lines)}: field 'steps' = {last.get('steps')!r} but the file has "
                          f"{len(steps)} step lines: the file is truncated or edited")
    if not steps:
        raise RecordError(f"{name}: no steps")
    outcome = last.get("outcome", {})
    if not isinstance(outcome, dict):
        raise RecordError(f"{name}:{len(lines)}: field 'outcome' must be an object, got {outcome!r}")
    return Episode(boat=header["boat"], control_rate_hz=float(header["control_rate_hz"]), rpm_max=rpm_max,
                   azimuth_max=az_max,
                   t=np.array([s["t"] for s in steps], dtype=float),
                   action=np.array([s["action"] for s in steps], dtype=float),
                   rpm=np.array([s["rpm"] for s in steps], dtype=float),
                   azimuth=np.array([s["azimuth_rad"] for s in steps], dtype=float),
                   state_estimate=np.array([s["state_estimate"] for s in steps], dtype=float),
                   meta=dict(header.get("meta", {})), outcome=dict(outcome))


class EpisodeWriter:
    """Write one episode; use as a context manager (an exception discards the file).

    :param boat: boat name (``BoatParams.name``). :param control_rate_hz: env control rate [Hz].
    :param rpm_max: [RPM] and :param azimuth_max: [rad]: the action scaling (``BoatParams``).
    :param meta: free-form JSON-serialisable header data (env id, seed, agent...).

    Example::

        with EpisodeWriter(path, boat=p.name, control_rate_hz=10.0, rpm_max=p.rpm_max,
                           azimuth_max=p.azimuth_max) as rec:
            rec.step(t, action, info["estimated_state"])
            rec.set_outcome({"is_success": True})
    """

    def __init__(self, path: str | os.PathLike[str], *, boat: str, control_rate_hz: float, rpm_max: float,
                 azimuth_max: float, meta: dict[str, Any] | None = None) -> None:
        self.path = os.fspath(path)
        header = {"format": FORMAT, "version": VERSION, "boat": boat, "control_rate_hz": control_rate_hz,
                  "rpm_max": rpm_max, "azimuth_max": azimuth_max, "meta": dict(meta or {})}
        _check_header(header, "EpisodeWriter")
        self._rpm_max, self._az_max = float(rpm_max), float(azimuth_max)
        self._tmp = f"{self.path}.tmp-{os.getpid()}"
        self._fh = open(self._tmp, "w", encoding="utf-8")
        self._fh.write(json.dumps(header, allow_nan=False) + "\n")
        self._steps = 0
        self._t_prev: float | None = None
        self._outcome: dict[str, Any] = {}
        self._closed = False

    def step(self, t: float, action: Sequence[float] | np.ndarray,
             state_estimate: Sequence[float] | np.ndarray) -> None:
        """Append one control step: ``t`` [s], the env ``action`` (clipped to [-1, 1] as the env does),
        and the estimated state [x, y, psi, u, v, r]. A bad value raises :class:`RecordError` and writes
        nothing."""
        a = [float(v) for v in np.asarray(action, dtype=float).reshape(-1)]
        if len(a) == 2 and all(math.isfinite(v) for v in a):
            a = [min(max(v, -1.0), 1.0) for v in a]
        s = {"t": float(t), "action": a, "rpm": a[0] * self._rpm_max if len(a) == 2 else None,
             "azimuth_rad": a[1] * self._az_max if len(a) == 2 else None,
             "state_estimate": [float(v) for v in np.asarray(state_estimate, dtype=float).reshape(-1)]}
        _check_step(s, f"EpisodeWriter step {self._steps}", self._rpm_max, self._az_max, self._t_prev)
        self._fh.write(json.dumps(s, allow_nan=False) + "\n")
        self._steps += 1
        self._t_prev = s["t"]

    def set_outcome(self, outcome: dict[str, Any]) -> None:
        """Free-form outcome for the footer (must be JSON-serialisable)."""
        json.dumps(outcome, allow_nan=False)
        self._outcome = dict(outcome)

    def close(self) -> None:
        """Write the footer, flush to disk and rename into place."""
        if self._closed:
            return
        if self._steps == 0:
            self.discard()
            raise RecordError(f"EpisodeWriter({self.path!r}): no steps were written")
        self._fh.write(json.dumps({"end": True, "steps": self._steps, "outcome": self._outcome},
                                  allow_nan=False) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self._fh.close()
        os.replace(self._tmp, self.path)
        self._closed = True

    def discard(self) -> None:
        """Drop the episode: nothing appears under the final name."""
        if self._closed:
            return
        self._fh.close()
        try:
            os.unlink(self._tmp)
        except FileNotFoundError:
            pass
        self._closed = True

    def __enter__(self) -> "EpisodeWriter":
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.discard()
