"""Localization accuracy on approaches to the trailer, binned by range like the paper's Table II, and its Fig. 7.

    python benchmarks/localization.py [--episodes 200] [--seed 0] [--scenario paper] [--sensors paper]
                                      [--out docs/localization.png] [--planner-episodes 0]

Boats start as the scenario draws them and are steered onto the trailer by a simple line-of-sight
controller that reads the *true* state, so every configuration sees the same trajectories and only the
estimate differs (the sensors never act on the physics). The estimate of ``localization="kf"`` (and the
raw measurements, ``"raw"``) is compared with the truth two ways, as mean absolute errors per range bin
(0-5, 5-10, 10-23, 23-36 and 36-60 m from the bow to the docking point; the first three make Table II's
0-23 m):

* **ego frame**, the way the paper's Fig. 7 does: the docking point seen from the bow, longitudinal
  (along the boat's heading) and lateral target distance, and the trailer's relative heading;
* **trailer frame**, what the planner steers in: the bow's position along and across the trailer axis,
  and the heading. The estimate turned about the tag by a heading error leaves the docking point where
  the bow sees it (the ego frame) while the boat's pose in the trailer frame is off by the range times
  that error: the ego-frame figures alone hide it.

Targets (issue 25), for the filter: every component's ego-frame error falls monotonically toward the
trailer bin by bin; the 0-23 m means are within 25 % of the paper's measured 0.58 m longitudinal, 0.26 m
lateral and 2.3 deg heading; every bin within Table II (heading 3 deg; lateral 0.37 / 1.33 / 2.90 m;
longitudinal 0.67 / 2.14 / 3.58 m for 0-23 / 23-36 / 36+ m); the 0-5 m bin at most half the 0-23 m mean
in every component. The plot follows the paper's camera-vs-RTK figure for one approach (truth, camera
detections, filter) and adds the binned errors over all approaches.

The last table says what the filter's errors mean for docking: on approaches that start lined up 70 m
out, how far across the axis the estimate puts the bow when it reaches the trailer's mouth, and on what
share of them that is within the guide-ons' clearance (0.30 m): roughly the most a planner that tracks
the estimate exactly can load on the first attempt. ``--planner-episodes N`` also runs the paper's
planner (``mpc_agent.MPCAgent``) N episodes per scenario ("calm" and "paper") with ``localization="kf"``
and ``"truth"`` on the same seeds and prints the success rates with Wilson 95 % intervals (slow).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from typing import Any

import numpy as np
from gymnasium.utils import seeding

from atls_gym.localization import FilterParams, ego_frame_errors
from atls_gym.params import PREMIER_INTRIGUE, BoatParams
from atls_gym.scenarios import get_scenario, sample_start
from atls_gym.sensors import SENSOR_PRESETS, SensorParams, resolve_sensors, tag_in_camera_frame
from atls_gym.layout import REPORT
from atls_gym.simulator import BoatSimulator
from atls_gym.trailer import RUNNING, TrailerParams

BINS = ((0.0, 5.0), (5.0, 10.0), (10.0, 23.0), (23.0, 36.0), (36.0, 60.0))
BIN_NAMES = ("0-5 m", "5-10 m", "10-23 m", "23-36 m", "36-60 m")
NEAR = (0.0, 23.0)
"""Table II's first bin, where the paper measured its accuracy."""
_TABLE_II_BINS = {"heading_deg": (3.0, 3.0, 3.0), "lateral_m": (0.37, 1.33, 2.90), "longitudinal_m": (0.67, 2.14, 3.58)}
TABLE_II = {key: (v[0], v[0], v[0], v[1], v[2]) for key, v in _TABLE_II_BINS.items()}
"""Table II's bounds (0-23 / 23-36 / 36+ m) per bin of :data:`BINS`."""
PAPER_0_23 = {"longitudinal_m": 0.58, "lateral_m": 0.26, "heading_deg": 2.3}
TOLERANCE = 0.25
KEYS = (("longitudinal_m", "longitudinal [m]"), ("lateral_m", "lateral [m]"), ("heading_deg", "heading [deg]"))


def line_of_sight_action(state: np.ndarray, params: BoatParams, track_course: bool = False) -> np.ndarray:
    """Normalised actions (N, 2) that steer boats with true states ``state`` (N, 6) onto the trailer.

    Line-of-sight guidance of the bow onto the trailer axis (y = 0) with a lookahead that shrinks as the
    bow closes in; 1200 RPM far out, 650 (the loading-zone cap) within 30 m. Positive azimuth turns the
    boat clockwise, hence the signs. ``track_course`` steers the course through the water (heading plus
    drift angle) instead of the heading, so a boat crabs into a cross wind and stays on the axis.
    """
    x, y, psi, r = state[:, 0], state[:, 1], state[:, 2], state[:, 5]
    bx = x + params.bow_offset * np.cos(psi)
    by = y + params.bow_offset * np.sin(psi)
    lookahead = np.clip(0.8 * np.abs(bx), 12.0, 50.0)
    psi_d = np.arctan2(-by, lookahead)
    course = psi + np.arctan2(state[:, 4], np.maximum(state[:, 3], 0.3)) if track_course else psi
    err = np.arctan2(np.sin(psi_d - course), np.cos(psi_d - course))
    azimuth = np.clip(-2.5 * err + 4.0 * r, -1.0, 1.0)
    rpm = np.where(np.hypot(bx, by) > 30.0, 0.6, 0.33)
    return np.stack([rpm, azimuth], axis=1)


def run_approaches(episodes: int, seed: int, scenario: str, sensors: SensorParams | None = None,
                   modes: tuple[str, ...] = ("kf", "raw"), max_steps: int = 2000,
                   filter_params: FilterParams | None = None, options: dict[str, Any] | None = None,
                   track_course: bool = False, hold: tuple[float, float] | None = None) -> dict[str, Any]:
    """Run ``episodes`` approaches (episode i seeded ``seed + i``) once per localization mode, in lock step.

    ``options`` override the scenario's start as the env's reset options do (e.g. ``initial_pose``);
    ``track_course`` is passed to :func:`line_of_sight_action`. ``hold`` ``(x, seconds)``: once its true
    bow passes ``x`` [m] (trailer frame), each boat brakes astern at the loading zone's 650 RPM and stays
    stopped (astern or ahead against any surge beyond 0.05-0.1 m/s, neutral between) for ``seconds``, then
    goes on: what waiting off the mouth does to the estimate. (Idling in neutral instead does not stop a
    boat at 1.3 m/s before it reaches the mouth.)

    Returns per-step arrays over the boats until each one's episode ends: ``true`` (T, N, 6), one
    estimate per mode (T, N, 6), the camera's ``detected`` flags and ``camera`` detections (T, N, 3),
    and ``alive`` (T, N), the mask of steps inside an episode.
    """
    params, trailer = PREMIER_INTRIGUE, TrailerParams()
    sensors = sensors or SensorParams()
    sims = {m: BoatSimulator(episodes, params, trailer, sensors, localization=m, filter_params=filter_params)
            for m in modes}
    scen = get_scenario(scenario)
    # Boat i of every mode draws from its own generator seeded seed + i, as a single env reset with that
    # seed would: the same start, sensor errors and noise in every mode.
    rngs = {m: [seeding.np_random(seed + i)[0] for i in range(episodes)] for m in modes}
    for m, sim in sims.items():
        for i, rng in enumerate(rngs[m]):
            sim.reset_boat(i, rng, sample_start(rng, scen, options))
    first = sims[modes[0]]
    true, est, detected, camera, alive = [], {m: [] for m in modes}, [], [], []
    live = np.ones(episodes, dtype=bool)
    held = np.zeros(episodes, dtype=int)
    for _ in range(max_steps + 1):
        rep = first.report
        true.append(rep[:, REPORT["true_state"]].copy())
        for m in modes:
            est[m].append(sims[m].report[:, REPORT["estimated_state"]].copy())
        detected.append(rep[:, REPORT["camera_detected"]] > 0.5)
        camera.append(rep[:, REPORT["camera"]].copy())
        alive.append(live.copy())
        live &= rep[:, REPORT["status"]] == RUNNING
        if not live.any():
            break
        action = line_of_sight_action(rep[:, REPORT["true_state"]], params, track_course)
        if hold is not None:
            t = rep[:, REPORT["true_state"]]
            holding = (t[:, 0] + params.bow_offset * np.cos(t[:, 2]) >= hold[0]) & (held < round(hold[1] / first.dt))
            u, astern = t[holding, 3], trailer.zone_rpm_limit / params.rpm_max
            action[holding, 0] = np.where(u > 0.05, -astern, np.where(u < -0.1, astern, 0.0))
            held += holding & (np.abs(t[:, 3]) < 0.15)      # the time counts once the boat is stopped
        for m, sim in sims.items():
            sim.boats["active"] = live
            sim.actions[:] = action
            sim.step(rngs[m])
    out: dict[str, Any] = {"true": np.array(true), "detected": np.array(detected), "camera": np.array(camera),
                           "alive": np.array(alive), "params": params}
    for m in modes:
        out[m] = np.array(est[m])
    return out


def ego_errors(estimate: np.ndarray, true: np.ndarray, params: BoatParams) -> dict[str, np.ndarray]:
    """The paper's Fig. 7 errors of ``estimate`` against ``true`` (arrays (..., 6)); see
    :func:`atls_gym.localization.ego_frame_errors`."""
    lon, lat, head, dist = ego_frame_errors(estimate[..., 0], estimate[..., 1], estimate[..., 2],
                                            true[..., 0], true[..., 1], true[..., 2], params)
    return {"longitudinal_m": lon, "lateral_m": lat, "heading_deg": np.degrees(head), "distance": dist}


def trailer_errors(estimate: np.ndarray, true: np.ndarray, params: BoatParams) -> dict[str, np.ndarray]:
    """Errors of ``estimate`` against ``true`` (arrays (..., 6)) in the trailer frame, where the planner
    steers: the bow's position along (``longitudinal_m``) and across (``lateral_m``) the trailer axis, and
    the heading (``heading_deg``); ``distance`` is the true bow's range to the docking point, as in
    :func:`ego_errors`."""
    L = params.bow_offset
    ex, ey, ep = estimate[..., 0] + L * np.cos(estimate[..., 2]), estimate[..., 1] + L * np.sin(estimate[..., 2]), \
        estimate[..., 2]
    tx, ty, tp = true[..., 0] + L * np.cos(true[..., 2]), true[..., 1] + L * np.sin(true[..., 2]), true[..., 2]
    return {"longitudinal_m": ex - tx, "lateral_m": ey - ty,
            "heading_deg": np.degrees(np.arctan2(np.sin(ep - tp), np.cos(ep - tp))), "distance": np.hypot(tx, ty)}


def _mae(errors: dict[str, np.ndarray], key: str, sel: np.ndarray) -> float:
    return float(np.abs(errors[key][sel]).mean()) if sel.any() else math.nan


def binned_mae(errors: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, list[float]]:
    """Mean absolute error per bin of :data:`BINS`, then over Table II's 0-23 m (:data:`NEAR`) as a last
    element, over the samples in ``mask`` (NaN for an empty bin)."""
    d = errors["distance"]
    sels = [mask & (d >= lo) & (d < hi) for lo, hi in BINS + (NEAR,)]
    return {key: [_mae(errors, key, sel) for sel in sels] for key, _ in KEYS}


def camera_errors(run: dict[str, Any]) -> dict[str, np.ndarray]:
    """Errors of the raw camera detections (camera frame) against the true tag pose, at detections."""
    p = run["params"]
    t = run["true"]
    bx = t[..., 0] + p.bow_offset * np.cos(t[..., 2])
    by = t[..., 1] + p.bow_offset * np.sin(t[..., 2])
    lon, lat, rel = tag_in_camera_frame(bx, by, t[..., 2])
    cam = run["camera"]
    dh = cam[..., 2] - rel
    return {"longitudinal_m": cam[..., 0] - lon, "lateral_m": cam[..., 1] - lat,
            "heading_deg": np.degrees(np.arctan2(np.sin(dh), np.cos(dh))), "distance": np.hypot(lon, lat),
            "true_longitudinal": lon, "true_lateral": lat, "true_heading_deg": np.degrees(rel)}


def mouth_errors(run: dict[str, Any], mode: str = "kf") -> dict[str, np.ndarray]:
    """Errors of the estimate where each approach's true bow first reaches the trailer's mouth (bow x >=
    minus the trailer's length): the estimated minus the true bow position across the axis [m] (trailer
    frame) and the heading error [deg], one value per approach that got there.

    A planner that tracked its estimate exactly would enter the rails this far off the axis, so the share
    within the clearance approximates its first-attempt success. ``boats``: the approaches' indices.
    """
    p = run["params"]
    true, est = run["true"], run[mode]
    bow_x = true[..., 0] + p.bow_offset * np.cos(true[..., 2])
    reached = (bow_x >= -TrailerParams().length) & run["alive"]
    boats = np.flatnonzero(reached.any(axis=0))
    k = reached[:, boats].argmax(axis=0)
    t, e = true[k, boats], est[k, boats]
    lateral = (e[:, 1] + p.bow_offset * np.sin(e[:, 2])) - (t[:, 1] + p.bow_offset * np.sin(t[:, 2]))
    heading = np.degrees(np.arctan2(np.sin(e[:, 2] - t[:, 2]), np.cos(e[:, 2] - t[:, 2])))
    return {"lateral_m": lateral, "heading_deg": heading, "boats": boats}


#: Where the mouth runs start: on the trailer's axis, heading in, 70 m out (the planner lines up 65-75 m out).
MOUTH_START = {"initial_pose": (-70.0, 0.0, 0.0)}


#: The hold-off cases of the mouth report: (bow x [m] where braking starts, seconds stopped) before the
#: mouth (issue 18: does waiting for the filter buy accuracy at the mouth?). The boats stop ~8 m further in.
HOLDS = ((-30.0, 20.0), (-20.0, 20.0), (-20.0, 60.0))


def mouth_report(episodes: int, seed: int, scenario: str, sensors: SensorParams) -> str:
    """How far off the axis the filter puts the bow at the trailer's mouth, and which sensor error does it:
    ``sensors``, then the same without one error source at a time, then the ``"degraded"`` preset, then
    ``sensors`` again with the boats stopped for a while before the mouth (:data:`HOLDS`), compared with
    the same boats' first row (a stopped boat drifts in the wind, and fewer reach the mouth). The
    approaches start lined up (:data:`MOUTH_START`) and track the axis by course, so more of them reach
    the mouth (about half in the paper scenario's winds; the others strike a post or wedge before it);
    the scenario's wind and the sensors' errors are drawn as usual. The approach controller reads the
    true state, so which boats reach the mouth does not depend on the estimate's errors."""
    clearance = TrailerParams().clearance
    cam, survey = sensors.camera, sensors.survey
    cases = (("these sensors", sensors),
             ("no correlated bearing error", dataclasses.replace(sensors, camera=dataclasses.replace(
                 cam, lat_sigma_at_tag=0.0, lat_sigma_per_m=0.0))),
             ("no correlated heading error", dataclasses.replace(sensors, camera=dataclasses.replace(
                 cam, heading_sigma_at_tag=0.0, heading_sigma_per_m=0.0))),
             ("survey heading 1 deg", dataclasses.replace(sensors, survey=dataclasses.replace(
                 survey, heading_sigma=math.radians(1.0)))),
             ("survey heading exact", dataclasses.replace(sensors, survey=dataclasses.replace(survey, heading_sigma=0.0))),
             ("'degraded' preset", SENSOR_PRESETS["degraded"]),
             *((f"these, stopped {h[1]:g} s from {-h[0]:g} m", sensors, h) for h in HOLDS))
    lines = [f"at the trailer's mouth (bow {TrailerParams().length:g} m from the docking point), filter minus truth; "
             f"{episodes} approaches lined up {-MOUTH_START['initial_pose'][0]:g} m out:",
             f"{'':<30}{'reached':>9}{'bow lateral rms [m]':>21}{'heading rms [deg]':>19}{'within clearance':>18}"
             f"{'the same boats, no stop':>25}"]
    first: dict[int, float] = {}
    for name, case, *hold in cases:
        err = mouth_errors(run_approaches(episodes, seed, scenario, sensors=case, modes=("kf",),
                                          options=MOUTH_START, track_course=True, hold=hold[0] if hold else None))
        lateral = err["lateral_m"]
        within = float(np.mean(np.abs(lateral) <= clearance))
        line = (f"{name:<30}{lateral.size:>9}{np.sqrt(np.mean(lateral ** 2)):>21.2f}"
                f"{np.sqrt(np.mean(err['heading_deg'] ** 2)):>19.2f}{within:>17.0%}")
        if not first:
            first = dict(zip(err["boats"].tolist(), lateral.tolist()))
        if hold:
            same = [first[b] for b in err["boats"].tolist() if b in first]
            line += f"{np.mean(np.abs(same) <= clearance):>24.0%}" if same else f"{'-':>24}"
        lines.append(line)
    lines.append(f"('within clearance': the share of lined-up approaches whose estimate at the mouth puts the bow within "
                 f"{clearance:.2f} m of where it is across the axis: roughly the most a planner that tracks the "
                 f"filter's estimate exactly can load on the first attempt; a stopped boat's hold counts from rest, "
                 f"and its row is compared with the first row's figure for the same approaches)")
    return "\n".join(lines)


def check_targets(kf: dict[str, list[float]]) -> dict[str, bool]:
    """Issue 25's targets for the filter's ego-frame errors ``kf`` (:func:`binned_mae`), each by name."""
    checks: dict[str, bool] = {}
    for key, _ in KEYS:
        bins, near = kf[key][:len(BINS)], kf[key][-1]
        checks[f"{key}: falls toward the trailer"] = all(a <= b for a, b in zip(bins, bins[1:]))
        checks[f"{key}: 0-23 m within 25 % of the paper"] = abs(near - PAPER_0_23[key]) <= TOLERANCE * PAPER_0_23[key]
        checks[f"{key}: Table II in every bin"] = all(v <= b for v, b in zip(bins, TABLE_II[key]))
        checks[f"{key}: 0-5 m at most half of 0-23 m"] = bins[0] <= 0.5 * near
    return checks


def report_table(results: dict[str, dict[str, list[float]]], title: str, bounds: bool) -> str:
    """The printed table of mean absolute errors per bin (and 0-23 m), Table II's bounds with ``bounds``."""
    lines = [title, f"{'':<26}" + "".join(f"{b:>10}" for b in BIN_NAMES + ("0-23 m",))]
    for key, label in KEYS:
        if bounds:
            lines.append(f"{label + ' Table II':<26}" + "".join(f"{v:>10.2f}" for v in TABLE_II[key])
                         + f"{TABLE_II[key][0]:>10.2f}")
        else:
            lines.append(label)
        for name, res in results.items():
            lines.append(f"{'  ' + name:<26}" + "".join(f"{v:>10.2f}" for v in res[key]))
        if bounds:
            lines.append(f"{'  paper, measured':<26}{'':>{10 * len(BINS)}}{PAPER_0_23[key]:>10.2f}")
    return "\n".join(lines)


def plot(run: dict[str, Any], results: dict[str, dict[str, list[float]]], path: str, dt: float = 0.1) -> str:
    """Fig. 7 of the paper for one approach (truth, camera, filter), plus the binned errors of all;
    returns the file written (``path``, with ``.png`` added if it has no extension)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = run["params"]
    alive = run["alive"]
    cam = camera_errors(run)
    kf_err = ego_errors(run["kf"], run["true"], p)
    # The approach shown: like the paper's, from beyond camera range to the trailer; of those, the one
    # with the most detections.
    closest = np.where(alive, cam["distance"], np.inf).min(axis=0)
    seen = (run["detected"] & alive).sum(axis=0)
    i = int(np.argmax(seen * (closest < 3.0) * (cam["distance"][0] > 80.0)))
    steps = np.flatnonzero(alive[:, i])
    t = steps * dt
    det = run["detected"][steps, i]
    fig = plt.figure(figsize=(13, 8.5), constrained_layout=True)
    grid = fig.add_gridspec(2, 3)
    ax = fig.add_subplot(grid[0, 0])
    ax.plot(t, cam["distance"][steps, i], "k-", label="truth (RTK)")
    for d in (23.0, 36.0, 60.0):
        k = np.flatnonzero(cam["distance"][steps, i] <= d)
        if k.size:
            ax.plot(t[k[0]], cam["distance"][steps[k[0]], i], "o", ms=10, mfc="none", mec="tab:red")
    ax.set(xlabel="time [s]", ylabel="distance to the docking point [m]", title="distance (circles: 60, 36, 23 m)")
    ax.grid(alpha=0.3)
    panels = (("longitudinal_m", "true_longitudinal", "longitudinal target distance [m]", grid[0, 1]),
              ("lateral_m", "true_lateral", "lateral target distance [m]", grid[0, 2]),
              ("heading_deg", "true_heading_deg", "relative heading of the trailer [deg]", grid[1, 0]))
    for key, true_key, label, cell in panels:
        sub = cell.subgridspec(2, 1, height_ratios=(2, 1), hspace=0.05)
        top = fig.add_subplot(sub[0])
        bot = fig.add_subplot(sub[1], sharex=top)
        truth = cam[true_key][steps, i]
        kf_value = truth + kf_err[key][steps, i]
        top.plot(t, truth, "k-", lw=1.5, label="truth (RTK)")
        top.plot(t[det], (truth + cam[key][steps, i])[det], ".", color="tab:orange", ms=3, label="camera")
        top.plot(t, kf_value, "-", color="tab:blue", lw=1, label="KF")
        top.set(ylabel=label.split(" [")[0], title=label)
        top.grid(alpha=0.3)
        top.tick_params(labelbottom=False)
        bot.plot(t[det], cam[key][steps, i][det], ".", color="tab:orange", ms=3)
        bot.plot(t, kf_err[key][steps, i], "-", color="tab:blue", lw=1)
        bot.axhline(0.0, color="k", lw=0.5)
        bot.set(xlabel="time [s]", ylabel="error")
        bot.grid(alpha=0.3)
        if key == "longitudinal_m":
            top.legend(loc="best", fontsize=8)
    sub = grid[1, 1:].subgridspec(1, 3, wspace=0.3)
    centers = np.arange(len(BINS) + 1)
    width = 0.27
    for j, (key, label) in enumerate(KEYS):
        ax = fig.add_subplot(sub[j])
        ax.bar(centers - width, TABLE_II[key] + TABLE_II[key][:1], width, color="0.85", edgecolor="0.5",
               label="Table II bound")
        ax.bar(centers, results["filter (kf)"][key], width, color="tab:blue", label="KF, ego frame")
        ax.bar(centers + width, results["filter (kf), trailer frame"][key], width, color="tab:green", alpha=0.7,
               label="KF, trailer frame")
        ax.plot(centers[-1], PAPER_0_23[key], "k*", ms=11, label="paper, measured")
        ax.set_xticks(centers, [b.replace(" m", "") for b in BIN_NAMES] + ["0-23"], fontsize=7)
        ax.set_xlabel("range [m]")
        ax.set(title=label, ylabel="mean absolute error" if j == 0 else None)
        ax.grid(alpha=0.3, axis="y")
        if j == 0:
            ax.legend(fontsize=7)
    fig.suptitle(f"Localization against the truth on one approach (as the paper's Fig. 7: camera vs RTK); "
                 f"bars: all {alive.shape[1]} approaches per range bin")
    if not os.path.splitext(path)[1]:
        path += ".png"  # what savefig would write; the caller prints the name
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def planner_comparison(episodes: int, seed: int, scenarios: tuple[str, ...] = ("calm", "paper"),
                       modes: tuple[str, ...] = ("kf", "truth")) -> str:
    """Success of ``mpc_agent.MPCAgent`` with ``localization="kf"`` against ``"truth"`` on the same seeds."""
    import gymnasium as gym
    from scipy.stats import binomtest

    import atls_gym  # noqa: F401  (registers the env)
    from mpc_agent import MPCAgent
    from mpc_agent.agent import run_episode

    lines = [f"{'scenario':<8} {'localization':<13} {'success':>9}  {'Wilson 95 %':>15}  failures"]
    for scenario in scenarios:
        for mode in modes:
            env = gym.make("TrailerLoading-v0", scenario=scenario, localization=mode)
            agent = MPCAgent(env)
            wins, reasons = 0, {}
            for k in range(episodes):
                res = run_episode(env, agent, seed=seed + k, record=False)
                wins += bool(res["success"])
                if not res["success"]:
                    reasons[res["failure_reason"]] = reasons.get(res["failure_reason"], 0) + 1
            ci = binomtest(wins, episodes).proportion_ci(method="wilson")
            lines.append(f"{scenario:<8} {mode:<13} {wins:>3}/{episodes:<5} [{ci.low:.2f}, {ci.high:.2f}]  "
                         f"{reasons}")
            print(lines[-1], flush=True)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200, help="approaches (seeded seed, seed+1, ...)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--sensors", default="paper", choices=tuple(SENSOR_PRESETS), help="the sensor preset")
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "docs", "localization.png"))
    parser.add_argument("--planner-episodes", type=int, default=0,
                        help="also compare the planner's success with kf vs truth (episodes per scenario)")
    parser.add_argument("--planner-scenarios", default="calm,paper", help="comma-separated, for --planner-episodes")
    parser.add_argument("--planner-localizations", default="kf,truth", help="comma-separated, for --planner-episodes")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    sensors = resolve_sensors(args.sensors)
    run = run_approaches(args.episodes, args.seed, args.scenario, sensors=sensors)
    mask = run["alive"]
    p = run["params"]
    ego = ego_errors(run["kf"], run["true"], p)
    results = {"filter (kf)": binned_mae(ego, mask),
               "raw": binned_mae(ego_errors(run["raw"], run["true"], p), mask),
               "camera detections": binned_mae(camera_errors(run), mask & run["detected"])}
    trailer = {"filter (kf)": binned_mae(trailer_errors(run["kf"], run["true"], p), mask),
               "raw": binned_mae(trailer_errors(run["raw"], run["true"], p), mask)}
    counts = [int((mask & (ego["distance"] >= lo) & (ego["distance"] < hi)).sum()) for lo, hi in BINS]
    last = args.seed + args.episodes - 1
    print(f"{args.episodes} approaches, scenario {args.scenario!r}, sensors {args.sensors!r}, seeds {args.seed}..{last}; "
          f"samples per bin {counts} (10 Hz); mean absolute errors")
    print(report_table(results, "ego frame (the paper's Fig. 7: the docking point seen from the bow)", True))
    print(report_table(trailer, "trailer frame (the bow's position along / across the trailer axis, and the heading)",
                       False))
    checks = check_targets(results["filter (kf)"])
    for name, passed in checks.items():
        print(f"  {'ok ' if passed else 'NOT'} {name}")
    ok = all(checks.values())
    print(f"targets {'MET' if ok else 'NOT MET'}  ({time.perf_counter() - t0:.0f} s)")
    shown = {**results, "filter (kf), trailer frame": trailer["filter (kf)"]}
    print(f"plot: {os.path.normpath(plot(run, shown, args.out))}")
    print(mouth_report(args.episodes, args.seed, args.scenario, sensors))
    if args.planner_episodes > 0:
        print(planner_comparison(args.planner_episodes, args.seed, tuple(args.planner_scenarios.split(",")),
                                 tuple(args.planner_localizations.split(","))))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
