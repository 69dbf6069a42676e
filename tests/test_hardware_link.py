"""The laptop side: command shaping, arming, e-stop and watchdog behaviour over a real pty, injected clock."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware.calibration import load_calibration
from hardware.link import CommandShaper, Link, LinkError, LinkTiming
from hardware.protocol import ArmRequest, Command, MabxState, Reason
from hardware.testing import PtyHarness

CAL = load_calibration()


def shaper() -> CommandShaper:
    return CommandShaper(neutral_rpm=630, rpm_limit=2000, azimuth_limit=math.radians(35), rpm_slew=1500,
                         azimuth_slew=math.radians(30), gear_dwell_s=0.5)


@pytest.fixture
def harness():
    h = PtyHarness(CAL)
    yield h
    h.close()


def make_link(h: PtyHarness) -> Link:
    return Link(h.transport, CAL, clock=h.clock, sleep=h.clock.sleep)


def commands_seen(h: PtyHarness) -> list[dict]:
    return [e for e in h.events if e["event"] == "command"]


# ---------------------------------------------------------------------------------------------- shaper
def test_shaper_engages_at_idle_and_slews() -> None:
    s = shaper()
    out = [s.step(2000, 0.0, 0.05) for _ in range(25)]
    assert out[0].gear == 1 and out[0].rpm == 630
    assert out[1].rpm == pytest.approx(705)              # 1500 RPM/s x 50 ms
    assert out[-1].rpm == 2000 and all(o.rpm <= 2000 for o in out)


def test_shaper_reverses_only_through_neutral_with_dwell() -> None:
    s = shaper()
    for _ in range(20):
        s.step(1000, 0.0, 0.05)
    trace = [s.step(-1000, 0.0, 0.05) for _ in range(60)]
    gears = [o.gear for o in trace]
    first_neutral = gears.index(0)
    first_reverse = gears.index(-1)
    assert all(g == 1 for g in gears[:first_neutral])
    assert all(g == 0 for g in gears[first_neutral:first_reverse])
    assert (first_reverse - first_neutral) * 0.05 >= 0.5 - 1e-9        # the dwell
    assert trace[first_neutral - 1].rpm == pytest.approx(630, abs=75)  # came down to idle first
    assert trace[first_reverse].rpm == -630 and trace[-1].rpm == -1000


def test_shaper_rejects_non_finite_and_keeps_its_state() -> None:
    s = shaper()
    s.step(1000, 0.1, 0.05)
    before = s.state
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError, match="target rpm"):
            s.step(bad, 0.0, 0.05)
        with pytest.raises(ValueError, match="target azimuth"):
            s.step(0.0, bad, 0.05)
    with pytest.raises(ValueError, match="dt"):
        s.step(0.0, 0.0, -0.1)
    assert s.state == before


@settings(derandomize=True, database=None, max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.floats(-3000, 3000), st.floats(-1.5, 1.5), st.sampled_from([0.02, 0.05, 0.1])),
                min_size=1, max_size=200))
def test_shaper_invariants(steps: list[tuple[float, float, float]]) -> None:
    s = shaper()
    prev = s.state
    t = 0.0
    left_gear_at: dict[int, float] = {}
    for rpm, az, dt in steps:
        out = s.step(rpm, az, dt)
        t += dt
        assert out.gear in (-1, 0, 1)
        assert abs(out.rpm) <= 2000 and abs(out.azimuth) <= math.radians(35) + 1e-12
        assert abs(out.azimuth - prev.azimuth) <= math.radians(30) * dt + 1e-9
        assert (out.rpm == 0) == (out.gear == 0)
        if out.gear:
            assert abs(out.rpm) >= 630 and math.copysign(1, out.rpm) == out.gear
        assert not (prev.gear and out.gear == -prev.gear), "shifted without passing neutral"
        if prev.gear and out.gear == prev.gear:
            assert abs(out.rpm - prev.rpm) <= 1500 * dt + 1e-9
        if prev.gear and not out.gear:
            left_gear_at[prev.gear] = t
        if out.gear and not prev.gear and -out.gear in left_gear_at:
            assert t - left_gear_at[-out.gear] >= 0.5 - 1e-9, "reversed without the dwell"
        prev = out


# ---------------------------------------------------------------------------------------------- link
def test_arm_and_drive(harness: PtyHarness) -> None:
    link = make_link(harness)
    st = link.arm()
    assert st.state == MabxState.ARMED and harness.core.state == MabxState.ARMED
    for _ in range(10):
        link.step(0.05, target=(1200.0, 0.2))
        link.poll(0.05)
    cmds = [c for c in commands_seen(harness) if c["applied"]]
    assert len(cmds) == 10 and cmds[0]["gear"] == 1 and cmds[0]["rpm"] == 630
    assert harness.core.gear == 1 and harness.core.throttle_mv == cmds[-1]["throttle_mv"]
    assert link.status is not None and link.status.throttle_mv == harness.core.throttle_mv


def test_arming_refused_without_a_neutral_command(harness: PtyHarness) -> None:
    link = make_link(harness)
    for _ in range(6):                     # a live stream, but of forward commands
        link.step(0.05, target=(1000.0, 0.0))
        link.poll(0.05)
    frame = link.send(ArmRequest(arm=1))
    st = link.wait_status(lambda s: s.ack_seq == frame.seq, 1.0)
    assert st is not None and st.state == MabxState.DISARMED and st.reason == Reason.ARM_REFUSED_NOT_NEUTRAL
    assert harness.core.gear == 0 and "armed" not in harness.event_names()


def test_arming_refused_without_a_live_stream(harness: PtyHarness) -> None:
    link = make_link(harness)
    link.heartbeat()
    link.send_neutral()                    # one neutral command, then silence for 300 ms
    link.poll(0.3)
    frame = link.send(ArmRequest(arm=1))
    st = link.wait_status(lambda s: s.ack_seq == frame.seq, 1.0)
    assert st is not None and st.reason == Reason.ARM_REFUSED_NO_STREAM and st.state == MabxState.DISARMED


def test_estop_sends_estop_then_neutral_and_locks_the_link(harness: PtyHarness) -> None:
    link = make_link(harness)
    link.arm()
    for _ in range(8):
        link.step(0.05, target=(1500.0, 0.0))
        link.poll(0.05)
    assert harness.core.gear == 1
    link.estop(reason=2)
    link.poll(0.01)
    names = harness.event_names()
    i = names.index("estop")
    assert names[i + 1:].count("command") >= 1
    last_cmd = commands_seen(harness)[-1]
    assert last_cmd["gear"] == 0 and last_cmd["throttle_mv"] == CAL.throttle.neutral_mv
    assert harness.core.state == MabxState.ESTOP and harness.core.gear == 0
    with pytest.raises(LinkError, match="e-stopped"):
        link.send(Command(rpm=700, azimuth_e4=0, gear=1, throttle_mv=2900, steer_mv=2500))
    assert link.step(0.05, target=(2000.0, 0.0)).axes.gear == 0   # only neutral from now on
    with pytest.raises(LinkError):
        link.arm()


def test_killed_sender_neutral_at_250ms_failsafe_at_1500ms_latched(harness: PtyHarness) -> None:
    """Injected clock: the sender stops dead (as if killed); the MABx neutralises at exactly 250 ms after
    the last command and fails safe at exactly 1.5 s after the last frame; a new sender must reset."""
    link = make_link(harness)
    link.arm()
    for _ in range(10):
        link.step(0.05, target=(1500.0, 0.1))
        link.heartbeat_if_due()
        link.poll(0.05)
    last_cmd_t = max(e["t"] for e in harness.events if e["event"] == "command")
    last_frame_t = max(e["t"] for e in harness.events if e["event"] in ("command", "heartbeat"))
    assert harness.core.gear == 1
    harness.advance(2.0)
    neutral = next(e for e in harness.events if e["event"] == "neutral")
    failsafe = next(e for e in harness.events if e["event"] == "failsafe")
    assert neutral["t"] - last_cmd_t == pytest.approx(0.25, abs=0.0011)
    assert failsafe["t"] - last_frame_t == pytest.approx(1.5, abs=0.0011)
    assert harness.core.state == MabxState.FAILSAFE and harness.core.gear == 0
    # A restarted laptop (seq from 0 again) is heard, but the latch holds until an explicit reset.
    link2 = make_link(harness)
    with pytest.raises(LinkError, match="FAILSAFE"):
        link2.arm()
    assert link2.arm(allow_reset=True).state == MabxState.ARMED


def test_target_timeout_shapes_to_neutral(harness: PtyHarness) -> None:
    link = Link(harness.transport, CAL, clock=harness.clock, timing=LinkTiming(target_timeout_s=0.5))
    link.arm()
    link.set_target(1500.0, 0.0)
    gears = []
    for _ in range(40):                    # 2 s of stream ticks, no new target after the first
        gears.append(link.step(0.05).axes.gear)
        link.poll(0.05)
    assert gears[0] == 1 and gears[-1] == 0
    assert harness.core.state == MabxState.ARMED and harness.core.gear == 0


def test_mabx_rejects_a_direct_reversal(harness: PtyHarness) -> None:
    link = make_link(harness)
    link.arm()
    for _ in range(4):
        link.step(0.05, target=(1000.0, 0.0))
        link.poll(0.05)
    bad = CAL.to_axes(-800.0, 0.0).to_message()      # bypasses the shaper: straight to reverse
    link.send(bad)
    link.poll(0.01)
    rejected = [e for e in harness.events if e["event"] == "rejected"]
    assert len(rejected) == 1 and "must pass neutral" in rejected[0]["why"]
    assert harness.core.gear == 1   # still the last valid command, and the watchdog is not refreshed


# ---------------------------------------------------------------------------------------------- transport
def test_transport_takes_pyserial_urls_and_opens_ports_exclusively() -> None:
    import os
    import tty

    from hardware.protocol import Decoder, Frame, Heartbeat, encode_frame
    from hardware.transport import SerialTransport, TransportError

    loop = SerialTransport("loop://")
    try:
        frame = Frame(7, 1234, Heartbeat())
        loop.write(encode_frame(frame))
        assert list(Decoder().feed(loop.read(0.1))) == [frame]
    finally:
        loop.close()
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    first = SerialTransport(path)
    try:
        with pytest.raises(TransportError, match="cannot open"):
            SerialTransport(path)          # a second process driving the same boat must fail
        os.write(master, b"\x01\x02")
        assert first.read(1.0) == b"\x01\x02"
    finally:
        first.close()
        os.close(master)
        os.close(slave)
    with pytest.raises(TransportError, match="cannot open"):
        SerialTransport("/dev/does-not-exist")


def test_transport_rides_out_a_ptys_empty_read_but_reports_a_disconnect(monkeypatch) -> None:
    """Linux ptys may report data ready before a read returns it: no error, and no byte lost. A port
    that stays ready without data (an unplugged adapter) or fails (EIO) is a TransportError."""
    import os
    import time
    import tty

    from hardware import transport
    from hardware.transport import SerialTransport, TransportError

    master, slave = os.openpty()
    tty.setraw(slave)
    port = SerialTransport(os.ttyname(slave))
    real_read, calls = os.read, []

    def racy_read(fd: int, n: int) -> bytes:   # the first read after readiness comes back empty
        calls.append(fd)
        return b"" if len(calls) == 1 else real_read(fd, n)

    try:
        os.write(master, b"\x01\x02\x03")
        monkeypatch.setattr(os, "read", racy_read)
        assert port.read(1.0) == b""                   # the race: nothing yet, not an error
        assert port.read(1.0) == b"\x01\x02\x03"       # ... and the bytes come on the next read
        os.write(master, b"\x04")                      # ready from now on, but never read
        monkeypatch.setattr(os, "read", lambda fd, n: b"")
        monkeypatch.setattr(transport, "DISCONNECT_AFTER_S", 0.05)
        with pytest.raises(TransportError, match="ready but has returned none"):
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                assert port.read(0.01) == b""
        monkeypatch.setattr(os, "read", real_read)
        os.close(master)
        master = -1
        with pytest.raises(TransportError, match="read from"):
            port.read(0.1)                             # the other side closed: EIO
    finally:
        port.close()
        os.close(slave)
        if master >= 0:
            os.close(master)
