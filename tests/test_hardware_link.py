"""The laptop side: command shaping, arming, e-stop and watchdog behaviour over a real pty, injected clock."""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware.calibration import Calibration, load_calibration
from hardware.link import CommandShaper, Link, LinkError, LinkTiming
from hardware.mabx_sim import MabxConfig
from hardware.mcap_log import McapLog, read_messages
from hardware.protocol import (ArmRequest, Command, Decoder, EStop, Frame, Heartbeat, MabxState, Reason, Status,
                               StatusFlag, encode_frame)
from hardware.testing import PtyHarness, bench_send, raw_frame
from hardware.transport import TransportError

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


class FakeTransport:
    """Bytes written are kept in ``tx``; ``rx`` chunks are returned one per read (the read's timeout
    advances ``clock`` if one is given)."""

    def __init__(self, clock: list[float] | None = None) -> None:
        self.tx = bytearray()
        self.rx: list[bytes] = []
        self.clock = clock
        self.drains = 0
        self._lock = threading.Lock()

    def write(self, data: bytes) -> None:
        with self._lock:
            self.tx += data

    def read(self, timeout: float = 0.0) -> bytes:
        if self.clock is not None:
            self.clock[0] += timeout
        return self.rx.pop(0) if self.rx else b""

    def drain(self) -> None:
        self.drains += 1

    def close(self) -> None:
        pass

    def sent(self) -> list:
        return [f.message for f in Decoder().feed(bytes(self.tx)) if isinstance(f, Frame)]


def status_wire(seq: int, t_ms: int, state: MabxState = MabxState.ARMED, *, reason: int = 2,
                ack_seq: int = 0) -> bytes:
    return raw_frame(Frame(seq, t_ms, Status(state=int(state), reason=reason, flags=1, ack_seq=ack_seq, rx_ok=1,
                                             rx_bad=0, rx_dropped=0, gear=0, throttle_mv=2500, steer_mv=2500)))


def _drive(link: Link, steps: int, target: tuple[float, float]) -> None:
    """``steps`` control steps of 50 ms toward ``target`` (RPM, rad), with heartbeats, reading the STATUS."""
    for _ in range(steps):
        link.step(0.05, target=target)
        link.heartbeat_if_due()
        link.poll(0.05)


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
    _drive(link, 10, (1500.0, 0.1))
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


def test_link_never_sends_a_command_the_mabx_would_reject() -> None:
    """The laptop runs the MABx's checks before a COMMAND leaves: a range, consistency or window error
    (a laptop-side bug) raises LinkError naming the reason, and nothing is written (the seq is not used)."""
    tr = FakeTransport()
    link = Link(tr, CAL)
    good = CAL.to_axes(1200.0, 0.2).to_message()
    for bad, reason in ((Command(rpm=32767, azimuth_e4=good.azimuth_e4, gear=1, throttle_mv=good.throttle_mv,
                                 steer_mv=good.steer_mv), "COMMAND_REJECTED_RANGE"),
                        (Command(rpm=good.rpm, azimuth_e4=-good.azimuth_e4, gear=1, throttle_mv=good.throttle_mv,
                                 steer_mv=good.steer_mv), "COMMAND_REJECTED_MISMATCH"),
                        (Command(rpm=0, azimuth_e4=0, gear=0, throttle_mv=2500, steer_mv=4600),
                         "COMMAND_REJECTED_WINDOW")):
        with pytest.raises(LinkError, match=reason):
            link.send(bad)
    assert tr.tx == b"" and link.send(good).seq == 0


def _other_boat(**changes: dict) -> Calibration:
    import tomllib

    from hardware.calibration import DEFAULT_CALIBRATION_PATH, Calibration

    with open(DEFAULT_CALIBRATION_PATH, "rb") as fh:
        data = tomllib.load(fh)
    for table, values in changes.items():
        data[table].update(values)
    return Calibration.from_dict(data, source="mabx-copy.toml")


def test_a_mabx_holding_another_calibration_refuses_to_arm_or_stops_the_drive() -> None:
    """PROTOCOL.md section 8: the MABx's copy of the calibration is loaded out of band; a copy that
    differs shows at once. A different centre: the neutral stream is refused, so the MABx never arms. A
    different curve: the first command where they differ by more than 10 mV is refused (REJECTED), and
    the laptop stops instead of streaming on (the MABx would hold neutral, then fail safe)."""
    h = PtyHarness(_other_boat(steer={"centre_mv": 2520}))
    try:
        link = make_link(h)
        with pytest.raises(LinkError, match="ARM_REFUSED_NO_STREAM"):
            link.arm()
        assert {e["reason"] for e in h.events if e["event"] == "rejected"} == {"COMMAND_REJECTED_MISMATCH"}
        assert h.core.state == MabxState.DISARMED
    finally:
        h.close()
    h = PtyHarness(_other_boat(throttle={"rpm_at_max": 2300}))
    try:
        link = make_link(h)
        link.arm()
        link.raise_if_rejected()                 # neutral agrees: armed, nothing refused yet
        with pytest.raises(LinkError, match="rejected COMMAND seq .*COMMAND_REJECTED_MISMATCH"):
            for _ in range(40):
                link.step(0.05, target=(1500.0, 0.0))
                link.poll(0.05)
                link.raise_if_rejected()
        assert h.core.gear == 1                  # the commands at idle, where the two agree, went through
        assert link.rejection is not None and link.rejection[1] == Reason.COMMAND_REJECTED_MISMATCH
    finally:
        h.close()


def test_bench_send_reaches_the_mabx_checks(harness: PtyHarness) -> None:
    """hardware.testing.bench_send (README bench checklist): over the pty, an out-of-range COMMAND the
    link would refuse reaches the MABx and is rejected with its reason (the laptop sees the REJECTED
    STATUS as its own); an ESTOP built 600 ms ago latches, and so does one repeating the last seq."""
    link = make_link(harness)
    link.arm()
    _drive(link, 4, (1200.0, 0.0))
    before = (harness.core.gear, harness.core.throttle_mv)
    ahead = CAL.to_axes(1200.0, 0.0).to_message()
    frame = bench_send(link, Command(rpm=32767, azimuth_e4=0, gear=1, throttle_mv=ahead.throttle_mv,
                                     steer_mv=ahead.steer_mv))
    st = link.wait_status(lambda s: s.ack_seq == frame.seq, 1.0)
    assert st is not None and st.reason == Reason.COMMAND_REJECTED_RANGE and st.flags & StatusFlag.REJECTED
    assert (harness.core.gear, harness.core.throttle_mv) == before
    with pytest.raises(LinkError, match="COMMAND_REJECTED_RANGE"):
        link.raise_if_rejected()
    harness.clock.advance(0.6)
    bench_send(link, EStop(2), age_ms=600)
    link.poll(0.01)
    assert harness.core.state == MabxState.ESTOP and harness.core.gear == 0
    i = harness.event_names().index("estop")
    assert harness.events[i - 1]["event"] == "late" and harness.events[i - 1]["type"] == "ESTOP"
    assert harness.events[i]["check"] == "late"
    link.arm(allow_reset=True)
    n = len(harness.events)
    bench_send(link, EStop(2), reuse_seq=True)         # the seq of the frame just sent: a duplicate
    link.poll(0.01)
    assert [e["event"] for e in harness.events[n:]][:2] == ["duplicate", "estop"]
    assert harness.core.state == MabxState.ESTOP


def test_t_ms_counts_from_the_links_creation(harness: PtyHarness) -> None:
    link = make_link(harness)
    assert link.send_neutral().frame.t_ms == 0
    harness.clock.advance(0.123)
    assert link.heartbeat().t_ms == 123


def test_restarted_laptop_is_stale_until_the_mabx_fails_safe(harness: PtyHarness) -> None:
    """A laptop process restarted 0.5 s after a long ARMED session (27 min: its seq past 32768, so seq 0
    looks *ahead*) is rejected as stale by its t_ms, which starts again at 0, until the MABx's link
    timeout fails safe; the new process then needs --reset."""
    old = make_link(harness)
    harness.clock.advance(1600.0)          # the old process started 27 min ago (the MABx heard nothing yet)
    old._seq = 40000                       # ... and has sent 40000 frames
    old.arm()
    _drive(old, 10, (1500.0, 0.0))
    assert harness.core.state == MabxState.ARMED and harness.core.gear == 1
    harness.advance(0.5)                   # the old process dies; a new one starts
    new = make_link(harness)
    n_events = len(harness.events)
    new.send_neutral()
    assert [e["event"] for e in harness.events[n_events:]] == ["stale"]
    with pytest.raises(LinkError, match="FAILSAFE"):
        new.arm()
    names = harness.event_names()
    assert "failsafe" in names and names.count("armed") == 1 and "command_resumed" not in names
    assert harness.core.state == MabxState.FAILSAFE and harness.core.gear == 0


def test_restart_after_a_short_session_is_not_heard_until_the_mabx_fails_safe(harness: PtyHarness) -> None:
    """PROTOCOL.md section 5: a laptop restarted 0.2 s after a short ARMED session. Its frames are
    duplicates (seqs the MABx has seen) or stale (t_ms behind), then late (its clock origin is the old
    one's plus the old session's length), so nothing of it is accepted while the MABx is ARMED; the link
    timeout fails safe, and only then is the new process heard. Its arm() must then see FAILSAFE, not the
    old session's last STATUS: that one's frozen ack_seq is also a seq the new link sends, which version 1
    of arm() took for an answer."""
    old = make_link(harness)
    old.arm()
    _drive(old, 4, (1500.0, 0.0))
    last_old = max(e["t"] for e in harness.events if e["event"] in ("command", "heartbeat"))
    harness.advance(0.2)
    new = make_link(harness)
    n_events = len(harness.events)
    with pytest.raises(LinkError, match="FAILSAFE"):
        new.arm()
    events = harness.events[n_events:]
    names = [e["event"] for e in events]
    failsafe = next(e for e in events if e["event"] == "failsafe")
    # 1.5 s after the old session's last frame, to the 10 ms the waiting laptop's reads move the clock by
    assert 1.5 <= failsafe["t"] - last_old <= 1.5 + 0.0101
    before = [e for e in events if e["t"] < failsafe["t"]]
    rejected = [e["event"] for e in before if e["event"] in ("duplicate", "stale", "late")]
    assert rejected[0] == "duplicate" and rejected[-1] == "late"
    assert not [e for e in before if e["event"] in ("command", "heartbeat", "command_resumed")]
    assert names.count("armed") == 0 and harness.core.state == MabxState.FAILSAFE


def test_arm_refuses_a_mabx_armed_by_another_session() -> None:
    """Should a MABx hear a restarted laptop while still ARMED (here: a MABx that tolerates 5 s of
    latency, so the new session is accepted once its t_ms passes the old one's), arm() refuses it; it
    never disarms and re-arms a session it did not start."""
    h = PtyHarness(CAL, MabxConfig(max_latency_ms=5000.0))
    try:
        old = make_link(h)
        old.arm()
        _drive(old, 4, (1500.0, 0.0))
        h.advance(0.2)
        new = make_link(h)
        with pytest.raises(LinkError, match="already ARMED"):
            new.arm()
        names = h.event_names()
        assert names.count("armed") == 1 and "disarmed" not in names and "failsafe" not in names
        assert h.core.state == MabxState.ARMED and h.core.gear == 0
    finally:
        h.close()


def test_laptop_rejects_a_status_held_more_than_250ms() -> None:
    t = [100.0]
    tr = FakeTransport()
    link = Link(tr, CAL, clock=lambda: t[0])
    for seq, (now, built) in enumerate([(100.0, 100.0), (100.1, 100.1), (100.5, 100.3), (101.9, 100.6)]):
        t[0] = now
        tr.rx.append(status_wire(seq, round(built * 1000)))
        got = link.poll()
        assert len(got) == (0 if seq == 3 else 1), (seq, got)   # held 200 ms: accepted; 1.3 s: late
    assert link.rx_errors == 1 and link.status_time == 100.5
    assert LinkTiming().max_latency_ms == 250.0


def test_status_with_an_unknown_reason_is_an_rx_error_not_an_exception(tmp_path) -> None:
    tr = FakeTransport()
    log = McapLog(tmp_path / "link.mcap")
    link = Link(tr, CAL, clock=lambda: 100.0, log=log)
    tr.rx.append(status_wire(0, 100_000, MabxState.DISARMED, reason=max(Reason) + 1)
                 + status_wire(1, 100_001, MabxState.ESTOP, reason=int(Reason.ESTOP_FRAME)))
    got = link.poll()                      # two frames in one read: the second one must not be lost
    assert [s.state for s in got] == [MabxState.ESTOP]
    assert link.rx_errors == 1 and link.mabx_state() == MabxState.ESTOP
    log.close()
    errors = [m for t, m in read_messages(tmp_path / "link.mcap") if t == "/link/rx_error"]
    assert [m["reason"] for m in errors] == ["field"]


def test_wait_status_sees_a_status_another_thread_polled() -> None:
    """The stream thread's poll() may consume the STATUS a foreground wait_status() is waiting for."""
    t = [100.0]
    tr = FakeTransport(clock=t)
    link = Link(tr, CAL, clock=lambda: t[0])
    sent = link.send_neutral()
    tr.rx.append(status_wire(0, 100_000, ack_seq=sent.frame.seq))
    link.poll(0.0)                         # as the stream thread does
    st = link.wait_status(lambda s: link.acknowledges(s, sent.frame.seq), 1.0)
    assert st is not None and st.ack_seq == sent.frame.seq and t[0] == 100.0
    # A STATUS that arrives while waiting still counts, and the old one does not satisfy a newer wait.
    sent2 = link.send_neutral()
    tr.rx += [b"", b"", status_wire(1, 100_020, ack_seq=sent2.frame.seq)]
    st = link.wait_status(lambda s: link.acknowledges(s, sent2.frame.seq), 1.0)
    assert st is not None and st.ack_seq == sent2.frame.seq and t[0] == pytest.approx(100.03)  # 3 reads of 10 ms


def test_concurrent_polls_feed_the_decoder_in_read_order() -> None:
    """Two threads poll (the stream and a wait_status); the first read stalls after taking the first half
    of a frame. The second poller must not decode the second half before it."""
    wire = status_wire(0, 0)
    half = len(wire) // 2
    took_first = threading.Event()

    class StallingTransport(FakeTransport):
        def read(self, timeout: float = 0.0) -> bytes:
            data = super().read(timeout)
            if data == wire[:half]:
                took_first.set()
                time.sleep(0.3)            # descheduled between the read and the decode
            return data

    tr = StallingTransport()
    tr.rx += [wire[:half], wire[half:]]
    link = Link(tr, CAL, clock=lambda: 0.0)
    results: dict[str, list] = {}
    first = threading.Thread(target=lambda: results.setdefault("first", link.poll()))
    first.start()
    assert took_first.wait(5.0)
    second = threading.Thread(target=lambda: results.setdefault("second", link.poll()))
    second.start()
    first.join(5.0)
    second.join(5.0)
    assert link.rx_errors == 0 and dict(link._decoder.errors) == {}
    assert len(results["first"]) + len(results["second"]) == 1 and link.status is not None


def test_estop_sends_neutral_and_the_estop_again_if_the_estop_write_fails() -> None:
    """The ESTOP write times out (half a frame may be on the wire): neutral goes out, then the ESTOP
    once more (the MABx latches it though it is now late); the drain still happens."""
    class FlakyTransport(FakeTransport):
        def __init__(self) -> None:
            super().__init__()
            self.calls = 0

        def write(self, data: bytes) -> None:
            self.calls += 1
            if self.calls == 1:
                raise TransportError("write timeout")   # the ESTOP frame times out once
            super().write(data)

    tr = FlakyTransport()
    link = Link(tr, CAL)
    link.estop(reason=1)
    sent = tr.sent()
    assert len(sent) == 2 and isinstance(sent[0], Command) and sent[0].is_neutral
    assert sent[1] == EStop(reason=1)
    assert tr.drains == 1 and link.estopped
    tr = FlakyTransport()
    tr.calls = 1                           # nothing fails: ESTOP and neutral, no repeat
    Link(tr, CAL).estop(reason=2)
    assert [type(m) for m in tr.sent()] == [EStop, Command]


def test_logging_from_the_link_never_waits_for_another_thread_writing_the_log(tmp_path) -> None:
    """The deadlock of Ctrl-C during `drive`: the main thread inside a log write, the stream thread in
    send() holding the link lock. send() must not wait for the log."""
    path = tmp_path / "link.mcap"
    log = McapLog(path)
    tr = FakeTransport()
    link = Link(tr, CAL, log=log)
    assert log._lock.acquire()             # the main thread is in the middle of a log write
    try:
        sender = threading.Thread(target=link.send_neutral, daemon=True)
        sender.start()
        sender.join(2.0)
        blocked = sender.is_alive()
    finally:
        log._lock.release()
    sender.join(5.0)
    assert not blocked, "send() waited for the log while holding the link lock"
    log.event("after")                     # the next writer writes what was queued meanwhile
    log.close()
    logged = [(t, m.get("type", m.get("event"))) for t, m in read_messages(path)]
    assert logged == [("/link/tx", "COMMAND"), ("/link/event", "after")]


def test_estop_does_not_hang_on_a_stuck_link_lock() -> None:
    """If another thread holds the link (a send stuck anywhere), estop() still writes ESTOP and neutral
    after a bounded wait instead of hanging (the signal handler runs it)."""
    tr = FakeTransport()
    link = Link(tr, CAL)                   # waits LinkTiming.estop_lock_timeout_s = 0.25 s
    release = threading.Event()
    holding = threading.Event()

    def hold() -> None:
        with link._lock:
            holding.set()
            release.wait(10.0)

    holder = threading.Thread(target=hold, daemon=True)
    holder.start()
    assert holding.wait(5.0)
    try:
        stopper = threading.Thread(target=link.estop, kwargs={"reason": 1}, daemon=True)
        stopper.start()
        stopper.join(3.0)
        assert not stopper.is_alive(), "estop() hung on the link lock"
    finally:
        release.set()
        holder.join(5.0)
    sent = tr.sent()
    assert isinstance(sent[0], EStop) and sent[0].reason == 1
    assert isinstance(sent[1], Command) and sent[1].is_neutral and link.estopped
    seqs = [f.seq for f in Decoder().feed(bytes(tr.tx)) if isinstance(f, Frame)]
    assert seqs == [0, 1]


def test_estop_fallback_is_not_overtaken_by_the_stuck_writers_next_frame() -> None:
    """The fallback runs when a send is stuck in the transport's write: the ESTOP waits for that write,
    and the stuck thread's next frame (a heartbeat, due after the stall) must not reach the wire before
    it with a lower seq, or the MABx drops the ESTOP as stale."""
    class LockedTransport(FakeTransport):
        def __init__(self) -> None:
            super().__init__()
            self.write_lock = threading.RLock()

        def write(self, data: bytes) -> None:
            with self.write_lock:
                super().write(data)

    tr = LockedTransport()
    link = Link(tr, CAL)
    stalled = threading.Event()

    def stuck_sender() -> None:   # holds the link and the port for 0.5 s, then its next frame wins the port
        with link._lock:
            with tr.write_lock:
                stalled.set()
                time.sleep(0.5)
                link.send(Heartbeat())

    sender = threading.Thread(target=stuck_sender, daemon=True)
    sender.start()
    assert stalled.wait(5.0)
    link.estop(reason=1)
    sender.join(5.0)
    frames = [f for f in Decoder().feed(bytes(tr.tx)) if isinstance(f, Frame)]
    seqs = [f.seq for f in frames]
    assert seqs == sorted(seqs), seqs            # on the wire in seq order: nothing is stale
    assert any(isinstance(f.message, EStop) for f in frames)


@pytest.mark.skipif(threading.current_thread() is not threading.main_thread(), reason="signals: main thread")
def test_signal_inside_an_mcap_record_leaves_the_log_readable(tmp_path) -> None:
    """SIGINT delivered while the mcap writer is half-way through a record: the exit waits until the
    record is complete, so the e-stop records written after it (at close) are readable."""
    path = tmp_path / "link.mcap"
    log = McapLog(path)
    link = Link(FakeTransport(), CAL, log=log)
    restore = link.install_signal_handlers()
    for _ in range(3):
        link.send_neutral()
    armed = [True]

    def prof(frame, event, arg):           # deliver SIGINT at one instant: inside the record's write
        if armed[0] and event == "call" and frame.f_code.co_name == "write4" and "mcap" in frame.f_code.co_filename:
            armed[0] = False
            os.kill(os.getpid(), signal.SIGINT)

    try:
        sys.setprofile(prof)
        with pytest.raises(SystemExit) as exc:
            link.send_neutral()
            for _ in range(100):           # the handler runs at the next bytecode boundary
                pass
    finally:
        sys.setprofile(None)
        restore()
        link.close()
        log.close()
    assert not armed[0], "the signal was never delivered inside the mcap writer"
    assert exc.value.code == 130 and link.estopped
    logged = [(t, m.get("type", m.get("event"))) for t, m in read_messages(path)]
    assert logged[:4] == [("/link/tx", "COMMAND")] * 4        # the interrupted record is complete
    assert ("/link/tx", "ESTOP") in logged and ("/link/event", "estop") in logged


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
