"""Byte transport to the MABx over pyserial: any URL ``serial.serial_for_url`` takes.

``/dev/ttyUSB0`` (the real link), a pty path (``atls mabx-sim`` prints one), ``loop://`` (loopback, for
tests), ``socket://host:port`` ... The port is opened exclusively (two processes driving one boat must
fail, not interleave frames), in raw 8N1, and its stale input is discarded so an old STATUS left in a
buffer is never taken for a fresh one.
"""

from __future__ import annotations

import os
import select
import threading
import time

import serial

__all__ = ["SerialTransport", "TransportError"]

#: How long [s] a port may report data ready and return none before it counts as disconnected.
DISCONNECT_AFTER_S = 0.25


class TransportError(OSError):
    """The port cannot be opened, or a write did not complete."""


class SerialTransport:
    """A serial port: whole-buffer writes under a lock, non-blocking reads with an optional wait.

    :param url: a pyserial URL or device path.
    :param baudrate: line rate [baud]; ignored by ptys and ``loop://``. At 115200 baud one 27-byte frame
        takes 2.3 ms, so the 20 Hz command stream uses about 5 % of the line.
    :param write_timeout: a write that cannot complete within this [s] raises :class:`TransportError`
        (a wedged adapter must not hang the e-stop path forever).
    """

    def __init__(self, url: str, baudrate: int = 115200, write_timeout: float = 0.5) -> None:
        self.url = url
        try:
            self._ser = serial.serial_for_url(url, baudrate=baudrate, bytesize=8, parity="N", stopbits=1,
                                              timeout=0, write_timeout=write_timeout, exclusive=True)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise TransportError(f"cannot open serial port {url!r}: {exc}") from exc
        # Re-entrant: an e-stop sent from a signal handler may interrupt a write on the same thread. Its
        # bytes then cut the interrupted frame short, and since every frame starts with 0x00 the receiver
        # drops the fragment and decodes the e-stop frame whole.
        self._wlock = threading.RLock()
        try:
            self._fd: int | None = self._ser.fileno()
        except Exception:  # loop:// and socket handlers have no pollable descriptor
            self._fd = None
        self._empty_since: float | None = None
        self._ser.reset_input_buffer()

    @property
    def write_lock(self) -> threading.RLock:
        """The lock every write holds (re-entrant): hold it to take a frame's seq and write it in one piece."""
        return self._wlock

    def write(self, data: bytes) -> None:
        """Write all of ``data`` (one or more whole frames) before any other writer can start."""
        with self._wlock:
            try:
                n = self._ser.write(data)
            except (serial.SerialException, OSError) as exc:
                raise TransportError(f"write to {self.url!r} failed: {exc}") from exc
            if n is not None and n != len(data):
                raise TransportError(f"short write to {self.url!r}: {n} of {len(data)} bytes")

    def read(self, timeout: float = 0.0) -> bytes:
        """Bytes already received, waiting up to ``timeout`` [s] for the first one. Never blocks longer.

        :raises TransportError: the port failed (EIO: a pty whose other side closed), or it has reported
            data ready yet returned none for longer than ``DISCONNECT_AFTER_S`` (a vanished USB adapter).
        """
        if self._fd is None:  # loop://, socket://: pyserial's own non-blocking read
            if timeout > 0 and not self._ser.in_waiting:
                time.sleep(min(timeout, 0.005))
            try:
                return self._ser.read(self._ser.in_waiting)
            except (serial.SerialException, OSError) as exc:
                raise TransportError(f"read from {self.url!r} failed: {exc}") from exc
        # Not pyserial's read: on a Linux pty, select() can report data that a non-blocking read() does
        # not return yet (the kernel moves it to the line discipline asynchronously), and pyserial takes
        # that as a disconnect and drops what it read so far. A real disconnect is always ready and never
        # has data, so only a persistent empty read is one.
        try:
            ready, _, _ = select.select([self._fd], [], [], max(0.0, timeout))
            data = os.read(self._fd, 65536) if ready else b""
        except BlockingIOError:
            data, ready = b"", []
        except OSError as exc:
            raise TransportError(f"read from {self.url!r} failed: {exc}") from exc
        if data or not ready:
            self._empty_since = None
            return data
        now = time.monotonic()
        if self._empty_since is None:
            self._empty_since = now
        elif now - self._empty_since > DISCONNECT_AFTER_S:
            raise TransportError(f"read from {self.url!r} failed: the device reports data ready but has "
                                 f"returned none for {now - self._empty_since:.2f} s (disconnected?)")
        return b""

    def drain(self) -> None:
        """Block until everything written has left the port (tcdrain)."""
        with self._wlock:
            try:
                self._ser.flush()
            except (serial.SerialException, OSError, termios_error()) as exc:
                raise TransportError(f"drain of {self.url!r} failed: {exc}") from exc

    def close(self) -> None:
        try:
            self._ser.close()
        except (serial.SerialException, OSError):
            pass

    def __enter__(self) -> "SerialTransport":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def termios_error() -> type[BaseException]:
    try:
        import termios

        return termios.error
    except ImportError:  # pragma: no cover - non-posix
        return OSError
