"""The wire codec: CRC, layouts, test vectors, and property-based tests of the decoder."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hardware.calibration import load_calibration
from hardware.protocol import (DUPLICATE_WINDOW, LAYOUTS, MAX_ENCODED_LEN, PROTOCOL_VERSION, ArmRequest, Command,
                               Decoder, EncodeError, EStop, Frame, FrameError, Heartbeat, MabxState, MsgType, Reason,
                               Reset, SequenceTracker, Status, StatusFlag, azimuth_to_wire, crc16_mcrf4xx,
                               decode_body, encode_frame)
from hardware.testing import protocol_md_vectors, raw_frame

PROTOCOL_MD = Path(__file__).resolve().parents[1] / "hardware" / "PROTOCOL.md"
CAL = load_calibration()

# Deterministic: a fixed derandomised search, no example database, so a run on any machine is the same run.
PROPS = settings(derandomize=True, database=None, max_examples=150, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow])

u8, u16, u32 = st.integers(0, 0xFF), st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF)


@st.composite
def commands(draw: st.DrawFn) -> Command:
    gear = draw(st.sampled_from([-1, 0, 1]))
    rpm = 0 if gear == 0 else gear * draw(st.integers(1, 0x7FFF))
    return Command(rpm=rpm, azimuth_e4=draw(st.integers(-0x8000, 0x7FFF)), gear=gear, throttle_mv=draw(u16),
                   steer_mv=draw(u16))


messages = st.one_of(
    commands(), st.just(Heartbeat()), st.builds(ArmRequest, arm=st.integers(0, 1)), st.builds(EStop, reason=u8),
    st.just(Reset()),
    st.builds(Status, state=st.integers(0, 4), reason=st.sampled_from(list(Reason)), flags=u8, ack_seq=u16,
              rx_ok=u16, rx_bad=u16, rx_dropped=u16, gear=st.integers(-1, 1), throttle_mv=u16, steer_mv=u16))
frames = st.builds(Frame, seq=u16, t_ms=u32, message=messages)


def decode_all(data: bytes) -> list[Frame | FrameError]:
    return list(Decoder().feed(data))


def valid(items: list[Frame | FrameError]) -> list[Frame]:
    return [x for x in items if isinstance(x, Frame)]


# ------------------------------------------------------------------------------------------- fixed facts
def test_crc16_mcrf4xx_check_value() -> None:
    assert crc16_mcrf4xx(b"123456789") == 0x6F91


def test_layout_bytes_are_distinct_and_tabulated_in_protocol_md() -> None:
    assert len(set(LAYOUTS.values())) == len(LAYOUTS)
    text = PROTOCOL_MD.read_text()
    for mtype, byte in LAYOUTS.items():
        # The table row: | 0x01 | COMMAND | ... | 0x71 |
        row = re.search(rf"\|\s*0x{mtype.value:02X}\s*\|\s*{mtype.name}\s*\|.*\|\s*0x([0-9A-F]{{2}})\s*\|", text)
        assert row, f"PROTOCOL.md has no table row for {mtype.name}"
        assert int(row.group(1), 16) == byte, f"PROTOCOL.md layout byte of {mtype.name} is stale"


def _message_fields(frame: Frame) -> dict[str, int | str]:
    """A decoded frame as PROTOCOL.md's ``key=value`` lines write it (state and reason by name)."""
    out: dict[str, int | str] = {"seq": frame.seq, "t_ms": frame.t_ms}
    for f in dataclasses.fields(frame.message):
        out[f.name] = getattr(frame.message, f.name)
    if isinstance(frame.message, Status):
        out["state"], out["reason"] = MabxState(frame.message.state).name, Reason(frame.message.reason).name
    return out


def test_protocol_md_test_vectors_decode_to_what_they_say() -> None:
    """Every vector line of PROTOCOL.md section 10: the hex decodes to exactly the fields written beside it
    (every field, none missing), re-encodes to the same bytes, and every message type and every reason
    code added in version 2 appears. COMMAND vectors are what the laptop would send: they pass section 8."""
    vectors = protocol_md_vectors()
    seen_types, seen_reasons = set(), set()
    for v in vectors:
        assert v.wire[0] == 0 and v.wire[-1] == 0
        frame = decode_body(v.wire[1:-1])
        assert raw_frame(frame) == v.wire
        given = {k: val for k, val in v.fields.items() if k != "rx_ms"}
        assert _message_fields(frame) == given, v
        if v.kind == "vector":
            assert frame.message.TYPE.name == v.label and encode_frame(frame) == v.wire
            seen_types.add(v.label)
            if isinstance(frame.message, Command):
                assert CAL.check_command(frame.message) is None, v
            if isinstance(frame.message, Status):
                seen_reasons.add(Reason(frame.message.reason))
        elif v.kind == "reject":
            seen_reasons.add(Reason[v.label or ""])
        elif v.kind == "estop":
            assert isinstance(frame.message, EStop) and v.label in ("duplicate", "stale", "late")
    assert seen_types == {t.name for t in MsgType}
    new_in_v2 = {r for r in Reason if r >= Reason.COMMAND_REJECTED_WINDOW}
    assert new_in_v2 <= seen_reasons, new_in_v2 - seen_reasons
    assert {v.kind for v in vectors} == {"vector", "reject", "accept", "estop"}


def test_protocol_md_tables_match_the_code() -> None:
    """The reason codes, the flag bits, the version, the frame sizes and the hand-checkable CRC that
    PROTOCOL.md states are the code's."""
    text = PROTOCOL_MD.read_text()
    reasons = {int(c): n for c, n in re.findall(r"^\| (\d+) \| ([A-Z_]+) \| ", text, flags=re.M)}
    assert reasons == {int(r): r.name for r in Reason}
    flags = {int(m, 16): n for m, n in re.findall(r"^\| \d \| 0x([0-9A-F]{2}) \| ([A-Z_]+) \| ", text, flags=re.M)}
    assert flags == {int(f): f.name for f in StatusFlag}
    reserved = re.search(r"^\| 3–7 \| 0x([0-9A-F]{2}) \| reserved", text, flags=re.M)
    assert reserved and int(reserved.group(1), 16) == 0xFF & ~sum(StatusFlag)
    assert re.search(rf"^# .*, version {PROTOCOL_VERSION}$", text, flags=re.M)
    assert f"`version == {PROTOCOL_VERSION}`" in text and f"protocol version = {PROTOCOL_VERSION}" in text
    largest = re.search(r"the largest frame is \*\*(\d+) bytes on the wire\*\*", text)
    assert largest and int(largest.group(1)) == MAX_ENCODED_LEN + 2
    status = Status(state=0, reason=0, flags=0, ack_seq=0, rx_ok=0, rx_bad=0, rx_dropped=0, gear=0, throttle_mv=0,
                    steer_mv=0)
    assert len(encode_frame(Frame(0xFFFF, 0xFFFFFFFF, status))) == MAX_ENCODED_LEN + 2
    assert f"the longest encoded body is **{MAX_ENCODED_LEN} bytes**" in text
    m = re.search(r"the first COMMAND's body is `([0-9a-f ]+)`, and its CRC over\s+`([0-9a-f]{2})` \+ body is "
                  r"0x([0-9a-f]{4})", text)
    assert m, "PROTOCOL.md lost its hand-checkable CRC sentence"
    body, layout, crc = bytes.fromhex(m.group(1)), int(m.group(2), 16), int(m.group(3), 16)
    assert layout == LAYOUTS[MsgType.COMMAND] and crc16_mcrf4xx(bytes([layout]) + body) == crc
    first = next(v for v in protocol_md_vectors() if v.label == "COMMAND")
    from cobs import cobs
    assert first.wire == b"\x00" + cobs.encode(body + crc.to_bytes(2, "little")) + b"\x00"


def test_known_frame_bytes() -> None:
    """A hand-checkable frame: COMMAND seq 1, t 1000 ms, 1000 RPM ahead, 1001e-4 rad (PROTOCOL.md's first)."""
    frame = Frame(seq=1, t_ms=1000, message=Command(rpm=1000, azimuth_e4=1001, gear=1, throttle_mv=3228,
                                                     steer_mv=2810))
    wire = encode_frame(frame)
    body = bytes([PROTOCOL_VERSION, 0x01, 1, 0, 0xE8, 0x03, 0, 0, 0xE8, 0x03, 0xE9, 0x03, 1, 0x9C, 0x0C, 0xFA, 0x0A])
    crc = crc16_mcrf4xx(bytes([LAYOUTS[MsgType.COMMAND]]) + body)
    assert decode_body(wire[1:-1]) == frame
    from cobs import cobs
    assert wire == b"\x00" + cobs.encode(body + crc.to_bytes(2, "little")) + b"\x00"


def test_encoder_rejects_out_of_range_and_non_finite() -> None:
    with pytest.raises(EncodeError, match="throttle_mv"):
        encode_frame(Frame(0, 0, Command(rpm=0, azimuth_e4=0, gear=0, throttle_mv=70000, steer_mv=0)))
    with pytest.raises(EncodeError, match="gear"):
        encode_frame(Frame(0, 0, Command(rpm=0, azimuth_e4=0, gear=2, throttle_mv=0, steer_mv=0)))
    with pytest.raises(EncodeError, match="disagrees"):
        encode_frame(Frame(0, 0, Command(rpm=-700, azimuth_e4=0, gear=1, throttle_mv=0, steer_mv=0)))
    with pytest.raises(EncodeError, match="seq"):
        encode_frame(Frame(70000, 0, Heartbeat()))
    with pytest.raises(EncodeError, match="integer"):
        encode_frame(Frame(0, 0, Command(rpm=1.5, azimuth_e4=0, gear=1, throttle_mv=0, steer_mv=0)))  # type: ignore
    with pytest.raises(EncodeError, match="magic"):
        encode_frame(Frame(0, 0, Reset(magic=1)))
    for bad in (math.nan, math.inf, -math.inf, 4.0):
        with pytest.raises(EncodeError, match="azimuth"):
            azimuth_to_wire(bad)


def test_status_with_an_unknown_reason_code_is_a_field_error() -> None:
    """A CRC-valid STATUS whose reason is not in the table is rejected like any out-of-range field."""
    good = Status(state=1, reason=int(Reason.COMMAND_RESUMED), flags=0, ack_seq=0, rx_ok=0, rx_bad=0,
                  rx_dropped=0, gear=0, throttle_mv=2500, steer_mv=2500)
    assert decode_body(encode_frame(Frame(0, 0, good))[1:-1]).message == good
    for reason in (max(Reason) + 1, 0xFF):
        bad = Status(state=1, reason=reason, flags=0, ack_seq=0, rx_ok=0, rx_bad=0, rx_dropped=0, gear=0,
                     throttle_mv=2500, steer_mv=2500)
        with pytest.raises(EncodeError, match="reason"):
            encode_frame(Frame(0, 0, bad))
        with pytest.raises(FrameError) as exc:
            decode_body(raw_frame(Frame(0, 0, bad))[1:-1])
        assert exc.value.reason == "field"


# ------------------------------------------------------------------------------------------- properties
@PROPS
@given(frames)
def test_round_trip(frame: Frame) -> None:
    wire = encode_frame(frame)
    assert wire.count(0) == 2 and wire[0] == 0 and wire[-1] == 0  # 0x00 only delimits
    assert len(wire) <= MAX_ENCODED_LEN + 2
    assert decode_all(wire) == [frame]


@PROPS
@given(frames)
def test_every_single_bit_flip_is_rejected(frame: Frame) -> None:
    wire = encode_frame(frame)
    for bit in range(8 * len(wire)):
        bad = bytearray(wire)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert valid(decode_all(bytes(bad))) == [], f"bit {bit} flipped and still accepted"


@PROPS
@given(st.binary(max_size=300), frames, frames)
def test_resynchronises_after_garbage(garbage: bytes, first: Frame, second: Frame) -> None:
    items = decode_all(garbage + encode_frame(first) + encode_frame(second))
    # Random garbage could in principle hold a valid frame; what matters is that both real ones come out
    # intact, in order, at the end.
    assert valid(items)[-2:] == [first, second]


@PROPS
@given(st.binary(max_size=2000), st.lists(st.integers(1, 64), max_size=40))
def test_arbitrary_bytes_never_raise_and_memory_stays_bounded(data: bytes, cuts: list[int]) -> None:
    d = Decoder()
    pos = 0
    for n in cuts + [len(data)]:
        for item in d.feed(data[pos:pos + n]):
            assert isinstance(item, (Frame, FrameError))
        assert d.buffered <= MAX_ENCODED_LEN
        pos += n


def test_long_run_without_delimiter_is_dropped_and_the_next_frame_decodes() -> None:
    d = Decoder()
    frame = Frame(5, 6, Heartbeat())
    items = list(d.feed(b"\x01" * 10_000)) + list(d.feed(encode_frame(frame)))
    assert d.buffered == 0
    assert valid(items) == [frame]
    assert d.errors == {"overflow": 1}


@PROPS
@given(st.lists(st.tuples(st.sampled_from(["send", "drop", "dup", "old"]), st.integers(0, 10_000)), min_size=1,
                max_size=60), u16, u32)
def test_drops_duplicates_and_stale_frames_are_detected(ops: list[tuple[str, int]], seq0: int, t0: int) -> None:
    """A channel that drops, duplicates and re-delivers old frames: the tracker accepts each new frame
    once, counts every missing one, rejects a re-delivered frame as a duplicate (however many frames came
    after it, within the window) and a dropped frame that turns up after later ones as stale."""
    tracker = SequenceTracker(max_latency_ms=250)
    seq, t_ms, rx = seq0, t0, 0.0
    delivered: list[tuple[int, int]] = []
    dropped: list[tuple[int, int]] = []
    missing_true = missing_seen = pending = 0
    for op, pick in ops:
        rx += 50.0
        t_ms = (t_ms + 50) & 0xFFFFFFFF  # the sender's clock runs whatever the channel does
        if op in ("send", "drop"):
            seq = (seq + 1) & 0xFFFF
            if op == "drop":
                pending += 1
                if delivered:
                    dropped.append((seq, t_ms))
                continue
            v = tracker.check(seq, t_ms, rx)
            assert v.ok
            missing_seen += v.dropped
            if delivered:  # drops before the first delivered frame cannot be seen, by design
                missing_true += pending
            pending = 0
            delivered.append((seq, t_ms))
        elif op == "dup" and delivered:
            assert tracker.check(*delivered[pick % len(delivered)], rx).reason == "duplicate"
        elif op == "old" and dropped and ((dropped[-1][0] - tracker.last_seq) & 0xFFFF) >= 0x8000:
            assert tracker.check(*dropped[pick % len(dropped)], rx).reason == "stale"
    assert missing_seen == missing_true


def test_a_repeated_seq_is_a_duplicate_whatever_was_sent_in_between() -> None:
    """PROTOCOL.md section 5, check 2: a frame with the seq of one already accepted is a duplicate, with a
    new payload and a newer t_ms too, and also when another frame (a heartbeat on its own timer) was
    accepted in between. Version 1 called the second case stale: 1 run in 4 of a 50 ms command stream
    with 200 ms heartbeats."""
    for between in (0, 1, 5, DUPLICATE_WINDOW - 1):
        tr = SequenceTracker()
        assert tr.check(100, 1000, 5000.0).ok
        for k in range(between):
            assert tr.check(101 + k, 1001 + k, 5001.0 + k).ok
        assert tr.check(100, 1100, 5100.0).reason == "duplicate", between
    tr = SequenceTracker()                     # beyond the window: older than the newest, so stale
    for k in range(DUPLICATE_WINDOW + 1):
        assert tr.check(k, 10 * k, 10.0 * k).ok
    assert tr.check(0, 10 * DUPLICATE_WINDOW + 5, 10.0 * DUPLICATE_WINDOW + 5).reason == "stale"
    tr = SequenceTracker()                     # a seq skipped (dropped) that turns up later is stale
    assert tr.check(10, 100, 100.0).ok and tr.check(12, 120, 120.0).ok
    assert tr.check(11, 130, 130.0).reason == "stale"


def test_late_frame_is_rejected_and_clock_drift_is_not() -> None:
    tr = SequenceTracker(max_latency_ms=250)
    assert tr.check(0, 1000, 5000.0).ok
    assert tr.check(1, 1050, 5050.0).ok
    v = tr.check(2, 1100, 5400.0)  # 300 ms later than the link's baseline latency
    assert not v.ok and v.reason == "late"
    # A sender clock 100 ppm slow for an hour: latency creeps up by 0.36 s, never flagged.
    tr = SequenceTracker(max_latency_ms=250)
    for k in range(72_000):
        rx = 50.0 * k
        assert tr.check(k & 0xFFFF, int(rx * (1 - 1e-4)), rx).ok


def test_sequence_wraps() -> None:
    tr = SequenceTracker()
    assert tr.check(0xFFFE, 10, 0.0).ok
    assert tr.check(0xFFFF, 20, 10.0).ok
    v = tr.check(0x0001, 30, 20.0)
    assert v.ok and v.dropped == 1
    assert tr.check(0xFFFF, 40, 30.0).reason == "duplicate"   # seen, across the wrap
    assert tr.check(0x0000, 40, 30.0).reason == "stale"       # skipped, across the wrap
