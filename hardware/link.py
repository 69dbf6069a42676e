"""The laptop side of the MABx link: command shaping, the command stream, arming and the e-stop.

Every command that reaches the wire goes through :class:`CommandShaper` (slew-rate limits; forward and
reverse only through neutral, with a dwell) and :class:`~hardware.calibration.Calibration` (joystick
outputs inside the measured window), then :func:`~hardware.protocol.encode_frame`. :class:`Link` owns the
sequence numbers and the port. Timing (PROTOCOL.md section 7): a COMMAND every 50 ms, a HEARTBEAT every
200 ms; the MABx neutralises after 250 ms without a command and fails safe after 1.5 s without any frame.

E-stop: :meth:`Link.estop` (also on SIGINT/SIGTERM once :meth:`Link.install_signal_handlers` ran) sends an
ESTOP frame and a neutral COMMAND (and the ESTOP again if its first write failed) and drains the port
before returning; after it, the link only ever sends neutral commands and heartbeats. The MABx latches any
ESTOP that passes its CRC, however late it arrives.

Before a COMMAND goes out, :meth:`Link.send` runs the MABx's own checks on it against this calibration
(:meth:`~hardware.calibration.Calibration.check_command`), so a command the MABx would refuse is never
sent; if the MABx still refuses one (its copy of the calibration differs), :meth:`Link.raise_if_rejected`
stops ``replay`` and ``drive`` at once instead of letting the session run on neutral outputs.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass
from types import FrameType
from typing import Any, Callable

from .calibration import AxisCommand, Calibration
from .mcap_log import McapLog
from .protocol import (ArmRequest, Command, Decoder, EStop, Frame, FrameError, Heartbeat, MabxState, Message,
                       Reason, Reset, SequenceTracker, Status, StatusFlag, encode_frame)
from .transport import SerialTransport

__all__ = ["CommandShaper", "ShapedCommand", "LinkTiming", "Link", "LinkError", "SentCommand", "seq_reached"]

Clock = Callable[[], float]


class LinkError(ValueError):
    """The link cannot do what was asked (MABx silent, arming refused, latched failsafe...).

    A ``ValueError`` so the ``atls`` command line reports it as a clean error (exit status 2).
    """


def _finite(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class ShapedCommand:
    """Output of the shaper: engine speed [RPM] (0 in neutral), azimuth [rad], gear -1/0/+1."""

    rpm: float
    azimuth: float
    gear: int


class CommandShaper:
    """Turns (RPM, azimuth) targets into commands the drive train can follow.

    - Targets are clipped to ``+-rpm_limit`` and ``+-azimuth_limit``.
    - Engine speed and azimuth move at most ``rpm_slew`` [RPM/s] and ``azimuth_slew`` [rad/s].
    - ``|rpm| < neutral_rpm`` is neutral; in gear ``|rpm| >= neutral_rpm``. To change direction the speed
      first slews down to ``neutral_rpm``, then the gear goes to neutral and stays there ``gear_dwell_s``
      before the other gear engages at ``neutral_rpm`` (idle in gear). Re-engaging the *same* gear needs
      no dwell (no shift of direction happens).

    Time is the sum of the ``dt`` passed to :meth:`step`, so the shaper is deterministic and works the
    same against a real clock, a simulated one, or a recorded episode.
    """

    def __init__(self, *, neutral_rpm: float, rpm_limit: float, azimuth_limit: float, rpm_slew: float,
                 azimuth_slew: float, gear_dwell_s: float) -> None:
        for name, v in (("neutral_rpm", neutral_rpm), ("rpm_limit", rpm_limit), ("azimuth_limit", azimuth_limit),
                        ("rpm_slew", rpm_slew), ("azimuth_slew", azimuth_slew)):
            if not _finite(name, v) > 0:
                raise ValueError(f"{name} must be positive, got {v!r}")
        if not _finite("gear_dwell_s", gear_dwell_s) >= 0:
            raise ValueError(f"gear_dwell_s must be >= 0, got {gear_dwell_s!r}")
        if rpm_limit < neutral_rpm:
            raise ValueError(f"rpm_limit ({rpm_limit}) is below neutral_rpm ({neutral_rpm}): no gear could engage")
        self.neutral_rpm = float(neutral_rpm)
        self.rpm_limit = float(rpm_limit)
        self.azimuth_limit = float(azimuth_limit)
        self.rpm_slew = float(rpm_slew)
        self.azimuth_slew = float(azimuth_slew)
        self.gear_dwell_s = float(gear_dwell_s)
        self.time = 0.0
        self.rpm = 0.0
        self.azimuth = 0.0
        self.gear = 0
        self._last_gear = 0          # the gear engaged before the current neutral spell
        self._neutral_since = -math.inf

    @classmethod
    def from_calibration(cls, cal: Calibration) -> "CommandShaper":
        """A shaper with the calibration's limits; neutral below the joystick's engage speed."""
        lim = cal.limits
        return cls(neutral_rpm=cal.throttle.idle_rpm, rpm_limit=lim.rpm_limit, azimuth_limit=lim.azimuth_limit,
                   rpm_slew=lim.rpm_slew, azimuth_slew=lim.azimuth_slew, gear_dwell_s=lim.gear_dwell_s)

    @property
    def state(self) -> ShapedCommand:
        return ShapedCommand(self.rpm, self.azimuth, self.gear)

    def force_neutral(self) -> ShapedCommand:
        """Neutral now (e-stop, end of a run); the dwell counts from here. Azimuth is kept."""
        if self.gear != 0:
            self._last_gear = self.gear
            self._neutral_since = self.time
        self.gear, self.rpm = 0, 0.0
        return self.state

    def step(self, target_rpm: float, target_azimuth: float, dt: float) -> ShapedCommand:
        """Advance ``dt`` [s] toward the targets [RPM, rad]; returns the command to send.

        :raises ValueError: a non-finite target or a negative/non-finite ``dt`` (the state is unchanged).
        """
        t_rpm = _finite("target rpm", target_rpm)
        t_az = _finite("target azimuth", target_azimuth)
        dt = _finite("dt", dt)
        if dt < 0:
            raise ValueError(f"dt must be >= 0, got {dt!r}")
        t_rpm = min(max(t_rpm, -self.rpm_limit), self.rpm_limit)
        t_az = min(max(t_az, -self.azimuth_limit), self.azimuth_limit)
        self.time += dt
        t_gear = 0 if abs(t_rpm) < self.neutral_rpm else (1 if t_rpm > 0 else -1)
        max_d = self.rpm_slew * dt
        if self.gear != 0:
            # In gear: follow the target within the gear, or come down to idle and drop to neutral.
            goal = t_rpm if t_gear == self.gear else self.gear * self.neutral_rpm
            self.rpm += min(max(goal - self.rpm, -max_d), max_d)
            if t_gear != self.gear and abs(self.rpm) <= self.neutral_rpm:
                self.force_neutral()
        elif t_gear != 0:
            reversing = self._last_gear == -t_gear
            if not reversing or self.time - self._neutral_since >= self.gear_dwell_s - 1e-9:
                self.gear = t_gear
                self.rpm = t_gear * self.neutral_rpm  # a gear engages at idle; the slew continues from there
        max_a = self.azimuth_slew * dt
        self.azimuth += min(max(t_az - self.azimuth, -max_a), max_a)
        return self.state


@dataclass(frozen=True)
class LinkTiming:
    """Laptop-side timing (PROTOCOL.md section 7); seconds unless named otherwise."""

    command_period_s: float = 0.05     # 20 Hz: four commands may be lost before the 250 ms watchdog
    heartbeat_period_s: float = 0.2
    target_timeout_s: float = 0.5      # live stream: no new target from the agent -> shape to neutral
    neutral_before_arm_s: float = 0.3  # neutral commands streamed before ARM (the MABx wants >= 3)
    arm_timeout_s: float = 2.0         # wait this long for a STATUS answering a request
    peer_timeout_s: float = 1.5        # no STATUS for this long: the MABx is considered lost
    max_latency_ms: float = 250.0      # a STATUS held longer than this (vs the baseline) is "late", rejected
    estop_lock_timeout_s: float = 0.25  # estop() waits this long for the link; then it writes directly


@dataclass(frozen=True)
class SentCommand:
    """A COMMAND that went out: its frame, the axis command and the wire bytes."""

    frame: Frame
    axes: AxisCommand
    wire: bytes


def seq_reached(ack: int, seq: int) -> bool:
    """True if sequence number ``ack`` is ``seq`` or after it (mod 2^16)."""
    return ((ack - seq) & 0xFFFF) < 0x8000


class Link:
    """One laptop-to-MABx link over a :class:`~hardware.transport.SerialTransport` (or any object with
    ``write``/``read``/``drain``/``close``).

    :param clock: monotonic seconds (injected in tests). ``t_ms`` on the wire is this clock in ms since
        the ``Link`` was created, so a restarted laptop's time goes backward and the MABx rejects it as
        stale until its link timeout fails safe (PROTOCOL.md section 5).
    :param log: optional :class:`~hardware.mcap_log.McapLog`; every frame and state change goes there.
    """

    def __init__(self, transport: SerialTransport | Any, calibration: Calibration, *,
                 timing: LinkTiming = LinkTiming(), clock: Clock = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, log: McapLog | None = None) -> None:
        self.transport = transport
        self.calibration = calibration
        self.timing = timing
        self.clock = clock
        self.sleep = sleep
        self.log = log
        self.shaper = CommandShaper.from_calibration(calibration)
        self._lock = threading.RLock()     # RLock: the e-stop may run in a signal handler on this thread
        self._rx_lock = threading.Lock()   # held across read + decode: one poller at a time, bytes in order
        self._seq = 0
        self._t0 = clock()                 # t_ms origin: this link's creation
        self._decoder = Decoder()
        self._peer = SequenceTracker(max_latency_ms=timing.max_latency_ms)
        self.status: Status | None = None
        self.status_time = -math.inf
        # Every accepted STATUS, numbered, so wait_status() sees those another thread's poll() consumed.
        self._status_lock = threading.Lock()
        self._status_count = 0
        self._recent_status: deque[tuple[int, Status]] = deque(maxlen=256)
        self.rx_errors = 0
        self._target = (0.0, 0.0)
        self._target_time = -math.inf
        self._target_stale = False
        self._sent_seqs: deque[int] = deque(maxlen=1024)
        self._sent_commands: deque[int] = deque(maxlen=1024)
        self.rejection: tuple[int, Reason] | None = None  # the first COMMAND of ours the MABx refused
        self._last_command: SentCommand | None = None
        self._last_command_time = -math.inf
        self._last_heartbeat = -math.inf
        self.estopped = False
        self._stream: threading.Thread | None = None
        self._stream_stop = threading.Event()
        self.stream_error: BaseException | None = None

    # ------------------------------------------------------------------ sending
    def _t_ms(self) -> int:
        return int((self.clock() - self._t0) * 1000.0) & 0xFFFFFFFF

    def send(self, message: Message) -> Frame:
        """Encode and write one frame; a message that fails to encode sends nothing (seq not used).

        After an e-stop only ESTOP, HEARTBEAT and neutral COMMANDs are allowed (:class:`LinkError`).
        """
        with self._lock:
            if self.estopped and not (isinstance(message, (EStop, Heartbeat))
                                      or (isinstance(message, Command) and message.is_neutral)):
                raise LinkError(f"link is e-stopped: refusing to send {type(message).__name__}")
            if isinstance(message, Command):
                problem = self.calibration.check_command(message)
                if problem is not None:  # the MABx would refuse it: a laptop-side bug, never sent
                    raise LinkError(f"refusing to send a COMMAND the MABx would reject ({problem.reason.name}): "
                                    f"{problem.why}")
            frame = Frame(seq=self._seq, t_ms=self._t_ms(), message=message)
            wire = encode_frame(frame)
            # The seq is taken before the write: an e-stop from a signal handler interrupting this write
            # must not reuse it (the MABx would drop the ESTOP as a duplicate).
            self._seq = (self._seq + 1) & 0xFFFF
            self._sent_seqs.append(frame.seq)
            if isinstance(message, Command):
                self._sent_commands.append(frame.seq)
            self.transport.write(wire)
            if self.log is not None:
                self.log.frame("tx", frame, wire)
            return frame

    def set_target(self, rpm: float, azimuth: float) -> None:
        """The command the agent wants: engine speed [RPM, negative = reverse], azimuth [rad].

        :raises ValueError: non-finite values (the previous target stays).
        """
        rpm = _finite("rpm target", rpm)
        azimuth = _finite("azimuth target", azimuth)
        with self._lock:
            self._target = (rpm, azimuth)
            self._target_time = self.clock()
            self._target_stale = False

    def _send_axes(self, axes: AxisCommand) -> SentCommand:
        msg = axes.to_message()
        with self._lock:
            frame = self.send(msg)
            sent = SentCommand(frame=frame, axes=axes, wire=encode_frame(frame))
            self._last_command, self._last_command_time = sent, self.clock()
            return sent

    def step(self, dt: float, *, target: tuple[float, float] | None = None) -> SentCommand:
        """Shape toward the target over ``dt`` [s] and send one COMMAND (neutral once e-stopped).

        ``target`` (RPM, rad) overrides the stored one for this step (replay and the lock-step sim pass it
        explicitly; the live stream uses :meth:`set_target`). A stored target older than
        ``timing.target_timeout_s`` counts as neutral: a hung agent cannot keep the boat going.
        """
        with self._lock:
            if self.estopped:
                return self._send_axes(self.calibration.neutral())
            if target is None:
                if self.clock() - self._target_time > self.timing.target_timeout_s:
                    if not self._target_stale:
                        self._target_stale = True
                        self.event("target_timeout", target=list(self._target))
                    target = (0.0, self.shaper.azimuth)  # engines to neutral, steering held
                else:
                    target = self._target
            shaped = self.shaper.step(target[0], target[1], dt)
            return self._send_axes(self.calibration.to_axes(shaped.rpm, shaped.azimuth))

    def send_neutral(self) -> SentCommand:
        """A neutral COMMAND now (no slew: dropping to neutral is always allowed); the target is cleared."""
        with self._lock:
            self.shaper.force_neutral()
            self._target = (0.0, self.shaper.azimuth)
            axes = self.calibration.to_axes(0.0, self.shaper.azimuth)
            return self._send_axes(axes)

    def repeat_last(self) -> SentCommand:
        """Send the last command again (new seq and time stamp); neutral if there was none."""
        with self._lock:
            if self._last_command is None or self.estopped:
                return self._send_axes(self.calibration.neutral())
            return self._send_axes(self._last_command.axes)

    def heartbeat(self) -> Frame:
        with self._lock:
            self._last_heartbeat = self.clock()
            return self.send(Heartbeat())

    def heartbeat_if_due(self) -> None:
        if self.clock() - self._last_heartbeat >= self.timing.heartbeat_period_s:
            self.heartbeat()

    # ------------------------------------------------------------------ receiving
    def poll(self, timeout: float = 0.0) -> list[Status]:
        """Read what the MABx sent (waiting up to ``timeout`` [s]); returns the new valid STATUS frames.

        Thread-safe: concurrent callers take turns (read and decode happen under one lock, so bytes reach
        the decoder in the order they were read); each STATUS is returned to one caller only, but
        :meth:`wait_status` also sees the ones another thread's ``poll`` returned.
        """
        out: list[Status] = []
        with self._rx_lock:
            data = self.transport.read(timeout)
            if not data:
                return out
            now = self.clock()
            if now - self.status_time > self.timing.peer_timeout_s:
                self._peer.reset()  # a silent MABx may have rebooted: its seq starts again
            for item in self._decoder.feed(data):
                if isinstance(item, FrameError):
                    self.rx_errors += 1
                    if self.log is not None:
                        self.log.rx_error(item.reason, str(item))
                    continue
                if self.log is not None:
                    self.log.frame("rx", item, encode_frame(item))
                if not isinstance(item.message, Status):
                    self.rx_errors += 1
                    if self.log is not None:
                        self.log.rx_error("direction", f"{type(item.message).__name__} received from the MABx")
                    continue
                verdict = self._peer.check(item.seq, item.t_ms, 1000.0 * now)
                if not verdict.ok:
                    self.rx_errors += 1
                    if self.log is not None:
                        self.log.rx_error(verdict.reason or "sequence", f"STATUS seq {item.seq}")
                    continue
                old = self.status
                with self._status_lock:
                    self.status, self.status_time = item.message, now
                    self._status_count += 1
                    self._recent_status.append((self._status_count, item.message))
                if self.log is not None and (old is None or old.state != item.message.state):
                    self.log.event("mabx_state", state=MabxState(item.message.state).name,
                                   reason=Reason(item.message.reason).name)
                if (item.message.flags & StatusFlag.REJECTED and self.rejection is None
                        and item.message.ack_seq in self._sent_commands):
                    self.rejection = (item.message.ack_seq, Reason(item.message.reason))
                    self.event("command_rejected", seq=item.message.ack_seq, reason=Reason(item.message.reason).name)
                out.append(item.message)
        return out

    def acknowledges(self, status: Status, seq: int) -> bool:
        """True if ``status`` answers our frame ``seq`` or a later one (PROTOCOL.md section 5, "Matching a
        reply"): its ``ack_seq`` is ``seq`` or after it, and a seq this link sent recently. An earlier laptop
        session's last ``ack_seq`` can coincide with one of ours; :meth:`arm` therefore first waits for two
        different ``ack_seq`` values of this link before it believes that the MABx hears it."""
        return status.ack_seq in self._sent_seqs and seq_reached(status.ack_seq, seq)

    def raise_if_rejected(self) -> None:
        """Raise :class:`LinkError` if the MABx refused one of this link's COMMANDs (STATUS flag REJECTED
        with that COMMAND's seq in ``ack_seq``). The laptop checks each command against its calibration
        before sending, so this means the two ends disagree (a different calibration on the MABx):
        driving on would only hold the outputs at neutral until the MABx fails safe."""
        if self.rejection is not None:
            seq, reason = self.rejection
            raise LinkError(f"the MABx rejected COMMAND seq {seq}: {reason.name} (does its calibration match "
                            f"{self.calibration.source}?)")

    def mabx_state(self) -> MabxState | None:
        """The MABx state from the last STATUS, or None if none arrived within ``peer_timeout_s``."""
        if self.status is None or self.clock() - self.status_time > self.timing.peer_timeout_s:
            return None
        return MabxState(self.status.state)

    def wait_status(self, predicate: Callable[[Status], bool], timeout: float, *,
                    stream_neutral: bool = False) -> Status | None:
        """Poll until a STATUS satisfies ``predicate`` or ``timeout`` [s] passes (then None).

        The STATUS frames considered are the last one received (if within ``timing.peer_timeout_s``) and
        every one received from then on, whichever thread's :meth:`poll` read it (the background stream
        polls too). With ``stream_neutral`` the wait keeps the link alive with neutral commands and
        heartbeats.
        """
        deadline = self.clock() + timeout
        with self._status_lock:
            seen = self._status_count
            if self.status is not None and self.clock() - self.status_time <= self.timing.peer_timeout_s:
                seen -= 1  # the latest STATUS counts too: another thread may have read the answer already
        polled = False
        while True:
            with self._status_lock:
                fresh = [(n, st) for n, st in self._recent_status if n > seen]
            for n, st in fresh:
                seen = n
                if predicate(st):
                    return st
            if polled and self.clock() >= deadline:
                return None
            if stream_neutral and self._stream is None:
                if self.clock() - self._last_command_time >= self.timing.command_period_s:
                    self.send_neutral()
                self.heartbeat_if_due()
            self.poll(timeout=min(0.01, max(0.0, deadline - self.clock())))
            polled = True

    # ------------------------------------------------------------------ state changes
    def _request(self, message: Message, what: str) -> Status:
        frame = self.send(message)
        st = self.wait_status(lambda s: self.acknowledges(s, frame.seq), self.timing.arm_timeout_s,
                              stream_neutral=True)
        if st is None:
            raise LinkError(f"no STATUS from the MABx answering the {what} within {self.timing.arm_timeout_s} s")
        return st

    def arm(self, *, allow_reset: bool = False) -> Status:
        """The arming sequence: MABx alive, (reset if allowed), neutral stream, ARM, confirm ARMED.

        :raises LinkError: no STATUS, a latched FAILSAFE/ESTOP without ``allow_reset``, a MABx that is
            already ARMED (by an earlier session or process: never taken over; it fails safe 1.5 s after
            this link stops sending, then needs ``allow_reset``), or a refusal (the reason the MABx gave
            is in the message). The link keeps streaming neutral throughout.
        """
        if self.estopped:
            raise LinkError("link is e-stopped: arming refused")
        # Wait until the MABx hears *this* session (a restarted sender's frames are duplicates, stale, then
        # late until the MABx's link timeout forgets the old session, failing safe if armed).
        first = self._seq
        acks: set[int] = set()

        def heard(s: Status) -> bool:
            # Two different ack_seq values, both ours: a frozen ack_seq left by an earlier session cannot
            # pass for this session's (it may coincide with one of our seqs once, never with two).
            if self.acknowledges(s, first):
                acks.add(s.ack_seq)
            return len(acks) >= 2

        st = self.wait_status(heard, self.timing.arm_timeout_s, stream_neutral=True)
        if st is None:
            raise LinkError(f"no STATUS from the MABx acknowledging this link within {self.timing.arm_timeout_s} s: "
                            f"is it on, and is this the right port?")
        state = MabxState(st.state)
        if state in (MabxState.FAILSAFE, MabxState.ESTOP):
            if not allow_reset:
                raise LinkError(f"the MABx is latched in {state.name} ({Reason(st.reason).name}); "
                                f"check the boat, then clear it with --reset")
            st = self._request(Reset(), "RESET")
            if st.state != MabxState.DISARMED:
                raise LinkError(f"RESET did not clear the MABx: state {MabxState(st.state).name}")
        elif state == MabxState.ARMED:
            raise LinkError("the MABx is already ARMED by another session (a laptop process restarted while "
                            "armed?): refusing to take it over; stop this process, let the MABx fail safe "
                            f"({self.timing.peer_timeout_s} s without frames), check the boat, then arm with "
                            "--reset")
        self.event("arming")
        # A live neutral stream first: the MABx refuses ARM without one.
        self.wait_status(lambda s: False, self.timing.neutral_before_arm_s, stream_neutral=True)
        st = self._request(ArmRequest(arm=1), "ARM request")
        if st.state != MabxState.ARMED:
            raise LinkError(f"arming refused by the MABx: {Reason(st.reason).name} "
                            f"(state {MabxState(st.state).name})")
        self.event("armed")
        return st

    def disarm(self) -> Status | None:
        """Neutral, then ARM(0); returns the answering STATUS (None if the MABx did not answer, or the link
        is e-stopped and sent no ARM(0); callers treat None as a failure)."""
        self.send_neutral()
        frame = self.send(ArmRequest(arm=0)) if not self.estopped else None
        self.event("disarm")
        if frame is None:
            return None
        return self.wait_status(lambda s: self.acknowledges(s, frame.seq), self.timing.arm_timeout_s,
                                stream_neutral=True)

    def estop(self, reason: int = 2) -> None:
        """ESTOP frame, then a neutral COMMAND, then the ESTOP again if its first write failed, then drain
        the port. Never raises (it is the last resort) and never hangs on the link: each step is tried even
        if the previous one failed, and if another thread holds the link for more than
        ``timing.estop_lock_timeout_s`` the frames are written straight to the transport.

        ``reason``: 1 signal, 2 operator, 3 fault (PROTOCOL.md).
        """
        self.estopped = True  # first: every other sender is limited to neutral from now on
        locked = self._lock.acquire(timeout=self.timing.estop_lock_timeout_s)
        try:
            if locked:
                self.shaper.force_neutral()
                steps: list[tuple[str, Callable[[], Any]]] = [
                    ("estop", lambda: self.send(EStop(reason=reason))),
                    ("neutral", lambda: self._send_axes(self.calibration.neutral())),
                    ("drain", self.transport.drain)]
            else:
                self.event("estop_lock_timeout")
                steps = [("estop", lambda: self._send_unlocked(EStop(reason=reason))),
                         ("neutral", lambda: self._send_unlocked(self.calibration.neutral().to_message())),
                         ("drain", self.transport.drain)]
            # If the ESTOP write failed (a write timeout may have put half a frame on the wire), it is sent
            # once more after the neutral COMMAND: the MABx latches it even though it is now late.
            steps.insert(2, ("estop_retry", steps[0][1]))
            failed: set[str] = set()
            for what, step in steps:
                if what == "estop_retry" and "estop" not in failed:
                    continue
                try:
                    step()
                except Exception as exc:  # noqa: BLE001 - the e-stop must go on whatever failed
                    failed.add(what)
                    self.event("estop_send_failed", step=what, error=repr(exc))
            self.event("estop", reason=reason)
        finally:
            if locked:
                self._lock.release()

    def _send_unlocked(self, message: Message) -> None:
        """The e-stop's fallback when the link lock is stuck: encode and write without the lock. Another
        thread may be mid-frame on the wire; the leading 0x00 of each frame makes the MABx drop the
        interrupted fragment and decode this frame on its own."""
        # The seq is taken under the transport's write lock: the stuck writer's next frame, numbered after
        # it waits for the same lock, cannot reach the wire first and make this one stale.
        with getattr(self.transport, "write_lock", contextlib.nullcontext()):
            seq, self._seq = self._seq, (self._seq + 1) & 0xFFFF
            frame = Frame(seq=seq, t_ms=self._t_ms(), message=message)
            wire = encode_frame(frame)
            self.transport.write(wire)
        if self.log is not None:
            self.log.frame("tx", frame, wire)

    def event(self, name: str, **fields: Any) -> None:
        """Log a laptop-side event to the MCAP log (if any)."""
        if self.log is not None:
            self.log.event(name, **fields)

    # ------------------------------------------------------------------ background stream
    def start_stream(self, mode: str = "shape") -> None:
        """Start the background stream at ``timing.command_period_s`` (absolute deadlines).

        ``mode="shape"`` (live): every tick shapes toward the target set with :meth:`set_target` and sends.
        ``mode="repeat"`` (lock-step simulation): a tick only resends the last command if nothing was sent
        for a period, so the MABx watchdog does not fire while the simulated world waits for the agent
        (the simulated boat does not move meanwhile, so repeating the last command is harmless there; it
        would not be on a real boat, which is why live mode shapes toward a target that times out).
        Heartbeats and STATUS polling run in both modes. A failure stops the stream and is kept in
        :attr:`stream_error`; the MABx watchdog then takes over.
        """
        if mode not in ("shape", "repeat"):
            raise ValueError(f"mode must be 'shape' or 'repeat', got {mode!r}")
        if self._stream is not None:
            raise LinkError("the stream is already running")
        self._stream_stop.clear()
        self._stream = threading.Thread(target=self._run_stream, args=(mode,), name="mabx-stream", daemon=True)
        self._stream.start()

    def _run_stream(self, mode: str) -> None:
        period = self.timing.command_period_s
        next_tick = self.clock()
        try:
            while not self._stream_stop.is_set():
                if mode == "shape":
                    self.step(period)
                elif self.clock() - self._last_command_time >= period:
                    self.repeat_last()
                self.heartbeat_if_due()
                self.poll(0.0)
                next_tick += period
                now = self.clock()
                if next_tick < now:  # late (a stalled machine): skip ticks rather than burst them
                    next_tick = now + period - ((now - next_tick) % period)
                self._stream_stop.wait(max(0.0, next_tick - now))
        except BaseException as exc:  # kept for the main thread; the MABx watchdog covers the silence
            self.stream_error = exc
            self.event("stream_failed", error=repr(exc))

    def stop_stream(self) -> None:
        if self._stream is None:
            return
        self._stream_stop.set()
        self._stream.join(timeout=2.0)
        self._stream = None

    def check_stream(self) -> None:
        """Raise the background stream's failure, if any (call from the main loop)."""
        if self.stream_error is not None:
            raise LinkError(f"command stream failed: {self.stream_error!r}")

    # ------------------------------------------------------------------ signals
    def install_signal_handlers(self) -> Callable[[], None]:
        """E-stop on SIGINT and SIGTERM, then exit (status 130 / 143). Returns a function restoring the
        previous handlers. Must be called from the main thread."""
        def handler(signum: int, _frame: FrameType | None) -> None:
            self.estop(reason=1)
            if self.log is not None and self.log.defer_exit(128 + signum):
                return  # interrupted inside an MCAP record: the log raises the SystemExit once it is written
            raise SystemExit(128 + signum)

        old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}

        def restore() -> None:
            for s, h in old.items():
                signal.signal(s, h)
        return restore

    def close(self) -> None:
        self.stop_stream()
        self.transport.close()
