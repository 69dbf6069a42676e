"""The MABx simulator: its state machine with an injected clock, and ``atls mabx-sim`` as a process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from hardware.calibration import load_calibration
from hardware.mabx_sim import MabxConfig, MabxCore
from hardware.protocol import (ArmRequest, Command, Decoder, EStop, Frame, Heartbeat, MabxState, Reason, Reset,
                               Status, StatusFlag, encode_frame)
from hardware.testing import read_jsonl, start_mabx_sim

CAL = load_calibration()
NEUTRAL = Command(rpm=0, azimuth_e4=0, gear=0, throttle_mv=CAL.throttle.neutral_mv, steer_mv=CAL.steer.centre_mv)
AHEAD = CAL.to_axes(1200.0, 0.1).to_message()
ASTERN = CAL.to_axes(-1200.0, 0.0).to_message()


class Sender:
    """Builds frames like a laptop would, with its own seq and clock in ms."""

    def __init__(self, core: MabxCore) -> None:
        self.core = core
        self.seq = 0

    def send(self, msg, now: float, t_ms: int | None = None) -> list[dict]:
        frame = Frame(self.seq, int(now * 1000) if t_ms is None else t_ms, msg)
        self.seq = (self.seq + 1) & 0xFFFF
        return self.core.receive(encode_frame(frame), now)


def armed_core(t: float = 10.0) -> tuple[MabxCore, Sender, float]:
    core = MabxCore(CAL, MabxConfig(), now=0.0)
    tx = Sender(core)
    for k in range(4):
        tx.send(NEUTRAL, t + 0.05 * k)
    t += 0.2
    events = tx.send(ArmRequest(1), t)
    assert core.state == MabxState.ARMED, events
    return core, tx, t


def test_boot_to_disarmed_on_first_frame_and_status_after_each_command() -> None:
    core = MabxCore(CAL, now=0.0)
    assert core.state == MabxState.BOOT
    core.outbox.clear()
    Sender(core).send(NEUTRAL, 1.0)
    assert core.state == MabxState.DISARMED
    assert core.outbox and core.outbox[-1].ack_seq == 0 and core.outbox[-1].state == MabxState.DISARMED


def test_command_watchdog_is_exactly_250ms_and_commands_resume() -> None:
    core, tx, t = armed_core()
    tx.send(AHEAD, t + 0.05)
    assert core.gear == 1 and core.output_active
    assert [e["event"] for e in core.tick(t + 0.05 + 0.2499)] == []
    ev = core.tick(t + 0.05 + 0.25)
    assert [e["event"] for e in ev] == ["neutral"] and core.gear == 0
    assert core.state == MabxState.ARMED and core.outbox[-1].flags & StatusFlag.COMMAND_TIMEOUT
    tx.send(AHEAD, t + 0.5)
    assert core.gear == 1 and core.reason == Reason.COMMAND_RESUMED


def test_command_watchdog_starts_at_arm_without_any_command() -> None:
    """ARMED, then only heartbeats: COMMAND_TIMEOUT exactly 250 ms after the ARM (PROTOCOL.md section 6)."""
    core, tx, t = armed_core()
    assert not core.output_active
    tx.send(Heartbeat(), t + 0.1)
    assert [e["event"] for e in core.tick(t + 0.2499)] == []
    ev = core.tick(t + 0.25)
    assert [e["event"] for e in ev] == ["neutral"] and core.reason == Reason.COMMAND_TIMEOUT
    assert core.state == MabxState.ARMED and core.outbox[-1].flags & StatusFlag.COMMAND_TIMEOUT
    assert core.outbox[-1].reason == Reason.COMMAND_TIMEOUT
    assert core.tick(t + 0.6) == []                 # once, not every tick
    tx.send(AHEAD, t + 0.7)
    assert core.gear == 1 and core.reason == Reason.COMMAND_RESUMED


def test_link_watchdog_failsafe_is_latched_until_reset() -> None:
    core, tx, t = armed_core()
    tx.send(AHEAD, t)
    tx.send(Heartbeat(), t + 1.0)              # heartbeats keep the link, not the outputs
    assert core.gear == 0 and core.state == MabxState.ARMED
    assert core.tick(t + 2.4999) == [] and core.state == MabxState.ARMED
    core.tick(t + 2.5)
    assert core.state == MabxState.FAILSAFE and core.reason == Reason.LINK_TIMEOUT
    # The sender is forgotten; a new one (seq 0) is accepted, but commands and ARM do nothing until RESET.
    tx2 = Sender(core)
    for k in range(4):
        tx2.send(AHEAD, t + 3 + 0.05 * k)
    assert core.state == MabxState.FAILSAFE and core.gear == 0
    tx2.send(Reset(), t + 3.3)
    assert core.state == MabxState.DISARMED


def test_link_loss_while_disarmed_does_not_latch() -> None:
    core = MabxCore(CAL, now=0.0)
    Sender(core).send(NEUTRAL, 1.0)
    ev = core.tick(2.6)
    assert core.state == MabxState.DISARMED and [e["event"] for e in ev] == ["link_lost"]


def test_estop_from_every_state_is_immediate_and_latched() -> None:
    for setup in ("boot", "disarmed", "armed"):
        if setup == "armed":
            core, tx, t = armed_core()
            tx.send(AHEAD, t)
        else:
            core = MabxCore(CAL, now=0.0)
            tx, t = Sender(core), 1.0
            if setup == "disarmed":
                tx.send(NEUTRAL, t)
        tx.send(EStop(1), t + 0.01)
        assert core.state == MabxState.ESTOP and core.gear == 0 and core.throttle_mv == CAL.throttle.neutral_mv
        tx.send(ArmRequest(1), t + 0.02)
        assert core.state == MabxState.ESTOP
        tx.send(Reset(), t + 0.03)
        assert core.state == MabxState.DISARMED


def test_arm_refusals() -> None:
    core = MabxCore(CAL, now=0.0)
    tx = Sender(core)
    tx.send(ArmRequest(1), 1.0)
    assert core.state == MabxState.DISARMED and core.reason == Reason.ARM_REFUSED_NO_STREAM
    for k in range(4):
        tx.send(AHEAD, 1.1 + 0.05 * k)
    tx.send(ArmRequest(1), 1.35)
    assert core.reason == Reason.ARM_REFUSED_NOT_NEUTRAL and core.gear == 0
    for k in range(4):
        tx.send(NEUTRAL, 1.4 + 0.05 * k)
    tx.send(ArmRequest(1), 1.95)       # 400 ms after the last command: not live any more
    assert core.reason == Reason.ARM_REFUSED_NO_STREAM
    tx.send(NEUTRAL, 2.0)
    tx.send(NEUTRAL, 2.05)
    tx.send(NEUTRAL, 2.1)
    tx.send(ArmRequest(1), 2.15)
    assert core.state == MabxState.ARMED
    tx.send(ArmRequest(1), 2.2)
    assert core.reason == Reason.ARM_REFUSED_STATE and core.state == MabxState.ARMED


def test_command_content_checks() -> None:
    core, tx, t = armed_core()
    lo, hi = CAL.throttle.window
    outside = Command(rpm=2000, azimuth_e4=0, gear=1, throttle_mv=hi + 1, steer_mv=CAL.steer.centre_mv)
    wrong_gear = Command(rpm=0, azimuth_e4=0, gear=0, throttle_mv=3000, steer_mv=CAL.steer.centre_mv)
    for bad, why in ((outside, "outside the window"), (wrong_gear, "disagrees")):
        ev = tx.send(bad, t)
        assert [e["event"] for e in ev if e["event"] == "rejected"] == ["rejected"] and why in ev[0]["why"]
        assert core.gear == 0
    # Reversal dwell: forward, neutral for 0.3 s, reverse is rejected; after 0.4 s it is accepted.
    tx.send(AHEAD, t + 0.05)
    tx.send(NEUTRAL, t + 0.10)
    tx.send(NEUTRAL, t + 0.25)
    ev = tx.send(ASTERN, t + 0.40)
    assert ev[0]["event"] == "rejected" and "in neutral" in ev[0]["why"]
    tx.send(NEUTRAL, t + 0.45)
    tx.send(ASTERN, t + 0.55)
    assert core.gear == -1


def test_duplicates_stale_and_late_frames_are_rejected() -> None:
    core, tx, t = armed_core()
    frame = Frame(tx.seq, int(t * 1000), AHEAD)
    tx.seq += 1
    core.receive(encode_frame(frame), t)
    ev = core.receive(encode_frame(frame), t + 0.01)
    assert [e["event"] for e in ev] == ["duplicate"]
    ev = core.receive(encode_frame(Frame(frame.seq - 2, int(t * 1000) - 100, NEUTRAL)), t + 0.02)
    assert [e["event"] for e in ev] == ["stale"]
    last_command_t = core.last_command_t
    ev = tx.send(NEUTRAL, t + 0.6, t_ms=int(t * 1000) + 50)   # built at t+0.05, arrived 550 ms later
    assert ev[0]["event"] == "late" and "command" not in [e["event"] for e in ev]
    assert core.last_command_t == last_command_t               # a late command refreshes nothing
    ev = core.receive(encode_frame(Frame(tx.seq, int((t + 0.6) * 1000), Status(
        state=2, reason=0, flags=0, ack_seq=0, rx_ok=0, rx_bad=0, rx_dropped=0, gear=0, throttle_mv=0, steer_mv=0))),
        t + 0.6)
    assert ev[0] == {"t": t + 0.6, "event": "bad_frame", "reason": "direction"}


# ---------------------------------------------------------------------------------------------- process
_SENDER = textwrap.dedent("""
    import sys, time
    from hardware.calibration import load_calibration
    from hardware.link import Link
    from hardware.transport import SerialTransport
    link = Link(SerialTransport(sys.argv[1]), load_calibration())
    link.arm()
    link.set_target(1200.0, 0.1)
    link.start_stream("shape")
    print("streaming", flush=True)
    time.sleep(60)
""")


@pytest.fixture
def sim(mabx_sim):
    return mabx_sim


def _wait_for(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return False


def test_mabx_sim_prints_the_pty_and_answers_with_status(tmp_path) -> None:
    """Through the real ``atls`` console entry point (``atls_gym.cli``)."""
    log = str(tmp_path / "sim.jsonl")
    proc, pty = start_mabx_sim(log, full=True)
    try:
        _answers_with_status(pty, log)
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert proc.returncode == 0     # SIGTERM is a clean stop


def _answers_with_status(pty: str, log: str) -> None:
    assert os.path.exists(pty)
    fd = os.open(pty, os.O_RDWR | os.O_NOCTTY)
    try:
        os.write(fd, encode_frame(Frame(0, 5, Heartbeat())))
        dec, got = Decoder(), []
        end = time.monotonic() + 10
        while not got and time.monotonic() < end:
            import select
            if select.select([fd], [], [], 0.2)[0]:
                got = [f for f in dec.feed(os.read(fd, 256)) if isinstance(f, Frame)]
        assert got and isinstance(got[0].message, Status)
    finally:
        os.close(fd)
    assert _wait_for(lambda: any(e["event"] == "heartbeat" for e in read_jsonl(log)), 10)
    assert read_jsonl(log)[0]["event"] == "boot"


def test_killing_the_sender_neutral_then_failsafe_measured(sim) -> None:
    """A real sender process streams at 20 Hz, then is SIGKILLed (no e-stop possible). The simulator's
    own monotonic time stamps must show neutral 250 ms after the last command and failsafe 1.5 s after
    the last frame. Lower bounds are exact by design (the simulator never fires early); the upper bounds
    allow 250 ms of scheduling delay on a loaded 2-core machine (typical: under 2 ms)."""
    proc, pty, log = sim
    sender = subprocess.Popen([sys.executable, "-c", _SENDER, pty], stdout=subprocess.PIPE, text=True)
    try:
        assert sender.stdout.readline().strip() == "streaming"
        assert _wait_for(lambda: sum(e["event"] == "command" and e["applied"] for e in read_jsonl(log)) >= 10, 20)
        sender.send_signal(signal.SIGKILL)
        sender.wait(timeout=5)
        assert _wait_for(lambda: any(e["event"] == "failsafe" for e in read_jsonl(log)), 10)
    finally:
        if sender.poll() is None:
            sender.kill()
    events = read_jsonl(log)
    last_cmd = max(e["t"] for e in events if e["event"] == "command")
    last_frame = max(e["t"] for e in events if e["event"] in ("command", "heartbeat"))
    neutral = next(e for e in events if e["event"] == "neutral")
    failsafe = next(e for e in events if e["event"] == "failsafe")
    d_neutral, d_failsafe = neutral["t"] - last_cmd, failsafe["t"] - last_frame
    print(f"measured: neutral {1000 * d_neutral:.1f} ms after the last command, "
          f"failsafe {1000 * d_failsafe:.1f} ms after the last frame")
    assert 0.25 <= d_neutral <= 0.25 + 0.25
    assert 1.5 <= d_failsafe <= 1.5 + 0.25
    assert not any(e["event"] == "command" and e["applied"] for e in events if e["t"] > neutral["t"])
