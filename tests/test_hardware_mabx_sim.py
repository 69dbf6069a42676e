"""The MABx simulator: its state machine with an injected clock, and ``atls mabx-sim`` as a process."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from hardware.calibration import load_calibration
from hardware.mabx_sim import EVENT_FIELDS, MabxConfig, MabxCore
from hardware.protocol import (DUPLICATE_WINDOW, ArmRequest, Command, Decoder, EStop, Frame, Heartbeat, MabxState,
                               Reason, Reset, Status, StatusFlag, decode_body, encode_frame)
from hardware.testing import PROTOCOL_MD, protocol_md_vectors, raw_frame, read_jsonl, start_mabx_sim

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
    tx.send(Heartbeat(), t + 0.2)              # the last frame
    assert [e["event"] for e in core.tick(t + 1.6999)] == ["neutral"] and core.state == MabxState.ARMED
    core.tick(t + 1.7)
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
    for bad, why, reason in ((outside, "outside the window", Reason.COMMAND_REJECTED_WINDOW),
                             (wrong_gear, "disagrees", Reason.COMMAND_REJECTED_GEAR)):
        ev = tx.send(bad, t)
        assert [e["event"] for e in ev if e["event"] == "rejected"] == ["rejected"] and why in ev[0]["why"]
        assert ev[0]["reason"] == reason.name and core.outbox[-1].reason == reason
        assert core.gear == 0
    # Reversal dwell: forward, neutral for 0.3 s, reverse is rejected; after 0.4 s it is accepted.
    tx.send(AHEAD, t + 0.05)
    tx.send(NEUTRAL, t + 0.10)
    tx.send(NEUTRAL, t + 0.25)
    ev = tx.send(ASTERN, t + 0.40)
    assert ev[0]["event"] == "rejected" and "in neutral" in ev[0]["why"]
    assert ev[0]["reason"] == "COMMAND_REJECTED_SHIFT"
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
    assert [e["event"] for e in ev] == ["duplicate"]        # seq seen before (PROTOCOL.md section 5)
    ev = core.receive(encode_frame(Frame(frame.seq + 1, int(t * 1000) - 100, NEUTRAL)), t + 0.02)
    assert [e["event"] for e in ev] == ["stale"]            # a new seq, but built before the last frame
    last_command_t = core.last_command_t
    ev = tx.send(NEUTRAL, t + 0.6, t_ms=int(t * 1000) + 50)   # built at t+0.05, arrived 550 ms later
    assert ev[0]["event"] == "late" and "command" not in [e["event"] for e in ev]
    assert core.last_command_t == last_command_t               # a late command refreshes nothing
    ev = core.receive(encode_frame(Frame(tx.seq, int((t + 0.6) * 1000), Status(
        state=2, reason=0, flags=0, ack_seq=0, rx_ok=0, rx_bad=0, rx_dropped=0, gear=0, throttle_mv=0, steer_mv=0))),
        t + 0.6)
    assert ev[0] == {"t": t + 0.6, "event": "bad_frame", "reason": "direction"}


# ---------------------------------------------------------------------------------------------- version 2
def send(core: MabxCore, seq: int, t_ms: int, msg, rx_ms: float | None = None) -> list[dict]:
    """One frame with an explicit seq and t_ms, received at ``rx_ms`` (default: its t_ms) on the MABx."""
    return core.receive(raw_frame(Frame(seq, t_ms, msg)), (t_ms if rx_ms is None else rx_ms) / 1000.0)


def doc_setup() -> MabxCore:
    """The set-up of PROTOCOL.md section 10's command-check vectors: ARMED, outputs in forward gear from
    the first COMMAND vector's payload (seq 4 at 1200 ms)."""
    first = next(v for v in protocol_md_vectors() if v.label == "COMMAND")
    ahead = decode_body(first.wire[1:-1]).message
    core = MabxCore(CAL, now=0.0)
    for seq, t_ms, msg in ((0, 1000, NEUTRAL), (1, 1050, NEUTRAL), (2, 1100, NEUTRAL), (3, 1150, ArmRequest(1)),
                           (4, 1200, ahead)):
        send(core, seq, t_ms, msg)
    assert core.state == MabxState.ARMED and (core.gear, core.throttle_mv, core.steer_mv) == (1, 3228, 2810)
    return core


def _outputs(core: MabxCore) -> tuple[int, int, int]:
    return core.gear, core.throttle_mv, core.steer_mv


def _status_vectors() -> dict[str, Status]:
    return {str(v.fields["reason"]): decode_body(v.wire[1:-1]).message for v in protocol_md_vectors()
            if v.kind == "vector" and v.label == "STATUS"}


def test_protocol_md_command_check_vectors() -> None:
    """Each reject line of PROTOCOL.md section 10 is refused with its reason (event, STATUS reason and the
    REJECTED flag, ack_seq = its seq), nothing is actuated and the watchdog is not refreshed; the accept
    line is applied. The STATUS answering the first RANGE and MISMATCH lines is the doc's STATUS vector."""
    lines = [v for v in protocol_md_vectors() if v.kind in ("reject", "accept")]
    status_vectors = _status_vectors()
    compared = set()
    for v in lines:
        core = doc_setup()
        before, last_command_t, rx_bad = _outputs(core), core.last_command_t, core.rx_bad
        core.outbox.clear()
        events = core.receive(v.wire, v.int_field("t_ms") / 1000.0)
        st = core.outbox[-1]
        assert st.ack_seq == v.int_field("seq") and st.state == MabxState.ARMED, v
        if v.kind == "accept":
            assert not st.flags & StatusFlag.REJECTED and st.flags & StatusFlag.OUTPUT_ACTIVE
            assert core.throttle_mv == v.fields["throttle_mv"] and core.last_command_t == 1.3
            continue
        names = [e["event"] for e in events]
        assert "command" not in names and names.count("rejected") == 1, (v, events)
        assert next(e for e in events if e["event"] == "rejected")["reason"] == v.label
        assert st.reason == Reason[v.label or ""] and st.flags & StatusFlag.REJECTED
        assert _outputs(core) == before and (st.gear, st.throttle_mv, st.steer_mv) == before
        assert core.last_command_t == last_command_t and core.rx_bad == rx_bad + 1
        if v.label in status_vectors and v.label not in compared:
            assert st == status_vectors[v.label], v.label
            compared.add(v.label)
    assert compared == {"COMMAND_REJECTED_RANGE", "COMMAND_REJECTED_MISMATCH"}
    assert {v.label for v in lines if v.kind == "reject"} == {
        r.name for r in Reason if r.name.startswith("COMMAND_REJECTED_")}


def test_out_of_range_and_inconsistent_commands_do_not_drive() -> None:
    """The issue's case: rpm 32767 and azimuth -3.28 rad, with steer_mv pointing the other way, was
    accepted and driven by version 1. Now each of range and consistency is refused, from ARMED, and a
    stream of such commands never moves the outputs; version-1 checks (the window) still come first."""
    core, tx, t = armed_core()
    tx.send(AHEAD, t)
    before = _outputs(core)
    port = CAL.to_axes(1200.0, -0.3).to_message()        # the millivolts of a turn one way ...
    cases = [(Command(rpm=32767, azimuth_e4=-32768, gear=1, throttle_mv=AHEAD.throttle_mv,
                      steer_mv=port.steer_mv), Reason.COMMAND_REJECTED_RANGE),
             (Command(rpm=AHEAD.rpm, azimuth_e4=-port.azimuth_e4, gear=1, throttle_mv=AHEAD.throttle_mv,
                      steer_mv=port.steer_mv), Reason.COMMAND_REJECTED_MISMATCH),   # ... labelled the other way
             (Command(rpm=-AHEAD.rpm, azimuth_e4=AHEAD.azimuth_e4, gear=-1, throttle_mv=ASTERN.throttle_mv,
                      steer_mv=AHEAD.steer_mv), Reason.COMMAND_REJECTED_SHIFT),
             (Command(rpm=AHEAD.rpm + 300, azimuth_e4=AHEAD.azimuth_e4, gear=1, throttle_mv=AHEAD.throttle_mv,
                      steer_mv=AHEAD.steer_mv), Reason.COMMAND_REJECTED_MISMATCH)]
    for k, (cmd, reason) in enumerate(cases):
        ev = core.receive(raw_frame(Frame(tx.seq, int((t + 0.01 * (k + 1)) * 1000), cmd)), t + 0.01 * (k + 1))
        tx.seq += 1
        assert [e["event"] for e in ev] == ["rejected"] and ev[0]["reason"] == reason.name, (cmd, ev)
        assert _outputs(core) == before and core.outbox[-1].reason == reason
    assert core.rx_bad == len(cases)


def test_protocol_md_estop_vectors_latch_whatever_the_verdict() -> None:
    """Version 1 dropped a late, stale or duplicate ESTOP and stayed ARMED, and the next COMMAND drove on.
    Each estop line of PROTOCOL.md: the sequence verdict is logged, then the ESTOP latches with neutral
    outputs in the same receive, and the next valid COMMAND does not drive."""
    lines = [v for v in protocol_md_vectors() if v.kind == "estop"]
    assert {v.label for v in lines} == {"duplicate", "stale", "late"}
    for v in lines:
        core = doc_setup()
        rx = v.int_field("rx_ms")
        ev = core.receive(v.wire, rx / 1000.0)
        ev = [e for e in ev if e["event"] != "drop"]          # seq 20 after 4 also logs the gap
        assert [e["event"] for e in ev][:3] == [v.label, "estop", "state"], (v, ev)
        assert ev[1]["check"] == v.label and ev[1]["seq"] == v.fields["seq"] and ev[2]["to"] == "ESTOP"
        assert core.state == MabxState.ESTOP and _outputs(core) == (0, 2500, 2500)
        assert core.outbox[-1].state == MabxState.ESTOP and core.outbox[-1].reason == Reason.ESTOP_FRAME
        assert core.rx_bad == 1 and core.ack_seq == 4          # not a valid frame: ack_seq stays
        ev = send(core, 30, rx + 20, AHEAD)
        command = next(e for e in ev if e["event"] == "command")
        assert core.state == MabxState.ESTOP and core.gear == 0 and not command["applied"]


def test_protocol_md_command_lost_vector_and_the_latch() -> None:
    """Version 1 stayed ARMED for ever on heartbeats alone, and drove on the next valid COMMAND. The
    PROTOCOL.md scenario: heartbeats only after the set-up -> neutral at 1450 ms, FAILSAFE (COMMAND_LOST)
    at exactly 2950 ms with the doc's STATUS vector; then latched: commands, heartbeats and ARM change
    nothing; RESET -> DISARMED; arming needs a new neutral stream after the RESET."""
    core = doc_setup()
    for k in range(8):
        send(core, 5 + k, 1400 + 200 * k, Heartbeat())
    assert core.command_timed_out and core.gear == 0 and core.state == MabxState.ARMED
    assert core.tick(2.9499) == [] and core.state == MabxState.ARMED
    ev = core.tick(2.95)
    assert [e["event"] for e in ev] == ["command_lost", "state"] and ev[1]["reason"] == "COMMAND_LOST"
    assert ev[0]["since_last_command"] == pytest.approx(1.75)
    assert core.outbox[-1] == _status_vectors()["COMMAND_LOST"]
    for k in range(4):                                # a laptop streaming again: nothing moves
        send(core, 13 + k, 3000 + 50 * k, AHEAD if k % 2 else NEUTRAL)
    send(core, 17, 3200, ArmRequest(1))
    assert core.state == MabxState.FAILSAFE and core.gear == 0 and core.reason == Reason.ARM_REFUSED_STATE
    assert [e["event"] for e in core.tick(10.0)] == ["link_lost"] and core.state == MabxState.FAILSAFE
    send(core, 18, 10_000, Reset())
    assert core.state == MabxState.DISARMED
    send(core, 19, 10_010, ArmRequest(1))            # the stream before the RESET does not count
    assert core.state == MabxState.DISARMED and core.reason == Reason.ARM_REFUSED_NO_STREAM
    for k in range(3):
        send(core, 20 + k, 10_050 + 50 * k, NEUTRAL)
    send(core, 23, 10_200, ArmRequest(1))
    assert core.state == MabxState.ARMED


def test_only_rejected_commands_also_fail_safe_at_the_bound() -> None:
    """A laptop whose every COMMAND is refused keeps the link alive; 250 ms + 1.5 s after the ARM the MABx
    fails safe (COMMAND_LOST), as with heartbeats only."""
    core, tx, t = armed_core()
    bad = Command(rpm=2000, azimuth_e4=0, gear=1, throttle_mv=AHEAD.throttle_mv, steer_mv=CAL.steer.centre_mv)
    events: list[dict] = []
    for k in range(1, 60):
        events += tx.send(bad, t + 0.05 * k)
    assert "command" not in [e["event"] for e in events] and "failsafe" not in [e["event"] for e in events]
    assert core.state == MabxState.FAILSAFE
    assert [e["reason"] for e in events if e["event"] == "state" and e["to"] == "FAILSAFE"] == ["COMMAND_LOST"]
    lost = next(e for e in events if e["event"] == "command_lost")
    assert t + 1.75 <= lost["t"] <= t + 1.8 + 1e-9       # at the first command received after the bound


def test_a_repeated_seq_is_a_duplicate_whatever_was_sent_in_between() -> None:
    """The same seq as an accepted COMMAND, with a new payload and a newer t_ms, is logged `duplicate`
    both straight after it and after a heartbeat went out in between (version 1: `stale`, in 1 run of 4
    of a 50 ms stream with 200 ms heartbeats)."""
    for heartbeat_between in (False, True):
        core, tx, t = armed_core()
        seq = tx.seq
        tx.send(AHEAD, t + 0.05)
        if heartbeat_between:
            tx.send(Heartbeat(), t + 0.06)
        ev = core.receive(encode_frame(Frame(seq, int((t + 0.08) * 1000), NEUTRAL)), t + 0.08)
        assert [e["event"] for e in ev] == ["duplicate"] and ev[0]["seq"] == seq, heartbeat_between
        assert core.gear == 1                              # the duplicate changed nothing
    assert DUPLICATE_WINDOW == 64


def test_arming_stream_counts_only_valid_commands_received_while_disarmed() -> None:
    """A neutral stream received during ESTOP does not arm right after the RESET (version 1: it did); a
    rejected COMMAND empties the stream."""
    core = MabxCore(CAL, now=0.0)
    tx = Sender(core)
    tx.send(EStop(2), 1.0)
    for k in range(4):
        tx.send(NEUTRAL, 1.05 + 0.05 * k)
    tx.send(Reset(), 1.25)
    tx.send(ArmRequest(1), 1.26)
    assert core.state == MabxState.DISARMED and core.reason == Reason.ARM_REFUSED_NO_STREAM
    assert core.outbox[-1].flags & StatusFlag.REJECTED
    for k in range(3):
        tx.send(NEUTRAL, 1.3 + 0.05 * k)
    tx.send(Command(rpm=0, azimuth_e4=0, gear=0, throttle_mv=2500, steer_mv=4490), 1.45)   # outside the window
    tx.send(NEUTRAL, 1.5)
    tx.send(ArmRequest(1), 1.51)
    assert core.reason == Reason.ARM_REFUSED_NO_STREAM
    tx.send(NEUTRAL, 1.55)
    tx.send(NEUTRAL, 1.6)
    tx.send(ArmRequest(1), 1.61)
    assert core.state == MabxState.ARMED


def test_arm0_outside_armed_and_reset_outside_a_latch_change_nothing() -> None:
    core = MabxCore(CAL, now=0.0)
    tx = Sender(core)
    tx.send(NEUTRAL, 1.0)
    ev = tx.send(ArmRequest(0), 1.01)
    assert [e["event"] for e in ev] == ["disarm_ignored"] and ev[0]["state"] == "DISARMED"
    st = core.outbox[-1]
    assert st.state == MabxState.DISARMED and st.reason == Reason.FIRST_FRAME and not st.flags & StatusFlag.REJECTED
    ev = tx.send(Reset(), 1.02)
    assert [e["event"] for e in ev] == ["reset_ignored"] and not core.outbox[-1].flags & StatusFlag.REJECTED


def test_rejected_flag_names_the_refused_frame_and_reason_is_sticky() -> None:
    core, tx, t = armed_core()
    tx.send(AHEAD, t)
    tx.send(Command(rpm=0, azimuth_e4=0, gear=0, throttle_mv=3000, steer_mv=2500), t + 0.01)
    st = core.outbox[-1]
    assert st.flags & StatusFlag.REJECTED and st.ack_seq == tx.seq - 1 and st.reason == Reason.COMMAND_REJECTED_GEAR
    core.tick(t + 0.11)                                 # the periodic STATUS still answers the same frame
    assert core.outbox[-1].flags & StatusFlag.REJECTED and core.outbox[-1].ack_seq == tx.seq - 1
    tx.send(AHEAD, t + 0.12)
    st = core.outbox[-1]
    assert not st.flags & StatusFlag.REJECTED and st.ack_seq == tx.seq - 1
    assert st.reason == Reason.COMMAND_REJECTED_GEAR     # sticky: only the flag says it is not this frame's


@pytest.mark.parametrize("how", ["watchdog", "disarm", "estop"])
def test_reversal_dwell_counts_from_any_neutral(how: str) -> None:
    """PROTOCOL.md section 6: the dwell starts when the outputs leave a gear, whatever took them there."""
    core, tx, t = armed_core()
    tx.send(AHEAD, t)
    if how == "watchdog":
        core.tick(t + 0.25)
        neutral_at = t + 0.25
    else:
        tx.send(ArmRequest(0) if how == "disarm" else EStop(2), t + 0.05)
        neutral_at = t + 0.05
        if how == "estop":
            tx.send(Reset(), t + 0.06)
        for k in range(3):
            tx.send(NEUTRAL, t + 0.07 + 0.05 * k)
        tx.send(ArmRequest(1), t + 0.2)
        assert core.state == MabxState.ARMED
    assert core.gear == 0
    ev = tx.send(ASTERN, neutral_at + 0.3)
    assert ev[0]["event"] == "rejected" and ev[0]["reason"] == "COMMAND_REJECTED_SHIFT", ev
    tx.send(ASTERN, neutral_at + 0.41)
    assert core.gear == -1


def _protocol_md_event_table() -> dict[str, tuple[str, ...]]:
    with open(PROTOCOL_MD, encoding="utf-8") as fh:
        text = fh.read()
    section = text[text.index("## 11."):text.index("## 12.")]
    rows = {}
    for name, fields in re.findall(r"^\| `(\w+)` \|([^|]*)\|", section, flags=re.M):
        rows[name] = tuple(re.findall(r"`(\w+)`", fields))
    return rows


def test_counters_overlap_exactly_as_protocol_md_section_4_says() -> None:
    """rx_ok / rx_bad / rx_dropped: a rejected COMMAND is in rx_ok and rx_bad; a corrupted frame in rx_bad
    and, at the next valid frame, rx_dropped; an overtaken frame in rx_dropped, then rx_bad (stale); a
    late frame in rx_bad only (its seq is tracked, not dropped); a duplicate in rx_bad only."""
    core = doc_setup()                                        # 5 valid frames, seq 0-4
    counts = lambda: (core.rx_ok, core.rx_bad, core.rx_dropped)  # noqa: E731
    assert counts() == (5, 0, 0)
    send(core, 5, 1210, Command(rpm=0, azimuth_e4=0, gear=0, throttle_mv=3000, steer_mv=2500))
    assert counts() == (6, 1, 0)                              # rejected under section 8: ok and bad
    wire = bytearray(raw_frame(Frame(6, 1220, Heartbeat())))
    wire[5] ^= 0x10                                           # a bit flip: the decoder rejects it
    core.receive(bytes(wire), 1.22)
    assert counts() == (6, 2, 0)
    send(core, 7, 1230, Heartbeat())
    assert counts() == (7, 2, 1)                              # ... and seq 6 shows as dropped
    send(core, 9, 1240, Heartbeat())                          # overtakes seq 8
    send(core, 8, 1235, Heartbeat())
    assert counts() == (8, 3, 2)                              # 8: dropped, then stale
    send(core, 10, 1250, Heartbeat(), rx_ms=1600)             # 350 ms late
    send(core, 11, 1610, Heartbeat())
    assert counts() == (9, 4, 2)                              # late: bad only; 11 follows 10, no gap
    send(core, 11, 1620, Heartbeat())
    assert counts() == (9, 5, 2)                              # duplicate: bad only
    core.tick(1.9)                                            # the periodic STATUS carries them
    st = core.outbox[-1]
    assert (st.rx_ok, st.rx_bad, st.rx_dropped) == (9, 5, 2)


def test_event_log_is_what_protocol_md_section_11_says() -> None:
    """The table of PROTOCOL.md section 11 is EVENT_FIELDS; a session that goes through every path emits
    every event listed, each with exactly its fields, and nothing else."""
    assert _protocol_md_event_table() == EVENT_FIELDS
    core = MabxCore(CAL, now=0.0)
    tx = Sender(core)
    events = list(core.tick(0.0))
    events += tx.send(ArmRequest(0), 1.0)                         # state, disarm_ignored
    events += tx.send(Reset(), 1.01)                              # reset_ignored
    events += tx.send(ArmRequest(1), 1.02)                        # arm_refused
    events += core.receive(b"\x00\x05\x01\x02\x03\x04\x00", 1.03)   # bad_frame
    for k in range(4):
        events += tx.send(NEUTRAL, 1.05 + 0.05 * k)               # command
    events += tx.send(ArmRequest(1), 1.25)                        # armed
    events += tx.send(Heartbeat(), 1.3)                           # heartbeat
    events += core.tick(1.5)                                      # neutral
    events += tx.send(AHEAD, 1.55)                                # command_resumed
    events += tx.send(Command(rpm=0, azimuth_e4=0, gear=0, throttle_mv=3000, steer_mv=2500), 1.56)  # rejected
    events += core.receive(encode_frame(Frame(tx.seq - 1, 1560, NEUTRAL)), 1.57)  # duplicate
    tx.seq += 1                                                    # drop
    events += tx.send(Heartbeat(), 1.58)
    events += core.receive(encode_frame(Frame(tx.seq - 2, 1500, NEUTRAL)), 1.59)  # stale (the dropped seq)
    events += tx.send(Heartbeat(), 1.9, t_ms=1600)                 # late
    events += tx.send(ArmRequest(0), 1.95)                        # disarmed
    events += tx.send(EStop(2), 2.0)                              # estop
    events += tx.send(Reset(), 2.05)                              # reset
    events += core.tick(4.0)                                      # link_lost (DISARMED)
    for k in range(4):
        events += tx.send(NEUTRAL, 4.0 + 0.05 * k)
    events += tx.send(ArmRequest(1), 4.2)
    for k in range(9):                                            # heartbeats only: command_lost
        events += tx.send(Heartbeat(), 4.4 + 0.2 * k)
    events += tx.send(Reset(), 6.05)
    for k in range(4):
        events += tx.send(NEUTRAL, 6.1 + 0.05 * k)
    events += tx.send(ArmRequest(1), 6.3)
    events += tx.send(AHEAD, 6.35)
    events += core.tick(8.0)                                      # failsafe
    assert {e["event"] for e in events} == set(EVENT_FIELDS)
    for e in events:
        assert set(e) == {"t", "event", *EVENT_FIELDS[e["event"]]}, e
        json.dumps(e)                                             # one JSON object per line


def test_late_estop_latches_in_the_running_simulator_within_one_cycle(sim) -> None:
    """Through `atls mabx-sim`: arm with raw frames, then write an ESTOP whose t_ms is 600 ms old (a write
    that blocked). The log shows `late`, then `estop` with check `late`, then ESTOP; the time from the
    write to the `estop` event is the ESTOP bound of PROTOCOL.md section 7 (one 10 ms cycle), plus this
    machine's scheduling (the upper bound allows 250 ms on a loaded 2-core machine)."""
    _, pty, log = sim
    fd = os.open(pty, os.O_RDWR | os.O_NOCTTY)
    try:
        t0 = time.monotonic()
        seq = 0

        def write(msg, age_ms: float = 0.0) -> float:
            """Write one frame built ``age_ms`` ago; returns the time just before the write."""
            nonlocal seq
            before = time.monotonic()
            os.write(fd, encode_frame(Frame(seq, int((before - t0) * 1000 - age_ms), msg)))
            seq += 1
            return before

        time.sleep(0.01)                       # t_ms from 10 ms, so the ESTOP's cannot be negative
        for _ in range(4):
            write(NEUTRAL)
            time.sleep(0.05)
        write(ArmRequest(1))
        assert _wait_for(lambda: any(e["event"] == "armed" for e in read_jsonl(log)), 10)
        write(AHEAD)
        time.sleep(0.7)                        # the last frame; the ESTOP below is built 0.6 s ago
        written = write(EStop(1), age_ms=600.0)
        assert _wait_for(lambda: any(e["event"] == "estop" for e in read_jsonl(log)), 10)
    finally:
        os.close(fd)
    events = read_jsonl(log)
    i = next(k for k, e in enumerate(events) if e["event"] == "estop")
    assert events[i - 1]["event"] == "late" and events[i - 1]["type"] == "ESTOP"
    assert events[i]["check"] == "late" and events[i + 1]["to"] == "ESTOP"
    delay = events[i]["t"] - written
    print(f"measured: late ESTOP latched {1000 * delay:.2f} ms after the write")
    assert 0.0 <= delay <= 0.25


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


@pytest.mark.parametrize("lost_ms", [None, 500])
def test_heartbeat_only_session_fails_safe_in_the_running_simulator(tmp_path, lost_ms) -> None:
    """Through `atls mabx-sim` (and its --command-lost-ms): armed, then heartbeats only at 200 ms. The
    outputs go neutral 250 ms after the ARM and the MABx latches FAILSAFE (COMMAND_LOST) 1.5 s (or the
    given bound) later; a COMMAND after that drives nothing. Lower bounds are exact by design; the
    upper bounds allow 250 ms of scheduling on a loaded 2-core machine."""
    log = str(tmp_path / "sim.jsonl")
    proc, pty = start_mabx_sim(log, *(() if lost_ms is None else ("--command-lost-ms", str(lost_ms))))
    bound = 1.5 if lost_ms is None else lost_ms / 1000.0
    fd = os.open(pty, os.O_RDWR | os.O_NOCTTY)
    try:
        t0, seq = time.monotonic(), 0

        def write(msg) -> None:
            nonlocal seq
            os.write(fd, encode_frame(Frame(seq, int((time.monotonic() - t0) * 1000), msg)))
            seq += 1

        for _ in range(4):
            write(NEUTRAL)
            time.sleep(0.05)
        write(ArmRequest(1))
        assert _wait_for(lambda: any(e["event"] == "armed" for e in read_jsonl(log)), 10)
        end = time.monotonic() + bound + 0.6
        while time.monotonic() < end:
            write(Heartbeat())
            time.sleep(0.2)
        write(AHEAD)
        assert _wait_for(lambda: any(e["event"] == "command" and e["state"] == "FAILSAFE"
                                     for e in read_jsonl(log)), 10)
    finally:
        os.close(fd)
        proc.terminate()
        proc.wait(timeout=10)
    events = read_jsonl(log)
    armed = next(e["t"] for e in events if e["event"] == "armed")
    neutral = next(e["t"] for e in events if e["event"] == "neutral")
    lost = next(e for e in events if e["event"] == "command_lost")
    assert next(e for e in events if e["event"] == "state" and e["to"] == "FAILSAFE")["reason"] == "COMMAND_LOST"
    print(f"measured: neutral {1000 * (neutral - armed):.1f} ms after the ARM, FAILSAFE (COMMAND_LOST) "
          f"{1000 * (lost['t'] - armed):.1f} ms after the ARM (bound {250 + 1000 * bound:.0f} ms)")
    assert 0.25 <= neutral - armed <= 0.25 + 0.25
    assert 0.25 + bound <= lost["t"] - armed <= 0.25 + bound + 0.25
    assert "failsafe" not in [e["event"] for e in events]          # the link stayed up throughout
    assert not any(e["event"] == "command" and e["applied"] for e in events)
