"""A MABx simulator: the receiving side of PROTOCOL.md behind a pty, for tests and rehearsals.

:class:`MabxCore` is the state machine alone (bytes in, events and STATUS frames out, time passed in), so
tests drive it with an injected clock; :func:`serve_pty` runs it behind ``os.openpty()`` with the real
clock, as ``atls mabx-sim`` does. The MABx implementation on the boat must behave like :class:`MabxCore`.

Events: one JSON object per line in the ``--log`` file, ``{"t": monotonic s, "event": name, ...}``. The
names and the fields of each are in :data:`EVENT_FIELDS` and tabulated in PROTOCOL.md section 11 (a
test checks that the two agree and that the simulator emits nothing else).
"""

from __future__ import annotations

import errno
import json
import math
import os
import select
import signal
import sys
import time
import tty
from dataclasses import dataclass
from typing import IO, Any, Callable

from .calibration import Calibration, CommandProblem
from .protocol import (ArmRequest, Command, Decoder, EStop, Frame, FrameError, Heartbeat, MabxState, Reason,
                       Reset, SequenceTracker, Status, StatusFlag, encode_frame)

__all__ = ["MabxConfig", "MabxCore", "serve_pty", "EVENT_FIELDS"]

Event = dict[str, Any]

EVENT_FIELDS: dict[str, tuple[str, ...]] = {
    "boot": (),
    "state": ("from", "to", "reason"),
    "command": ("seq", "rpm", "azimuth_e4", "gear", "throttle_mv", "steer_mv", "applied", "state"),
    "rejected": ("seq", "reason", "why"),
    "heartbeat": ("seq",),
    "armed": ("seq",),
    "arm_refused": ("seq", "reason", "state"),
    "disarmed": ("seq",),
    "disarm_ignored": ("seq", "state"),
    "neutral": ("since_last_command",),
    "command_resumed": ("seq",),
    "command_lost": ("since_last_command",),
    "failsafe": ("since_last_frame",),
    "link_lost": ("since_last_frame", "state"),
    "estop": ("seq", "reason", "check"),
    "reset": ("seq",),
    "reset_ignored": ("seq", "state"),
    "bad_frame": ("reason",),
    "duplicate": ("seq", "type"),
    "stale": ("seq", "type"),
    "late": ("seq", "type"),
    "drop": ("seq", "missing"),
}
"""Every event the simulator logs and its fields (besides ``t`` and ``event``); see PROTOCOL.md section 11."""


@dataclass(frozen=True)
class MabxConfig:
    """Receiver timing (PROTOCOL.md section 7); seconds unless named otherwise."""

    command_timeout_s: float = 0.25   # no valid COMMAND this long while ARMED -> outputs neutral
    command_lost_s: float = 1.5       # ... and this much longer -> FAILSAFE (COMMAND_LOST, latched)
    link_timeout_s: float = 1.5       # no valid frame this long -> FAILSAFE (latched)
    status_period_s: float = 0.1
    max_latency_ms: float = 250.0     # a frame held longer than this (vs the baseline) is "late"
    gear_dwell_min_s: float = 0.4     # the laptop dwells 0.5 s; the MABx checks 0.4 s (clock jitter margin)
    stream_min_commands: int = 3      # ARM needs this many consecutive commands, each within the timeout

    def __post_init__(self) -> None:
        for name in ("command_timeout_s", "command_lost_s", "link_timeout_s", "status_period_s", "max_latency_ms"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"MabxConfig.{name} must be positive, got {v!r}")
        if self.link_timeout_s <= self.command_timeout_s:
            raise ValueError("MabxConfig.link_timeout_s must exceed command_timeout_s")


class MabxCore:
    """The MABx state machine (BOOT, DISARMED, ARMED, FAILSAFE, ESTOP) and its watchdogs.

    Call :meth:`receive` with bytes from the laptop and :meth:`tick` at least every 10 ms; both take the
    current time [s] and return events. STATUS messages to send accumulate in :attr:`outbox`.
    Outputs (:attr:`gear`, :attr:`throttle_mv`, :attr:`steer_mv`) are the neutral values unless ARMED
    with a fresh valid command.
    """

    def __init__(self, calibration: Calibration, config: MabxConfig = MabxConfig(), now: float = 0.0) -> None:
        self.cal = calibration
        self.config = config
        self.decoder = Decoder()
        self.tracker = SequenceTracker(max_latency_ms=config.max_latency_ms)
        self.state = MabxState.BOOT
        self.reason = Reason.NONE
        self.rx_ok = self.rx_bad = self.rx_dropped = 0
        self.ack_seq = 0
        self.refused = False          # the frame ack_seq names was refused (STATUS flag REJECTED)
        self.last_frame_t: float | None = None
        self.last_command_t: float | None = None   # the last valid COMMAND, in any state (the watchdog)
        self.last_command: Command | None = None
        # The arming stream: valid COMMANDs received while DISARMED (PROTOCOL.md section 6).
        self.stream_count = 0
        self.stream_t: float | None = None
        self.command_timed_out = False
        self._timed_out_t = 0.0        # when the command watchdog fired (the COMMAND_LOST bound counts from it)
        self.armed_t: float | None = None  # when the MABx last entered ARMED (the watchdog starts there)
        self._link_lost = False
        self.outbox: list[Status] = []
        self._next_status = now
        self._neutral_outputs()
        self._engaged_gear = 0          # last non-neutral output gear
        self._neutral_since = -math.inf  # when the outputs last went to neutral from a gear
        self._events: list[Event] = [{"t": now, "event": "boot"}]

    # ------------------------------------------------------------------ outputs and state
    def _neutral_outputs(self, now: float | None = None) -> None:
        # Whatever makes the outputs leave a gear (a neutral COMMAND, the watchdog, a disarm, ESTOP,
        # FAILSAFE) starts the reversal dwell.
        if getattr(self, "gear", 0) != 0 and now is not None:
            self._engaged_gear, self._neutral_since = self.gear, now
        self.gear = 0
        self.throttle_mv = self.cal.throttle.neutral_mv
        self.steer_mv = self.cal.steer.centre_mv
        self.output_active = False

    def _apply(self, cmd: Command, now: float) -> None:
        if cmd.gear == 0 and self.gear != 0:
            self._engaged_gear, self._neutral_since = self.gear, now
        self.gear, self.throttle_mv, self.steer_mv = cmd.gear, cmd.throttle_mv, cmd.steer_mv
        self.output_active = True

    def _goto(self, state: MabxState, reason: Reason, now: float) -> None:
        old = self.state
        self.state, self.reason = state, reason
        if state != MabxState.ARMED:
            self._neutral_outputs(now)
            self.command_timed_out = False
        if state == MabxState.DISARMED:
            # A new arming stream is needed: commands received in another state never count toward one.
            self.stream_count, self.stream_t = 0, None
        self._emit(now, "state", **{"from": old.name, "to": state.name, "reason": reason.name})
        self._queue_status(now)

    def _emit(self, now: float, event: str, **fields: Any) -> None:
        self._events.append({"t": now, "event": event, **fields})

    def _queue_status(self, now: float) -> None:
        flags = ((StatusFlag.OUTPUT_ACTIVE if self.output_active else 0)
                 | (StatusFlag.COMMAND_TIMEOUT if self.command_timed_out else 0)
                 | (StatusFlag.REJECTED if self.refused else 0))
        self.outbox.append(Status(state=int(self.state), reason=int(self.reason), flags=int(flags),
                                  ack_seq=self.ack_seq, rx_ok=self.rx_ok & 0xFFFF, rx_bad=self.rx_bad & 0xFFFF,
                                  rx_dropped=self.rx_dropped & 0xFFFF, gear=self.gear,
                                  throttle_mv=self.throttle_mv, steer_mv=self.steer_mv))
        self._next_status = now + self.config.status_period_s

    def _refuse(self, reason: Reason) -> None:
        """The frame just accepted (ack_seq) is refused: ``reason`` goes in STATUS with the REJECTED flag."""
        self.reason, self.refused = reason, True

    def _take_events(self) -> list[Event]:
        ev, self._events = self._events, []
        return ev

    # ------------------------------------------------------------------ input
    def receive(self, data: bytes, now: float) -> list[Event]:
        """Process bytes from the laptop received at ``now`` [s]."""
        for item in self.decoder.feed(data):
            if isinstance(item, FrameError):
                self.rx_bad += 1
                self._emit(now, "bad_frame", reason=item.reason)
            else:
                self._on_frame(item, now)
        self._run_timers(now)
        return self._take_events()

    def _on_frame(self, frame: Frame, now: float) -> None:
        msg = frame.message
        if isinstance(msg, Status):  # a MABx-to-laptop type coming in: a loop-back or a crossed cable
            self.rx_bad += 1
            self._emit(now, "bad_frame", reason="direction")
            return
        verdict = self.tracker.check(frame.seq, frame.t_ms, 1000.0 * now)
        if verdict.dropped:
            self.rx_dropped += verdict.dropped
            self._emit(now, "drop", seq=frame.seq, missing=verdict.dropped)
        if not verdict.ok:
            self.rx_bad += 1
            self._emit(now, verdict.reason or "stale", seq=frame.seq, type=msg.TYPE.name)
            if isinstance(msg, EStop):
                # Stopping is always safe: an ESTOP that passed the CRC latches, however old, late or
                # repeated it is (a write that blocked for 0.5 s makes the laptop's e-stop late).
                self._estop(frame.seq, msg, verdict.reason or "stale", now)
            return
        self.rx_ok += 1
        self.ack_seq = frame.seq
        self.refused = False
        self.last_frame_t = now
        self._link_lost = False
        if self.state == MabxState.BOOT:
            self._goto(MabxState.DISARMED, Reason.FIRST_FRAME, now)
        if isinstance(msg, Command):
            self._on_command(frame.seq, msg, now)
        elif isinstance(msg, Heartbeat):
            self._emit(now, "heartbeat", seq=frame.seq)
        elif isinstance(msg, ArmRequest):
            self._on_arm(frame.seq, msg, now)
        elif isinstance(msg, EStop):
            self._estop(frame.seq, msg, "ok", now)
        elif isinstance(msg, Reset):
            if self.state in (MabxState.FAILSAFE, MabxState.ESTOP):
                self._emit(now, "reset", seq=frame.seq)
                self._goto(MabxState.DISARMED, Reason.RESET, now)
            else:
                self._emit(now, "reset_ignored", seq=frame.seq, state=self.state.name)
                self._queue_status(now)

    def _estop(self, seq: int, msg: EStop, check: str, now: float) -> None:
        self._emit(now, "estop", seq=seq, reason=msg.reason, check=check)
        self._goto(MabxState.ESTOP, Reason.ESTOP_FRAME, now)

    def _shift_problem(self, cmd: Command, now: float) -> CommandProblem | None:
        """Section 8 rule 5 (ARMED only): no reversal without neutral, nor before the dwell."""
        if self.state != MabxState.ARMED or cmd.gear == 0 or cmd.gear == self.gear:
            return None
        if self.gear == -cmd.gear:
            return CommandProblem(Reason.COMMAND_REJECTED_SHIFT,
                                  f"gear {cmd.gear} straight from gear {self.gear} (must pass neutral)")
        if self._engaged_gear == -cmd.gear and now - self._neutral_since < self.config.gear_dwell_min_s:
            return CommandProblem(Reason.COMMAND_REJECTED_SHIFT,
                                  f"gear {cmd.gear} after {now - self._neutral_since:.3f} s in neutral "
                                  f"(< {self.config.gear_dwell_min_s} s)")
        return None

    def _on_command(self, seq: int, cmd: Command, now: float) -> None:
        problem = self.cal.check_command(cmd) or self._shift_problem(cmd, now)
        if problem is not None:
            self.rx_bad += 1
            self._refuse(problem.reason)
            self.stream_count, self.stream_t = 0, None  # a refused command breaks an arming stream
            self._emit(now, "rejected", seq=seq, reason=problem.reason.name, why=problem.why)
            self._queue_status(now)  # the laptop waiting on this seq learns at once
            return
        self.last_command_t, self.last_command = now, cmd
        if self.state == MabxState.DISARMED:
            fresh = self.stream_t is not None and now - self.stream_t <= self.config.command_timeout_s
            self.stream_count = self.stream_count + 1 if fresh else 1
            self.stream_t = now
        applied = self.state == MabxState.ARMED
        if applied:
            if self.command_timed_out:
                self.command_timed_out = False
                self.reason = Reason.COMMAND_RESUMED
                self._emit(now, "command_resumed", seq=seq)
            self._apply(cmd, now)
        self._emit(now, "command", seq=seq, rpm=cmd.rpm, azimuth_e4=cmd.azimuth_e4, gear=cmd.gear,
                   throttle_mv=cmd.throttle_mv, steer_mv=cmd.steer_mv, applied=applied, state=self.state.name)
        self._queue_status(now)

    def _on_arm(self, seq: int, msg: ArmRequest, now: float) -> None:
        if msg.arm == 0:
            if self.state == MabxState.ARMED:
                self._emit(now, "disarmed", seq=seq)
                self._goto(MabxState.DISARMED, Reason.DISARM_REQUEST, now)
            else:  # nothing to disarm: not an error, nothing changes
                self._emit(now, "disarm_ignored", seq=seq, state=self.state.name)
                self._queue_status(now)
            return
        refusal: Reason | None = None
        live = (self.stream_t is not None and now - self.stream_t <= self.config.command_timeout_s
                and self.stream_count >= self.config.stream_min_commands)
        if self.state != MabxState.DISARMED:
            refusal = Reason.ARM_REFUSED_STATE
        elif not live:
            refusal = Reason.ARM_REFUSED_NO_STREAM
        elif self.last_command is None or not self.last_command.is_neutral:
            refusal = Reason.ARM_REFUSED_NOT_NEUTRAL
        if refusal is not None:
            self._refuse(refusal)
            self._emit(now, "arm_refused", seq=seq, reason=refusal.name, state=self.state.name)
            self._queue_status(now)
            return
        self._emit(now, "armed", seq=seq)
        self.armed_t = now
        self._goto(MabxState.ARMED, Reason.ARMED, now)

    # ------------------------------------------------------------------ timers
    def tick(self, now: float) -> list[Event]:
        """Run the watchdogs and the STATUS timer at ``now`` [s]; returns the events since the last call."""
        self._run_timers(now)
        return self._take_events()

    def _run_timers(self, now: float) -> None:
        cfg = self.config
        if self.last_frame_t is not None and not self._link_lost and now - self.last_frame_t >= cfg.link_timeout_s:
            self._link_lost = True
            # Forget the sender: a restarted laptop (seq from 0) is accepted again, but only from FAILSAFE.
            self.tracker.reset()
            self.stream_count, self.stream_t = 0, None
            self.last_command_t = None
            if self.state == MabxState.ARMED:
                self._emit(now, "failsafe", since_last_frame=now - self.last_frame_t)
                self._goto(MabxState.FAILSAFE, Reason.LINK_TIMEOUT, now)
            else:
                # Disarmed (outputs already neutral) or already latched: nothing for an operator to check,
                # so no latch; the laptop that left is forgotten, a new one must arm from scratch.
                self._emit(now, "link_lost", since_last_frame=now - self.last_frame_t, state=self.state.name)
        watchdog_t = self._watchdog_start()
        if watchdog_t is not None and now - watchdog_t >= cfg.command_timeout_s:
            self._emit(now, "neutral", since_last_command=now - watchdog_t)
            self._neutral_outputs(now)
            self.command_timed_out = True
            self._timed_out_t = watchdog_t + cfg.command_timeout_s
            self.reason = Reason.COMMAND_TIMEOUT
            self._queue_status(now)
        if (self.state == MabxState.ARMED and self.command_timed_out
                and now - self._timed_out_t >= cfg.command_lost_s):
            # Heartbeats alone (or only refused commands) must not keep a session armed: driving would
            # resume on the next valid COMMAND with no operator action.
            self._emit(now, "command_lost", since_last_command=now - (self._timed_out_t - cfg.command_timeout_s))
            self._goto(MabxState.FAILSAFE, Reason.COMMAND_LOST, now)
        if now >= self._next_status:
            self._queue_status(now)

    def next_deadline(self, now: float) -> float:
        """The earliest time [s] at which :meth:`tick` has something to do."""
        cfg = self.config
        t = self._next_status
        if self.last_frame_t is not None and not self._link_lost:
            t = min(t, self.last_frame_t + cfg.link_timeout_s)
        watchdog_t = self._watchdog_start()
        if watchdog_t is not None:
            t = min(t, watchdog_t + cfg.command_timeout_s)
        if self.state == MabxState.ARMED and self.command_timed_out:
            t = min(t, self._timed_out_t + cfg.command_lost_s)
        return max(t, now)

    def _watchdog_start(self) -> float | None:
        """While ARMED and not yet timed out: the time the command watchdog counts from (the last valid
        COMMAND, or the ARM if no COMMAND came after it); else None."""
        if self.state != MabxState.ARMED or self.command_timed_out:
            return None
        times = [t for t in (self.last_command_t, self.armed_t) if t is not None]
        return max(times) if times else None


# ---------------------------------------------------------------------------------------------- pty
def serve_pty(core: MabxCore, events_out: IO[str], *, clock: Callable[[], float] = time.monotonic,
              announce: IO[str] = sys.stdout, max_wait_s: float = 0.01) -> int:
    """Run ``core`` behind a new pty until SIGTERM/SIGINT; returns the exit status (0).

    Prints the pty path (the port to give ``atls replay``/``drive``) as the first line of ``announce``,
    then writes one JSON event per line to ``events_out`` (flushed per line). STATUS frames go out
    through the master side, non-blocking: if nobody reads them they are dropped, never allowed to stall
    the watchdogs.
    """
    master, slave = os.openpty()
    # Raw before anyone opens it: no echo (our own frames would come back) and no line editing.
    tty.setraw(slave)
    os.set_blocking(master, False)
    # Keep our own slave descriptor open: reads on the master then never fail with EIO when the laptop
    # closes its end, so the watchdogs keep running across sender restarts and kills.
    path = os.ttyname(slave)
    stop = {"flag": False}

    def on_signal(signum: int, _frame: Any) -> None:
        stop["flag"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    seq = 0
    t0 = clock()

    def write_events(events: list[Event]) -> None:
        for ev in events:
            events_out.write(json.dumps(ev, separators=(",", ":")) + "\n")
        if events:
            events_out.flush()

    try:
        print(path, file=announce, flush=True)
        write_events(core._take_events())
        while not stop["flag"]:
            now = clock()
            timeout = min(max_wait_s, max(0.0, core.next_deadline(now) - now))
            try:
                readable, _, _ = select.select([master], [], [], timeout)
            except InterruptedError:  # pragma: no cover - PEP 475 retries; kept for clarity
                continue
            data = b""
            if readable:
                try:
                    data = os.read(master, 4096)
                except BlockingIOError:
                    data = b""
                except OSError as exc:
                    if exc.errno != errno.EIO:
                        raise
            now = clock()
            write_events(core.receive(data, now) if data else core.tick(now))
            while core.outbox:
                status = core.outbox.pop(0)
                wire = encode_frame(Frame(seq=seq, t_ms=int((clock() - t0) * 1000) & 0xFFFFFFFF, message=status))
                seq = (seq + 1) & 0xFFFF
                try:
                    os.write(master, wire)
                except BlockingIOError:
                    pass  # nobody reading: a STATUS is only news, dropping it is safe
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        os.close(master)
        os.close(slave)
    return 0
