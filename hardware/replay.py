"""``atls replay``: send a recorded episode to the MABx with its original timing.

The whole file is validated first (:func:`atls_gym.record.read_episode` plus :func:`check_replayable`);
a bad file is refused before the port is even opened. Then: arm (PROTOCOL.md section 6), and send step
``k`` at the absolute deadline ``start + (t_k - t_0)`` on the monotonic clock - never earlier. When the
process is late past the next step's deadline too, step ``k`` is dropped rather than sent in a burst.
Every command goes through the link's shaper (slew limits, gear dwell) with the recorded time between
sent steps, so :func:`plan` (``--dry-run``) prints exactly what an on-time replay sends.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

from atls_gym.record import Episode, RecordError

from .calibration import Calibration
from .link import CommandShaper, Link, LinkError
from .protocol import Frame, MabxState, encode_frame

__all__ = ["MAX_STEP_GAP_S", "check_replayable", "plan", "replay", "ReplayResult"]

MAX_STEP_GAP_S = 0.2
"""Largest time between recorded steps a replay accepts [s]: the MABx neutralises after 250 ms without
a command, and 50 ms are left for scheduling."""


def check_replayable(ep: Episode, source: str = "episode") -> None:
    """Refuse an episode the link cannot replay faithfully (:class:`~atls_gym.record.RecordError`)."""
    gaps = ep.t[1:] - ep.t[:-1]
    if len(gaps) and float(gaps.max()) > MAX_STEP_GAP_S:
        k = int(gaps.argmax()) + 1
        raise RecordError(f"{source}: step {k} (line {k + 2}) comes {gaps.max():.3f} s after the previous one; "
                          f"a replay needs steps at most {MAX_STEP_GAP_S} s apart (the MABx watchdog is 250 ms)")


def _dt(ep: Episode, k: int, last_sent: int | None) -> float:
    """Shaper time step for sending step k: recorded time since the last step sent."""
    return 1.0 / ep.control_rate_hz if last_sent is None else float(ep.t[k] - ep.t[last_sent])


def plan(ep: Episode, cal: Calibration) -> Iterator[dict[str, Any]]:
    """What an on-time replay sends, one dict per step (the ``--dry-run`` output).

    Keys: ``step``, ``t`` [s], the target ``rpm_target``/``azimuth_target`` [RPM, rad], the shaped
    COMMAND fields (wire units) and ``frame_hex`` (with seq = step and t_ms = t * 1000; the live link uses
    its own counters, so only those bytes and the CRC differ).
    """
    shaper = CommandShaper.from_calibration(cal)
    last: int | None = None
    for k in range(len(ep)):
        shaped = shaper.step(float(ep.rpm[k]), float(ep.azimuth[k]), _dt(ep, k, last))
        last = k
        msg = cal.to_axes(shaped.rpm, shaped.azimuth).to_message()
        frame = Frame(seq=k & 0xFFFF, t_ms=int(round(ep.t[k] * 1000)) & 0xFFFFFFFF, message=msg)
        yield {"step": k, "t": float(ep.t[k]), "rpm_target": float(ep.rpm[k]),
               "azimuth_target": float(ep.azimuth[k]), "rpm": msg.rpm, "azimuth_e4": msg.azimuth_e4,
               "gear": msg.gear, "throttle_mv": msg.throttle_mv, "steer_mv": msg.steer_mv,
               "frame_hex": encode_frame(frame).hex()}


@dataclass
class ReplayResult:
    """What happened: steps sent (their link seqs), steps dropped for lateness, worst lateness [s]."""

    sent: list[int] = field(default_factory=list)
    seqs: list[int] = field(default_factory=list)
    dropped: list[int] = field(default_factory=list)
    max_late_s: float = 0.0

    def summary(self) -> dict[str, Any]:
        return {"sent": len(self.sent), "dropped": self.dropped, "max_late_ms": round(1000 * self.max_late_s, 3)}


def replay(ep: Episode, link: Link, *, allow_reset: bool = False,
           on_sent: Callable[[int], None] | None = None) -> ReplayResult:
    """Arm, send every step at its deadline on ``link.clock``, then neutral and disarm.

    :raises LinkError: arming refused, the MABx left ARMED, went silent (no STATUS for
        ``link.timing.peer_timeout_s``) or rejected a COMMAND during the replay (the replay stops; the link
        sends neutral first), or it did not answer the final DISARM.
    """
    link.arm(allow_reset=allow_reset)
    result = ReplayResult()
    clock = link.clock
    start = clock()
    t0 = float(ep.t[0])
    n = len(ep)
    k = 0
    last: int | None = None
    link.event("replay_start", steps=n)
    try:
        while k < n:
            now = clock()
            deadline = start + (float(ep.t[k]) - t0)
            if now < deadline:
                link.heartbeat_if_due()
                wait = min(deadline - now, link.timing.heartbeat_period_s)
                link.poll(timeout=max(0.0, wait))
                _check_armed(link)
                continue
            if k + 1 < n and now >= start + (float(ep.t[k + 1]) - t0):
                result.dropped.append(k)  # late past the next deadline too: skip, never burst
                link.event("replay_drop", step=k, late_s=now - deadline)
                k += 1
                continue
            sent = link.step(_dt(ep, k, last), target=(float(ep.rpm[k]), float(ep.azimuth[k])))
            result.max_late_s = max(result.max_late_s, now - deadline)
            result.sent.append(k)
            result.seqs.append(sent.frame.seq)
            last = k
            if on_sent is not None:
                on_sent(k)
            k += 1
            link.heartbeat_if_due()
            link.poll(0.0)
            _check_armed(link)
    except BaseException:
        link.send_neutral()
        raise
    link.event("replay_end", **result.summary())
    if link.disarm() is None:
        raise LinkError(f"the MABx did not answer the DISARM within {link.timing.arm_timeout_s} s")
    return result


def _check_armed(link: Link) -> None:
    link.raise_if_rejected()
    state = link.mabx_state()
    if state is None:
        raise LinkError(f"no STATUS from the MABx for {link.timing.peer_timeout_s} s during the replay: "
                        f"the MABx is lost")
    if state != MabxState.ARMED:
        raise LinkError(f"the MABx left ARMED during the replay: state {state.name}")

