"""Scenario presets and the draw of an episode's initial conditions.

A scenario says how an episode starts: where the boat is (distance and bearing from the docking point),
where it points (relative to pointing at the docking point), how fast it goes, and the wind. Presets:

* ``"paper"`` (default): like the paper's 40 trials (section VI): 50-120 m out, any initial heading
  (the paper's centre run starts heading away from the trailer), mean wind around 6 m/s from any
  direction, with gusts that never take it past 11 m/s (the paper's wind "does not exceed 11 [m/s]").
* ``"calm"``: 40-80 m out, roughly lined up, at most 1 m/s of steady wind. For learning and smoke tests.
* ``"strong"``: as ``"paper"`` but 8-15 m/s mean winds with stronger gusts and no limit, beyond the
  paper's tests.

All draws come from the generator passed in (the env's ``np_random``), in a fixed order, so a seed fixes
the episode. ``reset(options=...)`` overrides single draws (:data:`OPTION_KEYS`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .wind import CurrentModel, GustModel

__all__ = ["Scenario", "SCENARIOS", "OPTION_KEYS", "EpisodeStart", "sample_start", "get_scenario"]


@dataclass(frozen=True)
class Scenario:
    """Distributions of an episode's start. Distances in m, angles in rad, speeds in m/s.

    The wind mean speed is a normal draw clipped to ``wind_speed_range``; gusts never take the wind above
    ``wind_max_speed`` (nor below 0); the initial heading is the direction to the docking point plus a
    uniform offset in ``+-heading_offset``.
    """

    name: str
    distance: tuple[float, float] = (50.0, 120.0)
    bearing: float = math.radians(60.0)
    """Largest angle of the start position off the trailer axis, seen from the docking point."""
    heading_offset: float = math.pi
    speed: tuple[float, float] = (0.0, 1.5)
    wind_speed_mean: float = 6.0
    wind_speed_std: float = 2.0
    wind_speed_range: tuple[float, float] = (2.0, 11.0)
    wind_max_speed: float = math.inf
    """The site's largest wind [m/s], gusts included: gusts saturate there (a mean set above it by a reset
    option stands)."""
    gusts: GustModel | None = field(default_factory=GustModel)
    current: CurrentModel | None = None
    current_speed: tuple[float, float] = (0.0, 0.3)


SCENARIOS: dict[str, Scenario] = {
    "paper": Scenario("paper", wind_max_speed=11.0),
    "calm": Scenario("calm", distance=(40.0, 80.0), bearing=math.radians(30.0), heading_offset=math.radians(30.0),
                     speed=(0.0, 1.0), wind_speed_mean=0.5, wind_speed_std=0.5, wind_speed_range=(0.0, 1.0),
                     gusts=None),
    "strong": Scenario("strong", wind_speed_mean=11.0, wind_speed_std=2.0, wind_speed_range=(8.0, 15.0),
                       gusts=GustModel(speed_sigma=0.30, direction_sigma=math.radians(15.0))),
}

MAX_INITIAL_SPEED = 10.0
"""Largest |initial_speed| [m/s] a reset accepts: the observation's surge bound (the boat tops out near 4.1 at 2000 RPM)."""
MAX_START_DISTANCE = 250.0
"""Largest distance [m] of the initial CG from the docking point a reset accepts: the world's edge
(``TrailerParams.arena_radius``). Farther starts end out of bounds at once; a far one made the reward inf - inf."""
MAX_WIND_SPEED = 30.0
"""Largest mean wind speed [m/s] a reset accepts: Beaufort 11 (a violent storm) begins at 28.5 m/s; a 3-DOF model
without waves or heel says nothing about a boat beyond it (its gusts then reach the anemometer's 60 m/s)."""
MAX_CURRENT_SPEED = 3.0
"""Largest current speed [m/s] a reset accepts: a strong tidal stream (6 kn), within the boat's ~4 m/s."""

OPTION_KEYS = {
    "initial_pose": "(x, y, psi) of the CG in the trailer frame [m, m, rad], within 250 m of the docking point",
    "initial_speed": "initial surge speed [m/s], within +-10 (the observation's bound)",
    "wind_speed": "mean true wind speed [m/s], 0-30",
    "wind_from": "direction the mean wind blows from, trailer frame [rad]",
    "gusts": "bool: gusts on the mean wind (the scenario's gust model, or the default one)",
    "anemometer": "bool: the anemometer works (False: the paper's ablation, no wind in the observation)",
    "current": "(speed m/s, 0-3, set_angle rad) of a uniform current, or None for none",
}


def get_scenario(scenario: str | Scenario) -> Scenario:
    """A preset by name, or a :class:`Scenario` as is; an unknown name lists the presets."""
    if isinstance(scenario, Scenario):
        return scenario
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")
    return SCENARIOS[scenario]


@dataclass(frozen=True)
class EpisodeStart:
    """Everything an episode starts from (trailer frame; m, rad, m/s)."""

    pose: tuple[float, float, float]
    speed: float
    wind_speed: float
    wind_from: float
    gusts: GustModel | None
    anemometer: bool
    current: tuple[float, float] | None
    current_model: CurrentModel | None
    wind_max_speed: float = math.inf


def _finite(value: Any, name: str, shape: tuple[int, ...] = ()) -> np.ndarray:
    if isinstance(value, (bool, np.bool_)) or (isinstance(value, (tuple, list))
                                               and any(isinstance(v, (bool, np.bool_)) for v in value)):
        raise ValueError(f"reset option {name!r} must be numeric, not a bool, got {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"reset option {name!r} must be numeric, got {value!r}") from None
    if arr.shape != shape:
        raise ValueError(f"reset option {name!r} must have shape {shape}, got {arr.shape} ({value!r})")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"reset option {name!r} must be finite, got {value!r}")
    return arr


def _flag(value: Any, name: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"reset option {name!r} must be a bool, got {value!r}")
    return bool(value)


def sample_start(rng: np.random.Generator, scenario: Scenario, options: Mapping[str, Any] | None) -> EpisodeStart:
    """Draw an episode start from ``scenario``, with ``options`` (see :data:`OPTION_KEYS`) overriding.

    The draws are made in the same order whatever the options, so overriding one quantity leaves the
    others as the seed gives them.
    """
    if options is not None and not isinstance(options, Mapping):
        raise ValueError(f"reset options must be a dict or None, got {type(options).__name__} {options!r}")
    options = dict(options or {})
    unknown = sorted(set(options) - set(OPTION_KEYS))
    if unknown:
        raise ValueError(f"unknown reset option(s) {', '.join(map(repr, unknown))}; known: {', '.join(OPTION_KEYS)}")
    distance = rng.uniform(*scenario.distance)
    bearing = rng.uniform(-scenario.bearing, scenario.bearing)
    offset = rng.uniform(-scenario.heading_offset, scenario.heading_offset)
    speed = rng.uniform(*scenario.speed)
    lo, hi = scenario.wind_speed_range
    wind_speed = float(np.clip(rng.normal(scenario.wind_speed_mean, scenario.wind_speed_std), lo, hi))
    wind_from = rng.uniform(-math.pi, math.pi)
    current_speed = rng.uniform(*scenario.current_speed)
    current_set = rng.uniform(-math.pi, math.pi)

    x, y = -distance * math.cos(bearing), distance * math.sin(bearing)
    psi = math.atan2(-y, -x) + offset
    pose = (x, y, math.atan2(math.sin(psi), math.cos(psi)))
    if "initial_pose" in options:
        px, py, ppsi = (float(v) for v in _finite(options["initial_pose"], "initial_pose", (3,)))
        if math.hypot(px, py) > MAX_START_DISTANCE:
            raise ValueError(f"reset option 'initial_pose' must be within {MAX_START_DISTANCE:g} m of the docking "
                             f"point (the world's edge), got {options['initial_pose']!r}")
        pose = (px, py, ppsi)
    if "initial_speed" in options:
        speed = float(_finite(options["initial_speed"], "initial_speed"))
        if abs(speed) > MAX_INITIAL_SPEED:
            raise ValueError(f"reset option 'initial_speed' must be within +-{MAX_INITIAL_SPEED:g} m/s, got {speed!r}")
    if "wind_speed" in options:
        wind_speed = float(_finite(options["wind_speed"], "wind_speed"))
        if not 0 <= wind_speed <= MAX_WIND_SPEED:
            raise ValueError(f"reset option 'wind_speed' must be in [0, {MAX_WIND_SPEED:g}] m/s, got {wind_speed!r}")
    if "wind_from" in options:
        wind_from = float(_finite(options["wind_from"], "wind_from"))
    gusts = scenario.gusts
    if "gusts" in options:
        gusts = (scenario.gusts or GustModel()) if _flag(options["gusts"], "gusts") else None
    anemometer = _flag(options["anemometer"], "anemometer") if "anemometer" in options else True
    current: tuple[float, float] | None = (current_speed, current_set) if scenario.current else None
    current_model = scenario.current
    if "current" in options:
        if options["current"] is None:
            current, current_model = None, None
        else:
            cs, cset = (float(v) for v in _finite(options["current"], "current", (2,)))
            if not 0 <= cs <= MAX_CURRENT_SPEED:
                raise ValueError(f"reset option 'current' speed must be in [0, {MAX_CURRENT_SPEED:g}] m/s, got {cs!r}")
            current, current_model = (cs, cset), scenario.current or CurrentModel()
    return EpisodeStart(pose, speed, wind_speed, wind_from, gusts, anemometer, current, current_model,
                        scenario.wind_max_speed)
