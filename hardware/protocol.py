"""Wire protocol between the laptop and the dSPACE MicroAutoBox (MABx): frames, codec, sequence checks.

This module is the executable form of ``hardware/PROTOCOL.md``; the two must agree (the tests check the
test vectors printed there). In short, one frame on the wire is::

    0x00 | COBS( body ) | 0x00          body = header (8) | payload (fixed per type) | crc16 (2)
    header = version u8 | type u8 | seq u16 | t_ms u32           (all little-endian)
    crc16  = CRC-16/MCRF4XX over  layout_byte(type) | header | payload

The leading 0x00 closes any partial frame a receiver may hold (after line noise, or after an e-stop
interrupted a frame mid-write), so the frame that follows is always decoded on its own.

Fields are fixed point (integers with the unit in the name): nothing on the wire can be NaN, and a
sender rejects non-finite or out-of-range values before encoding (:class:`EncodeError`).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import ClassVar, Iterator, Union

from cobs import cobs
from crc import Calculator, Configuration

__all__ = [
    "PROTOCOL_VERSION", "MsgType", "MabxState", "Reason", "Gear", "StatusFlag",
    "Command", "Heartbeat", "ArmRequest", "EStop", "Reset", "Status", "Message", "Frame",
    "EncodeError", "FrameError", "crc16_mcrf4xx", "layout_byte", "LAYOUTS", "encode_frame", "wire_bytes",
    "decode_body",
    "Decoder", "SequenceTracker", "SeqVerdict", "DUPLICATE_WINDOW", "MAX_BODY_LEN", "MAX_ENCODED_LEN", "RESET_MAGIC",
    "azimuth_to_wire", "azimuth_from_wire",
]

PROTOCOL_VERSION = 2
"""Version 2 (PROTOCOL.md "Changes from version 1"): ESTOPs latch whatever their seq; COMMANDs are range- and
consistency-checked; the REJECTED flag; the COMMAND_LOST failsafe; the duplicate window."""
RESET_MAGIC = 0x5AFE
"""A RESET frame must carry this value, so a corrupted frame of another type can never become a reset."""

# CRC-16/MCRF4XX (the CRC MAVLink uses). The `crc` package has no preset for it; these are its catalogue
# parameters (check value 0x6F91 for b"123456789").
_CRC16_MCRF4XX = Calculator(Configuration(width=16, polynomial=0x1021, init_value=0xFFFF, final_xor_value=0x0000,
                                          reverse_input=True, reverse_output=True), optimized=True)


def crc16_mcrf4xx(data: bytes) -> int:
    """CRC-16/MCRF4XX of ``data`` (poly 0x1021, init 0xFFFF, reflected in and out, no final XOR)."""
    return int(_CRC16_MCRF4XX.checksum(bytes(data)))


class MsgType(IntEnum):
    """Message type byte. Bit 7 set = sent by the MABx, clear = sent by the laptop."""

    COMMAND = 0x01
    HEARTBEAT = 0x02
    ARM = 0x03
    ESTOP = 0x04
    RESET = 0x05
    STATUS = 0x81


class MabxState(IntEnum):
    """State of the MABx (receiver) state machine; see PROTOCOL.md section 6."""

    BOOT = 0
    DISARMED = 1
    ARMED = 2
    FAILSAFE = 3  # latched until RESET
    ESTOP = 4     # latched until RESET


class Reason(IntEnum):
    """Why the MABx made its last transition or refused a request (STATUS ``reason``)."""

    NONE = 0
    FIRST_FRAME = 1
    ARMED = 2
    DISARM_REQUEST = 3
    COMMAND_TIMEOUT = 4
    LINK_TIMEOUT = 5
    ESTOP_FRAME = 6
    RESET = 7
    ARM_REFUSED_STATE = 8
    ARM_REFUSED_NOT_NEUTRAL = 9
    ARM_REFUSED_NO_STREAM = 10
    COMMAND_RESUMED = 11
    # A COMMAND refused by the MABx's checks (PROTOCOL.md section 8), one code per rule.
    COMMAND_REJECTED_WINDOW = 12    # a millivolt output outside its calibrated window
    COMMAND_REJECTED_GEAR = 13      # gear disagrees with the side of the neutral band, or neutral != neutral_mv
    COMMAND_REJECTED_RANGE = 14     # rpm or azimuth beyond the calibrated maximum
    COMMAND_REJECTED_MISMATCH = 15  # the millivolts do not encode (rpm, azimuth) through the calibration
    COMMAND_REJECTED_SHIFT = 16     # a reversal without neutral, or before the dwell
    COMMAND_LOST = 17               # ARMED, but no valid COMMAND through 1.5 s of COMMAND_TIMEOUT -> FAILSAFE


class Gear(IntEnum):
    REVERSE = -1
    NEUTRAL = 0
    FORWARD = 1


class StatusFlag(IntEnum):
    """Bits of the STATUS ``flags`` byte."""

    OUTPUT_ACTIVE = 0x01     # the outputs follow the last command (ARMED and the command is fresh)
    COMMAND_TIMEOUT = 0x02   # ARMED but no valid command for 250 ms: outputs held at neutral
    REJECTED = 0x04          # the laptop frame ``ack_seq`` names was refused; ``reason`` says why
    # Bits 3-7 are reserved: sent as 0, ignored by the receiver.


class EncodeError(ValueError):
    """A message field cannot be put on the wire (non-finite, out of range, wrong type)."""


class FrameError(ValueError):
    """A received frame is invalid. ``reason`` is a short machine-readable word (``crc``, ``cobs``...)."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def _int_field(name: str, value: object, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise EncodeError(f"{name} must be an integer, got {value!r}")
    if not lo <= value <= hi:
        raise EncodeError(f"{name} = {value} is outside [{lo}, {hi}]")
    return value


AZIMUTH_SCALE = 10_000.0
"""Azimuth on the wire: signed 16-bit count of 1e-4 rad (range +-3.2767 rad, resolution 0.0057 deg)."""


def azimuth_to_wire(azimuth_rad: float) -> int:
    """Azimuth [rad] -> wire count (1e-4 rad). Rejects NaN/inf and values beyond +-pi."""
    if not isinstance(azimuth_rad, (int, float)) or isinstance(azimuth_rad, bool) or not math.isfinite(azimuth_rad):
        raise EncodeError(f"azimuth must be a finite number of radians, got {azimuth_rad!r}")
    if abs(azimuth_rad) > math.pi:
        raise EncodeError(f"azimuth {azimuth_rad!r} rad is beyond +-pi")
    return int(round(azimuth_rad * AZIMUTH_SCALE))


def azimuth_from_wire(count: int) -> float:
    """Wire count (1e-4 rad) -> azimuth [rad]."""
    return count / AZIMUTH_SCALE


# ------------------------------------------------------------------------------------------ messages
# Each message class declares its wire type, its struct layout and its field list (C type + name); the
# layout string built from those is hashed into the frame's layout byte (MAVLink's CRC_EXTRA idea), so a
# sender and a receiver that disagree on a layout reject each other's frames instead of misreading them.
@dataclass(frozen=True)
class _Message:
    TYPE: ClassVar[MsgType]
    STRUCT: ClassVar[struct.Struct]
    CTYPES: ClassVar[tuple[str, ...]]

    def pack(self) -> bytes:
        self.validate()
        return self.STRUCT.pack(*(getattr(self, f.name) for f in fields(self)))

    def validate(self) -> None:  # overridden where fields have ranges beyond their C type
        for (ctype, f) in zip(self.CTYPES, fields(self)):
            lo, hi = _CTYPE_RANGE[ctype]
            _int_field(f"{type(self).__name__}.{f.name}", getattr(self, f.name), lo, hi)

    @classmethod
    def unpack(cls, payload: bytes) -> "_Message":
        msg = cls(*cls.STRUCT.unpack(payload))
        try:
            msg.validate()
        except EncodeError as exc:
            raise FrameError("field", str(exc)) from None
        return msg

    @classmethod
    def layout(cls) -> str:
        parts = [cls.__name__.upper()] + [f"{c} {f.name}" for c, f in zip(cls.CTYPES, fields(cls))]
        return " ".join(parts)


_CTYPE_RANGE = {"uint8_t": (0, 0xFF), "int8_t": (-0x80, 0x7F), "uint16_t": (0, 0xFFFF),
                "int16_t": (-0x8000, 0x7FFF), "uint32_t": (0, 0xFFFFFFFF)}


@dataclass(frozen=True)
class Command(_Message):
    """Laptop -> MABx: the joystick outputs to drive, with the physical command they encode.

    :ivar rpm: engine speed command [RPM], negative in reverse, 0 in neutral (informational for the MABx:
        it logs and range-checks it; the joystick outputs are what it drives).
    :ivar azimuth_e4: azimuth command [1e-4 rad], positive = thrust to port (see :mod:`atls_gym.propulsion`).
    :ivar gear: -1 reverse, 0 neutral, +1 forward; must agree with the side of the neutral band that
        ``throttle_mv`` is on (checked by the MABx against its copy of the calibration window).
    :ivar throttle_mv: fore/aft joystick axis output [mV].
    :ivar steer_mv: steering joystick axis output [mV].
    """

    TYPE: ClassVar[MsgType] = MsgType.COMMAND
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<hhbHH")
    CTYPES: ClassVar[tuple[str, ...]] = ("int16_t", "int16_t", "int8_t", "uint16_t", "uint16_t")
    rpm: int
    azimuth_e4: int
    gear: int
    throttle_mv: int
    steer_mv: int

    def validate(self) -> None:
        super().validate()
        _int_field("Command.gear", self.gear, -1, 1)
        if self.gear == 0 and self.rpm != 0:
            raise EncodeError(f"Command.rpm must be 0 in neutral, got {self.rpm}")
        if self.gear != 0 and (self.rpm > 0) != (self.gear > 0):
            raise EncodeError(f"Command.rpm = {self.rpm} disagrees with gear {self.gear}")

    @property
    def azimuth_rad(self) -> float:
        return azimuth_from_wire(self.azimuth_e4)

    @property
    def is_neutral(self) -> bool:
        return self.gear == 0


@dataclass(frozen=True)
class Heartbeat(_Message):
    """Laptop -> MABx, every 200 ms whatever else is sent: proves the laptop process is alive."""

    TYPE: ClassVar[MsgType] = MsgType.HEARTBEAT
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<")
    CTYPES: ClassVar[tuple[str, ...]] = ()


@dataclass(frozen=True)
class ArmRequest(_Message):
    """Laptop -> MABx: ``arm`` = 1 asks DISARMED -> ARMED, 0 asks ARMED -> DISARMED."""

    TYPE: ClassVar[MsgType] = MsgType.ARM
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<B")
    CTYPES: ClassVar[tuple[str, ...]] = ("uint8_t",)
    arm: int

    def validate(self) -> None:
        _int_field("ArmRequest.arm", self.arm, 0, 1)


@dataclass(frozen=True)
class EStop(_Message):
    """Laptop -> MABx: neutral at once, state ESTOP (latched). ``reason``: 1 signal, 2 operator, 3 fault."""

    TYPE: ClassVar[MsgType] = MsgType.ESTOP
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<B")
    CTYPES: ClassVar[tuple[str, ...]] = ("uint8_t",)
    reason: int = 2


@dataclass(frozen=True)
class Reset(_Message):
    """Laptop -> MABx: clear a latched FAILSAFE or ESTOP (-> DISARMED). ``magic`` must be 0x5AFE."""

    TYPE: ClassVar[MsgType] = MsgType.RESET
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<H")
    CTYPES: ClassVar[tuple[str, ...]] = ("uint16_t",)
    magic: int = RESET_MAGIC

    def validate(self) -> None:
        if self.magic != RESET_MAGIC:
            raise EncodeError(f"Reset.magic must be 0x{RESET_MAGIC:04X}, got {self.magic!r}")


@dataclass(frozen=True)
class Status(_Message):
    """MABx -> laptop, every 100 ms, after every COMMAND that passed the sequence check (accepted or
    rejected), and on every state change or refused request (PROTOCOL.md section 4).

    :ivar state: :class:`MabxState`. :ivar reason: :class:`Reason` of the last transition or refusal
        (sticky: with :attr:`StatusFlag.REJECTED` clear it does not concern ``ack_seq``'s frame).
    :ivar flags: :class:`StatusFlag` bits (bits 3-7 reserved, ignored). :ivar ack_seq: seq of the last
        valid laptop frame.
    :ivar rx_ok, rx_bad, rx_dropped: counters (wrap at 2^16) of valid, rejected and missing laptop frames.
    :ivar gear, throttle_mv, steer_mv: what the MABx outputs now (neutral values unless OUTPUT_ACTIVE).
    """

    TYPE: ClassVar[MsgType] = MsgType.STATUS
    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BBBHHHHbHH")
    CTYPES: ClassVar[tuple[str, ...]] = ("uint8_t", "uint8_t", "uint8_t", "uint16_t", "uint16_t", "uint16_t",
                                         "uint16_t", "int8_t", "uint16_t", "uint16_t")
    state: int
    reason: int
    flags: int
    ack_seq: int
    rx_ok: int
    rx_bad: int
    rx_dropped: int
    gear: int
    throttle_mv: int
    steer_mv: int

    def validate(self) -> None:
        super().validate()
        if self.state not in MabxState._value2member_map_:
            raise EncodeError(f"Status.state = {self.state} is not a MabxState")
        if self.reason not in Reason._value2member_map_:
            raise EncodeError(f"Status.reason = {self.reason} is not a Reason")
        _int_field("Status.gear", self.gear, -1, 1)


Message = Union[Command, Heartbeat, ArmRequest, EStop, Reset, Status]
_BY_TYPE: dict[int, type[_Message]] = {cls.TYPE: cls for cls in (Command, Heartbeat, ArmRequest, EStop, Reset,
                                                                   Status)}


def layout_byte(cls: type[_Message]) -> int:
    """The layout byte of a message type: CRC-16/MCRF4XX of its layout string, high byte XOR low byte."""
    c = crc16_mcrf4xx(cls.layout().encode("ascii"))
    return (c & 0xFF) ^ (c >> 8)


LAYOUTS: dict[MsgType, int] = {t: layout_byte(cls) for t, cls in _BY_TYPE.items()}
"""Layout byte per message type (also tabulated in PROTOCOL.md)."""

HEADER = struct.Struct("<BBHI")
CRC = struct.Struct("<H")
MAX_BODY_LEN = HEADER.size + max(cls.STRUCT.size for cls in _BY_TYPE.values()) + CRC.size
MAX_ENCODED_LEN = cobs.max_encoded_length(MAX_BODY_LEN)


@dataclass(frozen=True)
class Frame:
    """One protocol frame: sender sequence number (u16, wraps), sender monotonic time [ms] (u32, wraps)."""

    seq: int
    t_ms: int
    message: Message


def encode_frame(frame: Frame) -> bytes:
    """Wire bytes of ``frame``: ``0x00 | COBS(header | payload | crc16) | 0x00``.

    :raises EncodeError: a field out of range (nothing is returned, so nothing half-built can be sent).
    """
    msg = frame.message
    seq = _int_field("seq", frame.seq, 0, 0xFFFF)
    t_ms = _int_field("t_ms", frame.t_ms, 0, 0xFFFFFFFF)
    return wire_bytes(msg.TYPE, seq, t_ms, msg.pack())


def wire_bytes(msg_type: int, seq: int, t_ms: int, payload: bytes) -> bytes:
    """The framing of :func:`encode_frame` around an already packed ``payload``, with no field checks."""
    head_payload = HEADER.pack(PROTOCOL_VERSION, msg_type, seq, t_ms) + payload
    crc = crc16_mcrf4xx(bytes([LAYOUTS[msg_type]]) + head_payload)
    return b"\x00" + cobs.encode(head_payload + CRC.pack(crc)) + b"\x00"


def decode_body(encoded: bytes) -> Frame:
    """Decode one frame from its COBS bytes (between two 0x00 delimiters, delimiters excluded).

    Checks, in order: COBS structure, length >= header, version, known type, exact length of that type,
    CRC, field ranges. :raises FrameError: with ``reason`` one of ``cobs``, ``short``, ``version``,
    ``type``, ``length``, ``crc``, ``field``.
    """
    try:
        body = cobs.decode(encoded)
    except cobs.DecodeError as exc:
        raise FrameError("cobs", str(exc)) from None
    if len(body) < HEADER.size + CRC.size:
        raise FrameError("short", f"{len(body)} bytes")
    version, mtype, seq, t_ms = HEADER.unpack_from(body)
    if version != PROTOCOL_VERSION:
        raise FrameError("version", f"version {version}, expected {PROTOCOL_VERSION}")
    cls = _BY_TYPE.get(mtype)
    if cls is None:
        raise FrameError("type", f"unknown message type 0x{mtype:02X}")
    expected = HEADER.size + cls.STRUCT.size + CRC.size
    if len(body) != expected:
        raise FrameError("length", f"{len(body)} bytes for {cls.__name__}, expected {expected}")
    (crc,) = CRC.unpack_from(body, len(body) - CRC.size)
    if crc != crc16_mcrf4xx(bytes([LAYOUTS[cls.TYPE]]) + body[:-CRC.size]):
        raise FrameError("crc")
    message = cls.unpack(body[HEADER.size:-CRC.size])
    return Frame(seq=seq, t_ms=t_ms, message=message)  # type: ignore[arg-type]


class Decoder:
    """Stream decoder: feed it bytes as they arrive, get frames (or the reason a frame was rejected).

    Memory is bounded: a run of more than :data:`MAX_ENCODED_LEN` bytes without a delimiter cannot be a
    frame, so it is discarded up to the next 0x00 (one ``overflow`` error per run). Empty frames (two
    delimiters in a row, as every frame starts with one) are ignored.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._overflow = False
        self.frames_ok = 0
        self.errors: dict[str, int] = {}

    @property
    def buffered(self) -> int:
        """Bytes held waiting for a delimiter (never more than ``MAX_ENCODED_LEN``)."""
        return len(self._buf)

    def _error(self, reason: str) -> None:
        self.errors[reason] = self.errors.get(reason, 0) + 1

    def feed(self, data: bytes) -> Iterator[Frame | FrameError]:
        """Yield each complete frame in ``data`` (plus what was buffered), or a :class:`FrameError`.

        Never raises on any input.
        """
        start = 0
        view = bytes(data)
        while True:
            end = view.find(b"\x00", start)
            chunk = view[start:] if end < 0 else view[start:end]
            if not self._overflow:
                if len(self._buf) + len(chunk) > MAX_ENCODED_LEN:
                    self._overflow = True
                    self._buf.clear()
                    self._error("overflow")
                    yield FrameError("overflow", f"more than {MAX_ENCODED_LEN} bytes without a delimiter")
                else:
                    self._buf += chunk
            if end < 0:
                return
            start = end + 1
            encoded = bytes(self._buf)
            self._buf.clear()
            if self._overflow:
                self._overflow = False
                continue
            if not encoded:
                continue
            try:
                frame = decode_body(encoded)
            except FrameError as exc:
                self._error(exc.reason)
                yield exc
                continue
            self.frames_ok += 1
            yield frame


@dataclass(frozen=True)
class SeqVerdict:
    """Outcome of :meth:`SequenceTracker.check`: ``ok``; else ``reason`` is ``duplicate``, ``stale`` or
    ``late``. ``dropped`` is the number of frames missing before this one (seq gap - 1)."""

    ok: bool
    dropped: int = 0
    reason: str | None = None


DUPLICATE_WINDOW = 64
"""A frame whose seq is one of the last this many seqs seen (the newest included) is a ``duplicate``.

With one seq counter for all frame types, a frame re-sent after another frame went out (a heartbeat on its
own 200 ms timer, one command period in four) is no longer the newest; the window makes its verdict the
same, ``duplicate``, whatever was sent in between. 64 frames are 2.5 s of the laptop's traffic (25
frames/s), more than the 1.5 s link timeout."""


class SequenceTracker:
    """Receiver-side checks of one peer's sequence numbers and time stamps (PROTOCOL.md section 5).

    In this order, with ``d = (seq - last_seq) mod 2^16`` and ``b = (last_seq - seq) mod 2^16``:

    1. nothing tracked yet (since creation or :meth:`reset`): accept, start tracking;
    2. ``b < DUPLICATE_WINDOW`` and seq ``last_seq - b`` was seen: ``duplicate`` (``d == 0`` included);
    3. ``d >= 32768`` (older, or a seq skipped earlier): ``stale``;
    4. ``t_ms`` went backward (mod 2^32): ``stale``;
    5. latency ``rx_ms - t_ms`` more than ``max_latency_ms`` above the baseline: ``late`` (the frame was
       held somewhere, a USB buffer). The baseline starts at the first frame's latency and follows
       ``min(latency, baseline + 1 ms per s)``, so clock drift between the two ends cannot make every frame
       look late. A late frame's seq and ``t_ms`` count as seen (later frames are compared with them).
    6. otherwise accept; ``d - 1`` frames were dropped.

    Only checks 1, 5 and 6 update the tracker. The receiver calls :meth:`reset` after a link timeout, so
    a restarted sender (seq and ``t_ms`` back near 0) is heard again, but only once the link has failed
    safe.
    """

    def __init__(self, max_latency_ms: float = 250.0) -> None:
        if not (math.isfinite(max_latency_ms) and max_latency_ms > 0):
            raise ValueError(f"max_latency_ms must be positive, got {max_latency_ms!r}")
        self.max_latency_ms = float(max_latency_ms)
        self.reset()

    def reset(self) -> None:
        """Forget the peer (its next frame is accepted whatever its seq and time)."""
        self.last_seq: int | None = None
        self.last_t_ms = 0
        self._seen = 0  # bit b set: seq (last_seq - b) was seen, b < DUPLICATE_WINDOW
        self._baseline = 0.0
        self._last_rx_ms = 0.0

    def check(self, seq: int, t_ms: int, rx_ms: float) -> SeqVerdict:
        """Classify a CRC-valid frame with sender ``seq``/``t_ms`` received at local time ``rx_ms``."""
        offset = _signed32(int(math.floor(rx_ms)) - t_ms)
        if self.last_seq is None:
            self.last_seq, self.last_t_ms, self._seen = seq, t_ms, 1
            self._baseline, self._last_rx_ms = float(offset), rx_ms
            return SeqVerdict(True)
        back = (self.last_seq - seq) & 0xFFFF
        if back < DUPLICATE_WINDOW and (self._seen >> back) & 1:
            return SeqVerdict(False, reason="duplicate")
        d_seq = (seq - self.last_seq) & 0xFFFF
        if d_seq >= 0x8000:
            return SeqVerdict(False, reason="stale")
        if _signed32(t_ms - self.last_t_ms) < 0:
            return SeqVerdict(False, reason="stale")
        self.last_seq, self.last_t_ms = seq, t_ms
        self._seen = ((self._seen << d_seq) | 1) & ((1 << DUPLICATE_WINDOW) - 1) if d_seq < DUPLICATE_WINDOW else 1
        self._baseline = min(float(offset), self._baseline + 0.001 * max(0.0, rx_ms - self._last_rx_ms))
        self._last_rx_ms = rx_ms
        dropped = d_seq - 1
        if offset - self._baseline > self.max_latency_ms:
            return SeqVerdict(False, dropped=dropped, reason="late")
        return SeqVerdict(True, dropped=dropped)


def _signed32(x: int) -> int:
    x &= 0xFFFFFFFF
    return x - 0x1_0000_0000 if x >= 0x8000_0000 else x
