"""The wire codec: CRC, layouts, test vectors, and property-based tests of the decoder."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hardware.protocol import (LAYOUTS, MAX_ENCODED_LEN, ArmRequest, Command, Decoder, EncodeError, EStop, Frame,
                               FrameError, Heartbeat, MsgType, Reason, Reset, SequenceTracker, Status,
                               azimuth_to_wire, crc16_mcrf4xx, decode_body, encode_frame)
from hardware.testing import raw_frame

PROTOCOL_MD = Path(__file__).resolve().parents[1] / "hardware" / "PROTOCOL.md"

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


def test_protocol_md_test_vectors_decode_to_what_they_say() -> None:
    """Every ``vector:`` line of PROTOCOL.md: the hex decodes, and re-encodes to the same bytes."""
    text = PROTOCOL_MD.read_text()
    vectors = re.findall(r"^vector (\w+): ([0-9a-f ]+)$", text, flags=re.M)
    assert len(vectors) >= 6
    seen = set()
    for name, hexstr in vectors:
        wire = bytes.fromhex(hexstr.replace(" ", ""))
        assert wire[0] == 0 and wire[-1] == 0
        frame = decode_body(wire[1:-1])
        assert frame.message.TYPE.name == name
        assert encode_frame(frame) == wire
        seen.add(name)
    assert seen == {t.name for t in MsgType}


def test_known_frame_bytes() -> None:
    """A hand-checkable vector (also in PROTOCOL.md): COMMAND seq 1, t 1000 ms, 1000 RPM ahead, 0.1 rad."""
    frame = Frame(seq=1, t_ms=1000, message=Command(rpm=1000, azimuth_e4=1000, gear=1, throttle_mv=3228,
                                                     steer_mv=2655))
    wire = encode_frame(frame)
    body = bytes([1, 0x01, 1, 0, 0xE8, 0x03, 0, 0, 0xE8, 0x03, 0xE8, 0x03, 1, 0x9C, 0x0C, 0x5F, 0x0A])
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
@given(st.lists(st.sampled_from(["send", "drop", "dup", "old"]), min_size=1, max_size=60), u16, u32)
def test_drops_duplicates_and_stale_frames_are_detected(ops: list[str], seq0: int, t0: int) -> None:
    """A channel that drops, duplicates and re-delivers old frames: the tracker accepts each new frame
    once, counts every missing one, and rejects every duplicate and old one."""
    tracker = SequenceTracker(max_latency_ms=250)
    seq, t_ms, rx = seq0, t0, 0.0
    delivered: list[tuple[int, int]] = []
    missing_true = missing_seen = pending = 0
    for op in ops:
        rx += 50.0
        t_ms = (t_ms + 50) & 0xFFFFFFFF  # the sender's clock runs whatever the channel does
        if op in ("send", "drop"):
            seq = (seq + 1) & 0xFFFF
            if op == "drop":
                pending += 1
                continue
            v = tracker.check(seq, t_ms, rx)
            assert v.ok
            missing_seen += v.dropped
            if delivered:  # drops before the first delivered frame cannot be seen, by design
                missing_true += pending
            pending = 0
            delivered.append((seq, t_ms))
        elif op == "dup" and delivered:
            assert tracker.check(*delivered[-1], rx).reason == "duplicate"
        elif op == "old" and len(delivered) >= 2:
            assert tracker.check(*delivered[-2], rx).reason == "stale"
    assert missing_seen == missing_true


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
    assert tr.check(0xFFFF, 40, 30.0).reason == "stale"
