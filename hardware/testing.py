"""Test support: a simulated MABx on a real pty with an injected clock, and subprocess helpers.

:class:`PtyHarness` puts a :class:`~hardware.mabx_sim.MabxCore` on the master side of ``os.openpty()``
and gives the laptop side a real pyserial port on the slave path (real termios, real bytes). Time is a
:class:`FakeClock` that moves only when the laptop waits (``read(timeout)``) or the test says so, so
watchdog timings are exact and independent of machine load. Bytes are accounted for: every pump waits
(in real time, bounded) until all bytes written so far have crossed the pty, so nothing is in flight when
the simulated clock moves.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import select
import subprocess
import sys
import time
import tty
from typing import Any

from .calibration import Calibration
from .link import Link
from .mabx_sim import MabxConfig, MabxCore
from .protocol import Command, Frame, Message, encode_frame, wire_bytes
from .transport import SerialTransport

__all__ = ["FakeClock", "PtyHarness", "start_mabx_sim", "read_jsonl", "atls_command", "raw_frame", "bench_send",
           "DocVector", "protocol_md_vectors", "PROTOCOL_MD"]

PROTOCOL_MD = os.path.join(os.path.dirname(os.path.abspath(__file__)), "PROTOCOL.md")


@dataclasses.dataclass(frozen=True)
class DocVector:
    """One machine-readable line of PROTOCOL.md section 10: ``KIND [LABEL] key=value ...: hex``.

    ``kind`` is ``vector``, ``reject``, ``accept`` or ``estop``; ``label`` the message type (``vector``),
    the reason name (``reject``) or the sequence verdict (``estop``); ``fields`` the key=value pairs as
    written (integers, or state/reason names); ``wire`` the frame's bytes, both delimiters included.
    """

    kind: str
    label: str | None
    fields: dict[str, int | str]
    wire: bytes

    def int_field(self, key: str) -> int:
        value = self.fields[key]
        if not isinstance(value, int):
            raise ValueError(f"PROTOCOL.md vector field {key}={value!r} is not an integer")
        return value


_VECTOR_LINE = re.compile(r"^(vector|reject|accept|estop) (?:([A-Za-z_]+) )?((?:\w+=[^\s:]+ ?)*): ([0-9a-f ]+)$")


def protocol_md_vectors(path: str = PROTOCOL_MD) -> list[DocVector]:
    """Every test-vector line of PROTOCOL.md, parsed: a line starting with a kind and ending in ``: 00 ...
    00``. One that looks like that but does not parse is an error, so a typo cannot silently drop a vector
    from the tests."""
    out = []
    with open(path, encoding="utf-8") as fh:
        for n, line in enumerate(fh, 1):
            line = line.rstrip("\n")
            if not re.match(r"^(vector|reject|accept|estop) .*: 00( [0-9a-f]{2})* 00$", line):
                continue
            m = _VECTOR_LINE.match(line)
            if m is None:
                raise ValueError(f"{path}:{n}: malformed test vector line: {line!r}")
            kind, label, pairs, hexstr = m.groups()
            fields: dict[str, int | str] = {}
            for pair in pairs.split():
                key, value = pair.split("=", 1)
                try:
                    fields[key] = int(value, 0)
                except ValueError:
                    fields[key] = value
            out.append(DocVector(kind, label, fields, bytes.fromhex(hexstr.replace(" ", ""))))
    return out


def raw_frame(frame: Frame) -> bytes:
    """Wire bytes of ``frame`` like :func:`~hardware.protocol.encode_frame`, but without the field checks
    (a CRC-valid frame with out-of-range fields, as a faulty peer could send). Fields must fit their C types."""
    msg = frame.message
    return wire_bytes(msg.TYPE, frame.seq, frame.t_ms,
                      msg.STRUCT.pack(*(getattr(msg, f.name) for f in dataclasses.fields(msg))))


def bench_send(link: Link, message: Message, *, age_ms: int = 0, reuse_seq: bool = False) -> Frame:
    """Write ``message`` on ``link`` with the link's next seq (or, with ``reuse_seq``, the seq of the last
    frame it sent: a duplicate) and a ``t_ms`` ``age_ms`` [ms] in the past, **without**
    :meth:`~hardware.link.Link.send`'s field and calibration checks. For bench tests of the MABx's own
    checks (README, "Before the first run"): a COMMAND the laptop would never send, a late or duplicate
    ESTOP."""
    with link._lock:
        seq = (link._seq - 1) & 0xFFFF if reuse_seq else link._seq
        frame = Frame(seq=seq, t_ms=(link._t_ms() - age_ms) & 0xFFFFFFFF, message=message)
        wire = raw_frame(frame)
        if not reuse_seq:
            link._seq = (link._seq + 1) & 0xFFFF
            link._sent_seqs.append(frame.seq)
            if isinstance(message, Command):
                link._sent_commands.append(frame.seq)  # so a REJECTED STATUS for it counts as this link's
        link.transport.write(wire)
    return frame


class FakeClock:
    """Monotonic seconds that advance only when told (``sleep`` advances it too)."""

    def __init__(self, t0: float = 1000.0) -> None:
        self.t = float(t0)

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        if dt > 0:
            # Always move forward, even by less than a float ulp: a waiter computing "deadline - now"
            # must never be stuck at a time that cannot reach its deadline.
            self.t = max(self.t + dt, math.nextafter(self.t, math.inf))

    sleep = advance


def _read_exactly(fd: int, n: int, deadline: float) -> bytes:
    out = bytearray()
    while len(out) < n:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError(f"only {len(out)} of {n} bytes crossed the pty")
        r, _, _ = select.select([fd], [], [], remaining)
        if r:
            out += os.read(fd, n - len(out))
    return bytes(out)


class PtyHarness:
    """A MABx core behind a real pty, clocked by a :class:`FakeClock`.

    Use :attr:`transport` as the laptop's transport (it wraps a :class:`SerialTransport` on the slave
    path). :attr:`events` collects the core's events; :attr:`status_seq` numbers its STATUS frames.
    """

    def __init__(self, calibration: Calibration, config: MabxConfig = MabxConfig(), t0: float = 1000.0) -> None:
        self.clock = FakeClock(t0)
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self.core = MabxCore(calibration, config, now=t0)
        self.events: list[dict[str, Any]] = list(self.core.tick(t0))
        self.serial = SerialTransport(self.path)
        self.transport = _PumpedTransport(self)
        self.status_seq = 0
        self._to_core = 0      # bytes the laptop wrote, not yet read from the master
        self._to_laptop = 0    # bytes the core wrote, not yet read by the laptop
        self.deliver = True    # False: the laptop's bytes are read but thrown away (a cut cable)

    def pump(self) -> None:
        """Move every byte across, let the core process it at the current time, send its STATUS."""
        if self._to_core:
            data = _read_exactly(self.master, self._to_core, time.monotonic() + 5.0)
            self._to_core = 0
            if self.deliver:
                self.events += self.core.receive(data, self.clock())
        self.events += self.core.tick(self.clock())
        while self.core.outbox:
            wire = encode_frame(Frame(self.status_seq, int(self.clock() * 1000) & 0xFFFFFFFF, self.core.outbox.pop(0)))
            self.status_seq = (self.status_seq + 1) & 0xFFFF
            os.write(self.master, wire)
            self._to_laptop += len(wire)

    def advance(self, dt: float, step: float = 0.001) -> None:
        """Let ``dt`` [s] of simulated time pass with nobody sending (the core ticks every ``step``)."""
        end = self.clock() + dt
        while self.clock() < end - 1e-12:
            self.clock.advance(min(step, end - self.clock()))
            self.pump()

    def event_names(self) -> list[str]:
        return [e["event"] for e in self.events]

    def close(self) -> None:
        self.serial.close()
        os.close(self.master)
        os.close(self._slave)


class _PumpedTransport:
    """The laptop's view: writes go through the pty; a read with a timeout is where simulated time passes."""

    def __init__(self, h: PtyHarness) -> None:
        self._h = h

    def write(self, data: bytes) -> None:
        self._h.serial.write(data)
        self._h._to_core += len(data)
        self._h.pump()  # the MABx receives it now, at the time it was sent (a serial line has no queue)

    def read(self, timeout: float = 0.0) -> bytes:
        h = self._h
        h.pump()
        if timeout > 0:
            h.clock.advance(timeout)
            h.pump()
        n, h._to_laptop = h._to_laptop, 0
        if not n:
            return b""
        return _read_exactly(h.serial._ser.fileno(), n, time.monotonic() + 5.0)

    def drain(self) -> None:
        self._h.serial.drain()

    def close(self) -> None:
        pass


# ---------------------------------------------------------------------------------------------- processes
def atls_command(*args: str, full: bool = False) -> list[str]:
    """argv running ``atls ARGS`` with this interpreter (no reliance on the console script being on PATH).

    ``full=True`` goes through ``atls_gym.cli`` (every package's subcommands are imported); the default,
    ``python -m hardware``, runs the same hardware subcommands and starts in a fraction of the time.
    """
    return [sys.executable, "-m", "atls_gym.cli" if full else "hardware", *args]


def start_mabx_sim(log_path: str, *extra: str, timeout: float = 60.0,
                   full: bool = False) -> tuple[subprocess.Popen[str], str]:
    """Start ``atls mabx-sim --log LOG`` and return (process, pty path) once it printed the path.

    The caller must terminate the process (tests do it in a finaliser).
    """
    proc = subprocess.Popen(atls_command("mabx-sim", "--log", log_path, *extra, full=full), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    r, _, _ = select.select([proc.stdout], [], [], timeout)
    line = proc.stdout.readline().strip() if r else ""
    if not line.startswith("/dev/"):
        proc.kill()
        _, err = proc.communicate(timeout=5)
        raise RuntimeError(f"mabx-sim did not print a pty path (got {line!r}); stderr: {err}")
    return proc, line


def read_jsonl(path: str) -> list[dict[str, Any]]:
    """The complete JSON lines of a file (a line still being written is skipped)."""
    import json

    out = []
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            if line.endswith("\n"):
                out.append(json.loads(line))
    return out
