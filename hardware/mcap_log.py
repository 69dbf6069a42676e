"""MCAP log of the link: every frame sent and received, every rejected frame, every state change.

Foxglove Studio opens the file directly (JSON messages with JSON-schema schemas). Messages are written
unchunked and the file is flushed after each one, so a process killed at any moment leaves a file whose
every complete record is readable; at most the record being written is lost. Such a file has no summary
section; Foxglove and :func:`read_messages` read it sequentially (``mcap recover`` rebuilds an index).

Channels (``log_time`` = wall clock ns; the payload's ``mono`` = the writer's monotonic seconds):

``/link/tx``, ``/link/rx``
    ``{"mono", "seq", "t_ms", "type", "fields": {...}, "hex"}`` - a decoded frame and its wire bytes.
``/link/rx_error``
    ``{"mono", "reason", "detail"}`` - a frame the decoder or the sequence check rejected.
``/link/event``
    ``{"mono", "event", ...}`` - state changes (laptop side and the MABx state from STATUS), e-stop,
    arming, replay progress, sensor counters.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import struct
import threading
import time
from typing import Any, BinaryIO, Iterator

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from .protocol import Frame

__all__ = ["McapLog", "read_messages", "frame_to_dict"]

_SCHEMAS: dict[str, dict[str, Any]] = {
    "/link/tx": {"title": "atls.LinkFrame", "type": "object", "properties": {
        "mono": {"type": "number"}, "seq": {"type": "integer"}, "t_ms": {"type": "integer"},
        "type": {"type": "string"}, "fields": {"type": "object"}, "hex": {"type": "string"}}},
    "/link/rx_error": {"title": "atls.LinkError", "type": "object", "properties": {
        "mono": {"type": "number"}, "reason": {"type": "string"}, "detail": {"type": "string"}}},
    "/link/event": {"title": "atls.LinkEvent", "type": "object", "properties": {
        "mono": {"type": "number"}, "event": {"type": "string"}}},
}
_SCHEMAS["/link/rx"] = _SCHEMAS["/link/tx"]


def frame_to_dict(frame: Frame) -> dict[str, Any]:
    """``{"seq", "t_ms", "type", "fields"}`` of a frame (field values in wire units)."""
    msg = frame.message
    return {"seq": frame.seq, "t_ms": frame.t_ms, "type": msg.TYPE.name,
            "fields": {f.name: getattr(msg, f.name) for f in dataclasses.fields(msg)}}


class McapLog:
    """Thread-safe, flushed-per-message MCAP writer for the link channels above.

    The file is created fresh (an existing file is replaced). Call :meth:`close` to write the summary.

    Logging (:meth:`frame`, :meth:`rx_error`, :meth:`event`, and :meth:`message` on a topic already in use)
    never blocks: a message is queued, and written by the calling thread only if no other thread
    is writing (otherwise the writing thread writes it before it lets go). So a thread holding another
    lock (the link's) can log without risking a lock-order deadlock with a thread that is writing.
    A signal handler that logs while this thread is in the middle of a record only queues its messages,
    and :meth:`defer_exit` lets it postpone its ``SystemExit`` until the record is complete.
    """

    def __init__(self, path: str | os.PathLike[str], clock: Any = time.monotonic) -> None:
        self.path = os.fspath(path)
        self._clock = clock
        try:
            self._fh: BinaryIO = open(self.path, "wb")
        except OSError as exc:
            raise ValueError(f"cannot create MCAP log {self.path!r}: {exc}") from exc
        self._lock = threading.RLock()
        self._writing = False
        self._writer_ident: int | None = None       # the thread inside a write (records half-built)
        self._deferred_exit: int | None = None      # SystemExit code a signal handler postponed...
        self._deferred_ident: int | None = None     # ... on this thread
        self._pending: collections.deque[tuple[str, int, bytes]] = collections.deque()
        # Unchunked and uncompressed: each message is a complete record on disk once flushed.
        self._writer = Writer(self._fh, use_chunking=False, compression=CompressionType.NONE)
        self._writer.start(profile="", library="atls-gym hardware")
        self._channels: dict[str, int] = {}
        for topic, schema in _SCHEMAS.items():
            sid = self._writer.register_schema(name=schema["title"], encoding="jsonschema",
                                               data=json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="json",
                                                                  schema_id=sid)
        self._fh.flush()
        self._seq = 0
        self._closed = False

    def _write(self, topic: str, payload: dict[str, Any]) -> None:
        data = json.dumps(payload, separators=(",", ":")).encode()
        if self._closed:
            return
        self._pending.append((topic, time.time_ns(), data))  # deque.append: atomic, never blocks
        # Whoever holds the lock writes the queue; re-check after letting go, so a message queued by
        # another thread just before the release is not left behind.
        while self._pending and not self._closed and self._deferred_exit is None:
            if not self._lock.acquire(blocking=False):
                break  # another thread is writing: it writes ours too
            try:
                if self._writing:
                    # Re-entered from a signal handler (the e-stop) in the middle of a write on this
                    # thread: writing now would interleave two records; the outer write (or close) does it.
                    break
                self._begin_write()
                try:
                    self._write_pending()
                finally:
                    self._end_write()
            finally:
                self._lock.release()
        self._raise_deferred_exit()

    def _begin_write(self) -> None:
        self._writing, self._writer_ident = True, threading.get_ident()

    def _end_write(self) -> None:
        self._writing, self._writer_ident = False, None

    def _raise_deferred_exit(self) -> None:
        code = self._deferred_exit
        if code is not None and self._writer_ident is None and self._deferred_ident == threading.get_ident():
            self._deferred_exit = self._deferred_ident = None
            raise SystemExit(code)

    def defer_exit(self, code: int) -> bool:
        """Called by a signal handler that wants to ``raise SystemExit(code)``: if the current thread is in
        the middle of writing a record, the exit is postponed until that write is complete (an exception
        inside the mcap writer would leave a half-built record and corrupt the rest of the file). Returns
        True if postponed (the handler must then return instead of raising)."""
        if self._writer_ident is not None and self._writer_ident == threading.get_ident():
            self._deferred_exit, self._deferred_ident = code, self._writer_ident
            return True
        return False

    def _write_pending(self, *, everything: bool = False) -> None:
        # A postponed SystemExit goes out after the record in progress, not after the whole queue (other
        # threads may keep it filled); what is left is written by the next writer or by close().
        while self._pending and (everything or self._deferred_exit is None):
            topic, now, data = self._pending.popleft()
            self._seq += 1
            self._writer.add_message(self._channels[topic], log_time=now, data=data, publish_time=now,
                                     sequence=self._seq)
            self._fh.flush()

    def frame(self, direction: str, frame: Frame, wire: bytes, mono: float | None = None) -> None:
        """Log a frame sent (``direction="tx"``) or received (``"rx"``) with its wire bytes."""
        if direction not in ("tx", "rx"):
            raise ValueError(f"direction must be 'tx' or 'rx', got {direction!r}")
        payload = {"mono": self._clock() if mono is None else mono, **frame_to_dict(frame), "hex": wire.hex()}
        self._write(f"/link/{direction}", payload)

    def rx_error(self, reason: str, detail: str = "", mono: float | None = None) -> None:
        self._write("/link/rx_error", {"mono": self._clock() if mono is None else mono, "reason": reason,
                                       "detail": detail})

    def event(self, event: str, mono: float | None = None, **fields: Any) -> None:
        self._write("/link/event", {"mono": self._clock() if mono is None else mono, "event": event, **fields})

    def message(self, topic: str, payload: dict[str, Any]) -> None:
        """Log ``payload`` (a JSON object) on any other ``topic`` (registered on first use, with a
        permissive schema), e.g. ``/drive/step``."""
        if topic not in self._channels:
            with self._lock:
                if self._closed:
                    return
                if topic not in self._channels:
                    schema = {"title": "atls." + topic.strip("/").replace("/", "."), "type": "object"}
                    self._begin_write()
                    try:
                        sid = self._writer.register_schema(name=schema["title"], encoding="jsonschema",
                                                           data=json.dumps(schema).encode())
                        self._channels[topic] = self._writer.register_channel(
                            topic=topic, message_encoding="json", schema_id=sid)
                    finally:
                        self._end_write()
            self._raise_deferred_exit()
        self._write(topic, payload)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._begin_write()
            try:
                self._write_pending(everything=True)
                self._closed = True
                self._writer.finish()
                self._fh.close()
            finally:
                self._end_write()
        self._raise_deferred_exit()


def read_messages(path: str | os.PathLike[str]) -> Iterator[tuple[str, dict[str, Any]]]:
    """``(topic, payload)`` of every complete message in an MCAP log, finished or cut short by a kill.

    Reads the records sequentially (no summary needed), so a file without its footer is read up to its
    last complete record.
    """
    topics: dict[int, str] = {}
    with open(path, "rb") as fh:
        records = StreamReader(fh, skip_magic=False).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except (EndOfFile, McapError, struct.error, ValueError):  # the end of a killed writer's file
                return
            if isinstance(record, Channel):
                topics[record.id] = record.topic
            elif isinstance(record, Message):
                yield topics[record.channel_id], json.loads(record.data)
