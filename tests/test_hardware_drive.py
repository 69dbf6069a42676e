"""``atls drive``: the observation builder, live estimators, and ``--sim`` through ``atls mabx-sim``."""

from __future__ import annotations

import json
import math
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from hardware.calibration import load_calibration
from hardware.drive import CameraFix, KalmanEstimator, SimpleEstimator, Site, observation
from hardware.mcap_log import read_messages
from hardware.nmea import GnssFix, GroundVelocity, Heading
from hardware.testing import atls_command, read_jsonl

HERE = Path(__file__).resolve()
CAL = load_calibration()


class BowLineAgent:
    """A test double for an agent (planning belongs in mpc_agent/): steer the bow onto the trailer axis
    at 700 RPM. From a lined-up start in calm air it loads the boat, which is all the link test needs."""

    def __init__(self, env) -> None:
        self.p = env.unwrapped.params

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        psi = math.atan2(obs[3], obs[2])
        bow_y = obs[1] + self.p.bow_offset * math.sin(psi)
        az = 0.5 * (psi + math.atan(0.1 * bow_y)) + 1.0 * obs[6]  # + azimuth yaws clockwise
        az = max(-self.p.azimuth_max, min(self.p.azimuth_max, az))
        return np.array([700.0 / self.p.rpm_max, az / self.p.azimuth_max], dtype=np.float32), state


class NanAfterTen(BowLineAgent):
    """Goes wrong after ten steps: the loop must e-stop, not send it."""

    def __init__(self, env) -> None:
        super().__init__(env)
        self.n = 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.n += 1
        if self.n > 10:
            return np.array([np.nan, 0.0], dtype=np.float32), state
        return super().predict(obs, state)


def test_observation_matches_the_env() -> None:
    import gymnasium as gym

    import atls_gym  # noqa: F401

    env = gym.make("TrailerLoading-v0", scenario="calm")
    obs, info = env.reset(seed=3, options={"initial_pose": [-12.0, 1.0, 0.1]})
    for _ in range(5):
        obs, _, _, _, info = env.step(np.array([0.4, 0.2], dtype=np.float32))
    base = env.unwrapped
    mine = observation(np.asarray(info["estimated_state"]), info["rpm"], info["azimuth"], None, base.params,
                       base.trailer)
    idx = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12]      # the wind (9-11) is noise-dependent in the env
    np.testing.assert_allclose(mine[idx], obs[idx], atol=1e-5)
    assert mine[12] < 1.0                       # in the loading zone: the 650 RPM cap shows
    assert mine.shape == obs.shape and mine.dtype == obs.dtype


def _nmea_track(est, site: Site, seconds: float = 4.0) -> np.ndarray:
    """A boat 30 m behind the trailer (axis due west), heading west at 1.5 m/s; 10 Hz GNSS/INS."""
    truth = None
    for k in range(int(seconds * 10)):
        t = 0.1 * k
        x = -30.0 + 1.5 * t
        east = -x                                   # x axis points west
        lon = site.lon_deg + east / 82851.0         # m per degree of longitude at 42 deg N
        est.update(Heading(t, math.radians(270.0)))
        est.update(GnssFix(t, site.lat_deg, lon, 4, "GGA"))
        est.update(GroundVelocity(t, 1.5, math.radians(270.0)))
        truth = np.array([x, 0.0, 0.0, 1.5, 0.0, 0.0])
    return truth


@pytest.mark.parametrize("kind", ["simple", "kalman"])
def test_live_estimators_on_nmea_readings(kind) -> None:
    site = Site(lat_deg=42.0, lon_deg=-83.0, docking_bearing_deg=270.0)
    if kind == "kalman":
        est = KalmanEstimator(site, None)
    else:
        est = SimpleEstimator(site)
    truth = _nmea_track(est, site)
    state = est.estimate(3.9)
    assert state is not None
    assert abs(state[0] - truth[0]) < 0.3 and abs(state[1]) < 0.3 and abs(state[2]) < math.radians(2)
    assert abs(state[3] - 1.5) < 0.2 and abs(state[4]) < 0.2


def test_simple_estimator_uses_a_fresh_camera_fix() -> None:
    from hardware.apriltag import Mounting, detect_tags, paper_camera, render_tag_image

    cam, mount = paper_camera(), Mounting()
    site = Site(lat_deg=42.0, lon_deg=-83.0, docking_bearing_deg=270.0, camera=cam, mounting=mount)
    est = SimpleEstimator(site)
    _nmea_track(est, site)                    # GNSS says x = -24.15; the camera sees the truth below
    pose = (-10.0, 0.5, 0.0)
    (det,) = detect_tags(render_tag_image(cam, mount, pose), cam, mount.tag_size)
    est.update(CameraFix(3.9, det))
    state = est.estimate(4.0)
    assert abs(state[0] - pose[0]) < 0.1 and abs(state[1] - pose[1]) < 0.1
    assert abs(est.estimate(4.5)[0] - pose[0]) > 5          # camera fix stale after 0.5 s: GNSS again


@pytest.fixture
def sim(mabx_sim):
    return mabx_sim[1:]


def _drive(pty: str, agent: str, mcap: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(atls_command("drive", "--sim", "--agent", f"{HERE}:{agent}", "--port", pty,
                                       "--log", str(mcap), "--seed", "0",
                                       "--options", json.dumps({"initial_pose": [-20.0, 0.0, 0.0],
                                                                "wind_speed": 0.0}), *extra, full=True),
                          capture_output=True, text=True, timeout=240)


def _events_once(log, event: str, timeout: float = 10.0) -> list:
    """The simulated MABx's log once it holds ``event``: the simulator is another process, which may log
    what it received a moment after the sender has finished."""
    deadline = time.monotonic() + timeout
    while True:
        events = read_jsonl(log)
        if any(e["event"] == event for e in events) or time.monotonic() > deadline:
            return events
        time.sleep(0.05)


def test_drive_sim_loads_the_boat_through_the_link(sim, tmp_path) -> None:
    pty, log = sim
    mcap = tmp_path / "drive.mcap"
    out = _drive(pty, "BowLineAgent", mcap)
    assert out.returncode == 0, out.stdout + out.stderr
    summary = json.loads(out.stdout.splitlines()[-1])
    assert summary["is_success"] and 100 < summary["steps"] < 400, summary
    events = _events_once(log, "disarmed")
    names = [e["event"] for e in events]
    assert "armed" in names and "disarmed" in names and "estop" not in names and "failsafe" not in names
    applied = {e["seq"]: e for e in events if e["event"] == "command" and e["applied"]}
    steps = [m for topic, m in read_messages(mcap) if topic == "/drive/step"]
    assert len(steps) == summary["steps"]
    # Each env step used exactly what the MABx output for that step's command.
    for m in steps:
        cmd = applied[m["seq"]]
        rpm, az = CAL.from_axes(cmd["throttle_mv"], cmd["steer_mv"])
        assert m["applied"] == pytest.approx([rpm / 2000.0, az / math.radians(35.0)], abs=1e-9)
    # ... and the link shaped it: the first command engages at idle, not at the agent's 700 RPM.
    assert applied[steps[0]["seq"]]["rpm"] == 630 and steps[0]["action"][0] == pytest.approx(0.35)


def test_drive_sim_estops_on_an_invalid_action(sim) -> None:
    """In process (the env's kernels are compiled once per process): a NaN action e-stops the link."""
    import argparse

    from hardware.drive import run_drive
    from hardware.link import Link
    from hardware.transport import SerialTransport

    pty, log = sim
    args = argparse.Namespace(sim=True, agent=f"{HERE}:NanAfterTen", seed=0, scenario="calm", max_steps=100,
                              reset=False, options=json.dumps({"initial_pose": [-20.0, 0.0, 0.0]}))
    link = Link(SerialTransport(pty), CAL)
    try:
        with pytest.raises(ValueError, match="invalid action"):
            run_drive(args, link)
        assert link.estopped
    finally:
        link.close()
    events = _events_once(log, "estop")
    names = [e["event"] for e in events]
    i = names.index("estop")
    assert [e for e in events[i:] if e["event"] == "command" and e["applied"]] == []
    assert sum(e["event"] == "command" and e["applied"] for e in events[:i]) >= 10
    assert events[-1]["event"] != "command" or events[-1]["gear"] == 0


def test_drive_loads_a_trained_model_as_atls_evaluate_does(sim, capsys) -> None:
    """``--agent ALGO:PATH``: a committed SB3 model drives the simulated boat through the link (in process)."""
    import argparse

    import gymnasium as gym

    sb3 = pytest.importorskip("stable_baselines3", reason="optional extra 'rl' (stable-baselines3, "
                              "sb3-contrib, torch): pip install -e '.[rl]'")
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    import rl_agents
    from hardware.drive import load_agent, run_drive
    from hardware.link import Link
    from hardware.transport import SerialTransport

    run = Path(rl_agents.__file__).parent / "models" / "sac_clone_paper"
    spec = f"sac:{run}"
    env = gym.make("TrailerLoading-v0", scenario="calm")
    agent = load_agent(spec, env)
    # The reference is SB3's own loading of the same files (not our loader): the model and its
    # VecNormalize statistics, observations normalised as in training, SB3's deterministic predict.
    model = sb3.SAC.load(str(run / "model.zip"), device="cpu")
    stats = VecNormalize.load(str(run / "vecnormalize.pkl"), DummyVecEnv([lambda: gym.make("TrailerLoading-v0")]))
    stats.training = False
    obs = np.stack([env.reset(seed=s)[0] for s in range(4)])
    expected, _ = model.predict(stats.normalize_obs(obs), deterministic=True)
    np.testing.assert_allclose(agent.predict(obs)[0], expected, rtol=0, atol=2e-5)
    raw, _ = model.predict(obs, deterministic=True)
    assert not np.allclose(raw, expected, atol=1e-2)   # the statistics matter: a loader without them fails
    env.close()
    pty, log = sim
    args = argparse.Namespace(sim=True, agent=spec, seed=0, scenario="calm", max_steps=20, reset=False,
                              options=json.dumps({"initial_pose": [-20.0, 0.0, 0.0]}))
    link = Link(SerialTransport(pty), CAL)
    try:
        run_drive(args, link)
    finally:
        link.close()
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["steps"] == 20
    names = [e["event"] for e in _events_once(log, "disarmed")]
    assert "disarmed" in names and "estop" not in names and "failsafe" not in names


@pytest.mark.usefixtures("compiled_planner")
def test_trained_models_need_the_rl_extra_and_other_agents_do_not(monkeypatch) -> None:
    import sys

    import gymnasium as gym

    from hardware.drive import load_agent

    env = gym.make("TrailerLoading-v0", scenario="calm")
    monkeypatch.setitem(sys.modules, "rl_agents.agent", None)  # as on an install without the rl extra
    with pytest.raises(ValueError, match=r"'ppo:model.zip' is a trained model, which needs the rl extra"):
        load_agent("ppo:model.zip", env)
    assert isinstance(load_agent(f"{__name__}:HalfAhead", env), HalfAhead)  # by module name: this class
    from mpc_agent import MPCAgent

    assert isinstance(load_agent("mpc", env), MPCAgent)
    env.close()


class HalfAhead:
    """Constant 1000 RPM ahead, a little port azimuth; remembers the observations it was given."""

    seen: list = []

    def __init__(self, env) -> None:
        HalfAhead.seen = []

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        HalfAhead.seen.append(np.array(obs))
        return np.array([0.5, 0.2], dtype=np.float32), state


@pytest.mark.parametrize("mabx_goes_silent", [False, True])
def test_drive_live_path_with_nmea_ptys(sim, tmp_path, capsys, mabx_goes_silent) -> None:
    """The live code path end to end, with fake sensors: GNSS/INS and anemometer NMEA written into ptys
    (one sentence in ten with a bad checksum), the real-time 20 Hz stream to the simulated MABx. With
    ``mabx_goes_silent`` the link reports no fresh STATUS from the 5th step on: the drive stops with an
    error instead of driving on."""
    import argparse
    import os
    import threading
    import tty

    import pynmea2

    from hardware.drive import run_drive
    from hardware.link import Link
    from hardware.transport import SerialTransport

    pty, log = sim
    site = tmp_path / "site.toml"
    site.write_text("[trailer]\nlat_deg = 42.0\nlon_deg = -83.0\ndocking_bearing_deg = 270.0\n")
    ptys = [os.openpty() for _ in range(2)]
    for _, s in ptys:
        tty.setraw(s)
    stop = threading.Event()

    def feed() -> None:
        k = 0
        deg = 83.0 - 30.0 / 82851.0                  # 30 m east of the docking point (W longitude)
        lon = f"{int(deg):03d}{(deg - int(deg)) * 60:08.5f}"  # dddmm.mmmmm
        while not stop.is_set():
            lines = [str(pynmea2.GGA("GP", "GGA", ("120000", "4200.00000", "N", lon, "W", "4", "12", "0.8",
                                                   "1.0", "M", "0", "M", "", ""))),
                     str(pynmea2.HDT("HE", "HDT", ("270.0", "T"))),
                     str(pynmea2.RMC("GP", "RMC", ("120000", "A", "4200.00000", "N", lon, "W", "0.5", "270.0",
                                                   "010124", "", "")))]
            if k % 10 == 0:
                lines[0] = lines[0][:-1] + ("0" if lines[0][-1] != "0" else "1")  # bad checksum
            os.write(ptys[0][0], ("\r\n".join(lines) + "\r\n").encode())
            os.write(ptys[1][0], (str(pynmea2.MWV("WI", "MWV", ("30.0", "R", "4.0", "M", "A"))) + "\r\n").encode())
            k += 1
            stop.wait(0.1)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    # In process, by module name: the agent class is this very module's (a file path would load a copy).
    args = argparse.Namespace(sim=False, agent=f"{__name__}:HalfAhead", gnss=os.ttyname(ptys[0][1]),
                              wind=os.ttyname(ptys[1][1]), site=str(site), camera=None, estimator=None,
                              scenario="calm", max_steps=20, reset=False, options=None)
    from hardware.link import LinkError

    link = Link(SerialTransport(pty), CAL)
    if mabx_goes_silent:
        calls, heard = [0], link.mabx_state

        def silent_after_four():
            calls[0] += 1
            return heard() if calls[0] <= 4 else None

        link.mabx_state = silent_after_four
    try:
        if mabx_goes_silent:
            with pytest.raises(LinkError, match="the MABx is lost"):
                run_drive(args, link)
            assert calls[0] == 5
            return
        assert run_drive(args, link) == 0
    finally:
        stop.set()
        feeder.join(timeout=2)
        link.close()
        for m, s in ptys:
            os.close(m)
            os.close(s)
    summary = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert summary["steps"] == 20 and summary["gnss"]["bad_checksum"] >= 1 and summary["gnss"]["ok"] >= 30
    assert summary["wind"]["ok"] >= 10
    events = _events_once(log, "disarmed")
    applied = [e for e in events if e["event"] == "command" and e["applied"]]
    assert len(applied) >= 20                       # the 20 Hz stream over 2 s (minus the fix-up time)
    assert max(e["rpm"] for e in applied) >= 900    # followed the agent's 1000 RPM, slew-limited
    rpms = [e["rpm"] for e in applied if e["gear"] == 1]
    assert all(b - a <= 1500 * 0.05 + 1 for a, b in zip(rpms, rpms[1:]))
    assert "disarmed" in [e["event"] for e in events]
    # The agent saw the boat where the NMEA put it: 30 m behind the trailer, lined up, wind on the port bow.
    last = HalfAhead.seen[-1]
    assert abs(last[0] + 30.0) < 1.0 and abs(last[1]) < 1.0 and last[2] > 0.99
    assert last[9] == pytest.approx(4.0) and last[11] < 0   # MWV 30 deg clockwise = from starboard
