"""``atls drive``: sensors -> localization -> agent -> the safe MABx link, live or against the env.

Live (the boat): NMEA 0183 GNSS/INS (GGA/RMC position and velocity, HDT heading) and the anemometer
(MWV) through :class:`~hardware.nmea.NmeaParser`; the AprilTag on the trailer through
:mod:`hardware.apriltag`; the state estimate from :func:`make_estimator` (one swappable choice); the
observation built exactly like the env's (:func:`observation`); the agent's action becomes a target of the
link, whose background stream shapes and sends it at 20 Hz (PROTOCOL.md). The site file gives the
trailer's position and the camera/tag geometry (:class:`Site`).

``--sim``: the env ``TrailerLoading-v0`` is the boat and its sensors. Each control step the action goes
through the link to the MABx (``atls mabx-sim``), and the env is stepped with what the MABx *outputs*
(read back from its STATUS and inverted through the calibration), so neutral after a watchdog, an
e-stop, the slew limits and the gear dwell all act on the simulated boat. The simulation runs in lock
step, as fast as the agent allows; between steps the link's keep-alive resends the last command.

Localization (live): :func:`make_estimator` is the one place it is chosen. By default it is the env's own
Kalman filter, :class:`atls_gym.localization.LocalizationFilter`, fed the live measurements
(:class:`KalmanEstimator`); where that module is not available, :class:`SimpleEstimator` (latest GNSS,
replaced by the heading-aided camera fix within the camera's range, as in the paper).
``--estimator module:Class`` swaps it.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import math
import os
import threading
import time
import tomllib
from dataclasses import dataclass
from typing import Any

import numpy as np

from .link import Link, LinkError
from .nmea import GnssFix, GroundVelocity, Heading, NmeaParser, WindReading
from .protocol import MabxState

__all__ = ["Site", "SensorState", "CameraFix", "SimpleEstimator", "KalmanEstimator", "make_estimator",
           "observation", "load_agent", "check_agent_spec", "check_args", "run_drive", "geodetic_to_trailer",
           "bearing_to_psi"]

# WGS84
_A = 6378137.0
_E2 = 6.69437999014e-3


# ---------------------------------------------------------------------------------------------- site
@dataclass(frozen=True)
class Site:
    """Where the trailer is and how the sensors sit on the boat (a TOML file, see ``site_example.toml``).

    :ivar lat_deg, lon_deg: the docking point (WGS84) - the trailer frame's origin (RTK-surveyed).
    :ivar docking_bearing_deg: compass bearing (clockwise from true north) of the trailer's x axis
        (pointing up the ramp).
    :ivar antenna: GNSS antenna position in the body frame [m] (x forward of the CG, y port).
    :ivar camera: :class:`~hardware.apriltag.CameraModel`, :ivar mounting: :class:`~hardware.apriltag.Mounting`.
    :ivar camera_max_range: camera fixes are used only with the tag closer than this [m].
    """

    lat_deg: float
    lon_deg: float
    docking_bearing_deg: float
    antenna: tuple[float, float] = (0.0, 0.0)
    gnss_baud: int = 115200
    wind_baud: int = 4800
    camera: Any = None
    mounting: Any = None
    camera_max_range: float = 30.0

    @classmethod
    def from_toml(cls, path: str) -> "Site":
        from .apriltag import CameraModel, Mounting, camera_to_body_rotation

        try:
            with open(path, "rb") as fh:
                d = tomllib.load(fh)
        except OSError as exc:
            raise ValueError(f"cannot read site file {path!r}: {exc}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"site file {path!r} is not valid TOML: {exc}") from exc

        def get(table: str, key: str, default: Any = None) -> Any:
            t = d.get(table, {})
            if key not in t:
                if default is None:
                    raise ValueError(f"{path}: missing [{table}] {key}")
                return default
            v = t[key]
            if isinstance(v, (int, float)) and not isinstance(v, bool) and not math.isfinite(v):
                raise ValueError(f"{path}: [{table}] {key} must be finite, got {v!r}")
            return v

        camera = mounting = None
        if "camera" in d:
            camera = CameraModel(fx=float(get("camera", "fx")), fy=float(get("camera", "fy")),
                                 cx=float(get("camera", "cx")), cy=float(get("camera", "cy")),
                                 width=int(get("camera", "width")), height=int(get("camera", "height")),
                                 dist=tuple(float(v) for v in get("camera", "dist", [0.0] * 5)))
            mounting = Mounting(
                camera_position=tuple(float(v) for v in get("camera", "position")),
                camera_rotation=tuple(map(tuple, camera_to_body_rotation(
                    math.radians(float(get("camera", "pitch_down_deg", 0.0)))))),
                tag_position=tuple(float(v) for v in get("tag", "position")),
                tag_size=float(get("tag", "size_m")), tag_id=int(get("tag", "id", 0)))
        return cls(lat_deg=float(get("trailer", "lat_deg")), lon_deg=float(get("trailer", "lon_deg")),
                   docking_bearing_deg=float(get("trailer", "docking_bearing_deg")),
                   antenna=tuple(float(v) for v in get("gnss", "antenna_position", [0.0, 0.0])),  # type: ignore
                   gnss_baud=int(get("gnss", "baud", 115200)), wind_baud=int(get("anemometer", "baud", 4800)),
                   camera=camera, mounting=mounting,
                   camera_max_range=float(get("camera", "max_range_m", 30.0)) if camera else 30.0)


def geodetic_to_trailer(lat_deg: float, lon_deg: float, site: Site) -> tuple[float, float]:
    """WGS84 position -> (x, y) [m] in the trailer frame (local tangent plane at the docking point).

    Meridian and prime-vertical radii at the site's latitude; the error of this flat-earth step is
    below 1 cm within 1 km.
    """
    phi = math.radians(site.lat_deg)
    s2 = math.sin(phi) ** 2
    m_rad = _A * (1 - _E2) / (1 - _E2 * s2) ** 1.5
    n_rad = _A / math.sqrt(1 - _E2 * s2)
    north = math.radians(lat_deg - site.lat_deg) * m_rad
    dlon = (lon_deg - site.lon_deg + 180.0) % 360.0 - 180.0
    east = math.radians(dlon) * n_rad * math.cos(phi)
    b = math.radians(site.docking_bearing_deg)
    # x along the docking bearing, y 90 deg to its left (counter-clockwise seen from above).
    return east * math.sin(b) + north * math.cos(b), -east * math.cos(b) + north * math.sin(b)


def bearing_to_psi(bearing: float, site: Site) -> float:
    """Compass bearing [rad, clockwise from north] -> heading psi [rad, CCW from the trailer x axis]."""
    a = math.radians(site.docking_bearing_deg) - bearing
    return math.atan2(math.sin(a), math.cos(a))


# ---------------------------------------------------------------------------------------------- estimate
@dataclass(frozen=True)
class CameraFix:
    """A tag detection from the bow camera at time ``t`` [s]."""

    t: float
    detection: Any  # hardware.apriltag.TagDetection


@dataclass
class SensorState:
    """The latest reading of each sensor, with the time [s, monotonic] it arrived, and the yaw rate
    [rad/s, CCW] from successive headings (low-passed over 0.5 s against heading jitter)."""

    fix: GnssFix | None = None
    velocity: GroundVelocity | None = None
    heading: Heading | None = None
    wind: WindReading | None = None
    camera: CameraFix | None = None
    yaw_rate: float = 0.0

    def update(self, reading: Any) -> None:
        if isinstance(reading, GnssFix):
            self.fix = reading
        elif isinstance(reading, GroundVelocity):
            self.velocity = reading
        elif isinstance(reading, Heading):
            prev = self.heading
            if prev is not None and reading.t > prev.t:
                # CCW positive, while a compass bearing grows clockwise.
                d = math.atan2(math.sin(prev.heading - reading.heading), math.cos(prev.heading - reading.heading))
                k = min(1.0, (reading.t - prev.t) / 0.5)
                self.yaw_rate += k * (d / (reading.t - prev.t) - self.yaw_rate)
            self.heading = reading
        elif isinstance(reading, WindReading):
            self.wind = reading
        elif isinstance(reading, CameraFix):
            self.camera = reading


def _cg_from_gnss(fix: GnssFix, psi: float, site: Site) -> tuple[float, float]:
    ax, ay = geodetic_to_trailer(fix.lat_deg, fix.lon_deg, site)
    c, s = math.cos(psi), math.sin(psi)
    return ax - (c * site.antenna[0] - s * site.antenna[1]), ay - (s * site.antenna[0] + c * site.antenna[1])


def _ground_velocity(vel: GroundVelocity, site: Site) -> tuple[float, float]:
    """Velocity over ground in the trailer frame [m/s]."""
    b = math.radians(site.docking_bearing_deg)
    ve, vn = vel.speed * math.sin(vel.course), vel.speed * math.cos(vel.course)
    return ve * math.sin(b) + vn * math.cos(b), -ve * math.cos(b) + vn * math.sin(b)


class SimpleEstimator:
    """Latest-reading localization (no filter): the fallback while no Kalman filter is available.

    Position: the heading-aided camera fix when fresher than 0.5 s (the tag within the camera's range),
    else GNSS with the antenna lever arm removed. Heading from HDT. Body velocities over ground from RMC
    speed and course (no current is known). Yaw rate from successive headings. Readings older than
    ``max_age`` [s] count as missing, and without a heading and a position there is no estimate.
    """

    def __init__(self, site: Site, params: Any = None, max_age: float = 1.0) -> None:
        self.site, self.max_age = site, max_age
        self.sensors = SensorState()

    def update(self, reading: Any) -> None:
        self.sensors.update(reading)

    def estimate(self, now: float) -> np.ndarray | None:
        """[x, y, psi, u, v, r] in the trailer frame (body velocities), or None."""
        sn, site = self.sensors, self.site
        if sn.heading is None or now - sn.heading.t > self.max_age:
            return None
        psi = bearing_to_psi(sn.heading.heading, site)
        if sn.camera is not None and now - sn.camera.t <= 0.5 and site.mounting is not None:
            from .apriltag import boat_pose

            x, y, _ = boat_pose(sn.camera.detection, site.mounting, heading=psi)
        elif sn.fix is not None and now - sn.fix.t <= self.max_age:
            x, y = _cg_from_gnss(sn.fix, psi, site)
        else:
            return None
        u = v = 0.0
        if sn.velocity is not None and now - sn.velocity.t <= self.max_age:
            vx, vy = _ground_velocity(sn.velocity, site)
            c, s = math.cos(psi), math.sin(psi)
            u, v = c * vx + s * vy, -s * vx + c * vy
        return np.array([x, y, psi, u, v, sn.yaw_rate])


class KalmanEstimator:
    """The env's localization filter (:class:`atls_gym.localization.LocalizationFilter`) on live data.

    GNSS fix + the latest heading -> ``update_gnss`` (CG pose, surveyed trailer frame); RMC velocity and
    the heading-derived yaw rate -> ``update_ins``; each tag detection -> ``update_camera`` (the tag
    ahead/to port of the camera and the trailer's heading relative to the boat).
    """

    def __init__(self, site: Site, params: Any) -> None:
        from atls_gym.localization import LocalizationFilter

        self.site = site
        self.filter = LocalizationFilter(params=params)
        self.sensors = SensorState()

    def update(self, reading: Any) -> None:
        self.sensors.update(reading)
        sn, site = self.sensors, self.site
        if isinstance(reading, GnssFix) and sn.heading is not None and abs(reading.t - sn.heading.t) <= 0.2:
            psi = bearing_to_psi(sn.heading.heading, site)
            x, y = _cg_from_gnss(reading, psi, site)
            self.filter.update_gnss(reading.t, x, y, psi)
        elif isinstance(reading, GroundVelocity):
            vx, vy = _ground_velocity(reading, site)
            self.filter.update_ins(reading.t, vx, vy, sn.yaw_rate)
        elif isinstance(reading, CameraFix) and site.mounting is not None:
            lon, lat, rel = _tag_relative(reading.detection, site.mounting)
            self.filter.update_camera(reading.t, lon, lat, rel)

    def estimate(self, now: float) -> np.ndarray | None:
        if not self.filter.initialized:
            return None
        return self.filter.estimate(max(now, self.filter.time or now))


def _tag_relative(det: Any, m: Any) -> tuple[float, float, float]:
    """(tag ahead [m], tag to port [m], trailer heading relative to the boat [rad]) from a detection."""
    R_body_cam = np.array(m.camera_rotation)
    v = R_body_cam @ det.t_cam_tag
    R_body_tr = R_body_cam @ det.R_cam_tag @ np.array(m.tag_rotation).T
    return float(v[0]), float(v[1]), math.atan2(R_body_tr[1, 0], R_body_tr[0, 0])


def make_estimator(site: Site, params: Any, spec: str | None = None) -> Any:
    """The live localization: ``spec`` (``module:Class``, called with (site, params)) or, by default, the
    env's Kalman filter when ``atls_gym.localization`` provides it, else :class:`SimpleEstimator`.
    The one place to swap localization for live drive."""
    if spec:
        return _import_attr(spec, "estimator")(site, params)
    try:
        return KalmanEstimator(site, params)
    except ImportError:
        return SimpleEstimator(site, params)


# ---------------------------------------------------------------------------------------------- observation
def observation(state: np.ndarray, rpm: float, azimuth: float, wind: tuple[float, float] | None,
                params: Any, trailer: Any) -> np.ndarray:
    """The env's observation (``atls_gym.layout.OBS``) from live data.

    :param state: [x, y, psi, u, v, r] estimate. :param rpm: [RPM] and :param azimuth: [rad]: what the
        joystick outputs (the engines' actual values are not measured live).
    :param wind: apparent wind (speed m/s, angle it comes from rad, CCW from the bow), or None (no
        anemometer: zeros, as the env does).
    """
    from atls_gym.layout import OBS, OBS_HIGH, OBS_LOW
    from atls_gym.trailer import in_loading_zone

    x, y, psi, u, v, r = (float(a) for a in state)
    zone = bool(in_loading_zone(x, y, psi, params, trailer))
    limit = min(trailer.zone_rpm_limit, params.rpm_max) if zone else params.rpm_max
    ws, wc, wsn = (0.0, 0.0, 0.0) if wind is None else (wind[0], math.cos(wind[1]), math.sin(wind[1]))
    values = dict(x=x, y=y, cos_psi=math.cos(psi), sin_psi=math.sin(psi), u=u, v=v, r=r, rpm=rpm / params.rpm_max,
                  azimuth=azimuth / params.azimuth_max, wind_speed=ws, cos_wind=wc, sin_wind=wsn,
                  rpm_limit=limit / params.rpm_max)
    obs = np.array([values[name] for name in OBS.names], dtype=np.float64)
    return np.clip(obs, OBS_LOW, OBS_HIGH).astype(np.float32)


# ---------------------------------------------------------------------------------------------- agent
def _import_attr(spec: str, what: str = "agent") -> Any:
    if ":" not in spec:
        raise ValueError(f"{what}: expected {'mpc or ' if what == 'agent' else ''}'module:attr' or 'file.py:attr', "
                         f"got {spec!r}")
    mod_name, attr = spec.rsplit(":", 1)
    if mod_name.endswith(".py"):
        if not os.path.exists(mod_name):
            raise ValueError(f"{what} file {mod_name!r} does not exist")
        mspec = importlib.util.spec_from_file_location(f"_atls_agent_{abs(hash(mod_name))}", mod_name)
        assert mspec is not None and mspec.loader is not None
        module = importlib.util.module_from_spec(mspec)
        mspec.loader.exec_module(module)
    else:
        try:
            module = importlib.import_module(mod_name)
        except ImportError as exc:
            raise ValueError(f"cannot import {what} module {mod_name!r}: {exc}") from exc
    if not hasattr(module, attr):
        raise ValueError(f"{mod_name!r} has no attribute {attr!r}")
    return getattr(module, attr)


def load_agent(spec: str, env: Any) -> Any:
    """``mpc`` (the paper's planner); ``ALGO:PATH``, a model saved by ``atls train`` (ALGO one of sac, td3,
    ppo, tqc; :func:`rl_agents.load_agent`, as ``atls evaluate`` loads it); or ``module:attr`` /
    ``file.py:attr``: a class or factory called with the env, returning an object with SB3's
    ``predict(obs) -> (action, state)``."""
    from atls_gym.evaluation.agents import make_agent

    if _registered(spec):
        return make_agent(spec, env)
    agent = _import_attr(spec)(env)
    if not callable(getattr(agent, "predict", None)):
        raise ValueError(f"agent {spec!r} has no predict(obs) method")
    return agent


def _registered(spec: str) -> bool:
    """Whether ``spec`` names a registered agent that may drive the boat (``mpc``, ``ALGO:PATH``; not
    ``random``); anything else is a ``module:attr`` spec."""
    from atls_gym.evaluation.agents import find_agent_kind

    kind = find_agent_kind(spec)
    return kind is not None and kind.live


def _action(agent: Any, obs: np.ndarray) -> np.ndarray:
    action, _ = agent.predict(obs, deterministic=True)
    a = np.asarray(action, dtype=float).reshape(-1)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        # A broken agent must not reach the wire; the caller e-stops.
        raise ValueError(f"agent returned an invalid action {action!r} (need 2 finite numbers)")
    return np.clip(a, -1.0, 1.0)


# ---------------------------------------------------------------------------------------------- run
def check_agent_spec(spec: str) -> None:
    """The errors :func:`load_agent` would raise for ``spec`` before it builds anything: an unknown agent, a
    model file that is not there, a missing extra, a ``module:attr`` that does not import or is not callable."""
    from atls_gym.evaluation.agents import check_agent

    if _registered(spec):
        check_agent(spec)
    elif not callable(_import_attr(spec)):
        raise ValueError(f"agent {spec!r} is not a class or factory")


def check_args(args: argparse.Namespace) -> None:
    """Refuse a bad or incomplete command line before anything is opened (``ValueError`` naming the option)."""
    from atls_gym.scenarios import get_scenario, sample_start

    from .cli import check_output_file

    if not args.sim:
        missing = [name for name in ("gnss", "wind", "site") if not getattr(args, name, None)]
        if missing:
            raise ValueError(f"live drive needs --{', --'.join(missing)} (or use --sim)")
        Site.from_toml(args.site)
    scenario = get_scenario(getattr(args, "scenario", "calm"))
    if getattr(args, "options", None):
        try:
            options = json.loads(args.options)
        except json.JSONDecodeError as exc:
            raise ValueError(f"--options is not valid JSON: {exc}") from None
        if not isinstance(options, dict):
            raise ValueError(f"--options must be a JSON object, got {args.options!r}")
        sample_start(np.random.default_rng(0), scenario, options)   # the env's own checks of reset options
    if args.max_steps < 1:
        raise ValueError(f"--max-steps must be >= 1, got {args.max_steps}")
    check_agent_spec(args.agent)
    if getattr(args, "estimator", None) and not callable(_import_attr(args.estimator, "estimator")):
        raise ValueError(f"--estimator {args.estimator!r} is not a class or factory")
    check_output_file(getattr(args, "log", None), "--log")


def run_drive(args: argparse.Namespace, link: Link) -> int:
    """Entry point of ``atls drive`` with an open link; returns the exit status (0 = loaded / arrived)."""
    check_args(args)
    return _drive_sim(args, link) if args.sim else _drive_live(args, link)


def _make_env(args: argparse.Namespace) -> Any:
    import gymnasium as gym

    import atls_gym  # noqa: F401  (registers TrailerLoading-v0)

    return gym.make("TrailerLoading-v0", scenario=getattr(args, "scenario", "calm"))


def _drive_sim(args: argparse.Namespace, link: Link) -> int:
    options = json.loads(args.options) if args.options else None
    env = _make_env(args)
    params = env.unwrapped.params
    agent = load_agent(args.agent, env)
    # One throw-away step first: the env's kernels compile on first use (seconds), which must not happen
    # while the MABx is armed. The reset with the same seed then starts the real episode afresh.
    env.reset(seed=args.seed, options=options)
    env.step(np.zeros(2, dtype=np.float32))
    obs, info = env.reset(seed=args.seed, options=options)
    link.arm(allow_reset=args.reset)
    link.start_stream("repeat")
    cal = link.calibration
    steps, terminated, truncated = 0, False, False
    t_wall = time.monotonic()
    try:
        while not (terminated or truncated) and steps < args.max_steps:
            try:
                a = _action(agent, obs)
            except ValueError:
                link.estop(reason=3)
                raise
            sent = link.step(env.unwrapped.dt, target=(a[0] * params.rpm_max, a[1] * params.azimuth_max))
            st = link.wait_status(lambda s: link.acknowledges(s, sent.frame.seq), 1.0)
            link.check_stream()
            link.raise_if_rejected()
            if st is None:
                raise LinkError("no STATUS from the MABx within 1 s of a command")
            if st.state != MabxState.ARMED:
                raise LinkError(f"the MABx left ARMED: {MabxState(st.state).name}")
            # The boat gets what the MABx outputs, not what the agent asked for.
            rpm, az = cal.from_axes(st.throttle_mv, st.steer_mv)
            applied = np.clip([rpm / params.rpm_max, az / params.azimuth_max], -1.0, 1.0)
            obs, _, terminated, truncated, info = env.step(applied.astype(np.float32))
            steps += 1
            if link.log is not None:
                link.log.message("/drive/step", {
                    "mono": link.clock(), "step": steps, "action": a.tolist(), "applied": applied.tolist(),
                    "seq": sent.frame.seq, "true_state": np.asarray(info["true_state"]).tolist(),
                    "estimated_state": np.asarray(info["estimated_state"]).tolist()})
    finally:
        link.stop_stream()
    if not link.estopped:
        link.send_neutral()
        if link.disarm() is None:
            raise LinkError(f"the MABx did not answer the DISARM within {link.timing.arm_timeout_s} s")
    summary = {"steps": steps, "is_success": bool(info.get("is_success", False)),
               "failure_reason": info.get("failure_reason"), "truncated": bool(truncated),
               "wall_s": round(time.monotonic() - t_wall, 3)}
    print(json.dumps(summary), flush=True)
    link.event("drive_end", **summary)
    return 0 if summary["is_success"] else 1


class _Camera:
    """Background capture + tag detection at the camera's own rate (the paper's: 6.9 FPS)."""

    def __init__(self, index: int, site: Site, estimator: Any, lock: threading.Lock) -> None:
        import cv2

        self._cap = cv2.VideoCapture(index)
        if not self._cap.isOpened():
            raise ValueError(f"cannot open camera {index}")
        self._site, self._estimator, self._lock = site, estimator, lock
        self._stop = threading.Event()
        self.frames = self.detections = 0
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from .apriltag import detect_tags

        site = self._site
        while not self._stop.is_set():
            ok, frame = self._cap.read()
            if not ok:
                time.sleep(0.05)
                continue
            t = time.monotonic()  # exposure time ~ read time at 6.9 FPS; good to a frame
            self.frames += 1
            dets = [d for d in detect_tags(frame, site.camera, site.mounting.tag_size)
                    if d.tag_id == site.mounting.tag_id
                    and float(np.linalg.norm(d.t_cam_tag)) <= site.camera_max_range]
            if dets:
                self.detections += 1
                with self._lock:
                    self._estimator.update(CameraFix(t, dets[0]))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._cap.release()


def _drive_live(args: argparse.Namespace, link: Link) -> int:
    from atls_gym.trailer import docking_errors

    from .transport import SerialTransport, TransportError

    site = Site.from_toml(args.site)
    env = _make_env(args)  # for the agent's boat and trailer parameters; never stepped
    params, trailer = env.unwrapped.params, env.unwrapped.trailer
    estimator = make_estimator(site, params, getattr(args, "estimator", None))
    agent = load_agent(args.agent, env)
    try:
        gnss = SerialTransport(args.gnss, baudrate=site.gnss_baud)
        wind = SerialTransport(args.wind, baudrate=site.wind_baud)
    except TransportError as exc:
        raise ValueError(str(exc)) from None
    parsers = {"gnss": NmeaParser(), "wind": NmeaParser()}
    lock = threading.Lock()
    camera = _Camera(args.camera, site, estimator, lock) if args.camera is not None and site.camera else None
    w: WindReading | None = None
    link.arm(allow_reset=args.reset)
    link.start_stream("shape")
    period = 0.1  # the paper's 10 Hz system rate
    next_t = time.monotonic()
    steps = 0
    try:
        while steps < args.max_steps:
            now = time.monotonic()
            for name, port in (("gnss", gnss), ("wind", wind)):
                for reading in parsers[name].feed(port.read(0.0), now):
                    with lock:
                        estimator.update(reading)
                        if isinstance(reading, WindReading):
                            w = reading
            with lock:
                state = estimator.estimate(now)
            link.check_stream()
            link.raise_if_rejected()
            st = link.status
            mabx = link.mabx_state()
            if st is None or mabx is None:
                raise LinkError(f"no STATUS from the MABx for {link.timing.peer_timeout_s} s: the MABx is lost")
            if mabx != MabxState.ARMED:
                raise LinkError(f"the MABx is not ARMED: {mabx.name}")
            if state is None:
                link.set_target(0.0, 0.0)  # no fix: hold neutral
            else:
                rpm, az = link.calibration.from_axes(st.throttle_mv, st.steer_mv)
                wind_obs = (w.speed, w.angle) if (w is not None and w.relative and now - w.t < 1.0) else None
                try:
                    a = _action(agent, observation(state, rpm, az, wind_obs, params, trailer))
                except ValueError:
                    link.estop(reason=3)
                    raise
                link.set_target(a[0] * params.rpm_max, a[1] * params.azimuth_max)
                bow_x = docking_errors(state[0], state[1], state[2], params)[0]
                if bow_x >= -trailer.longitudinal_tolerance:
                    break  # at the winch stop
            if link.log is not None and steps % 10 == 0:
                link.log.message("/drive/sensors", {"mono": now, "gnss": parsers["gnss"].counters(),
                                                    "wind": parsers["wind"].counters(),
                                                    "state": None if state is None else state.tolist()})
            steps += 1
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
    finally:
        link.stop_stream()
        if camera is not None:
            camera.close()
        gnss.close()
        wind.close()
    link.send_neutral()
    if link.disarm() is None:
        raise LinkError(f"the MABx did not answer the DISARM within {link.timing.arm_timeout_s} s")
    print(json.dumps({"steps": steps, "gnss": parsers["gnss"].counters(), "wind": parsers["wind"].counters()}))
    return 0
