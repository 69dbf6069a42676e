"""``atls replay``: validation before sending, timing, dropping, e-stop on signals, MCAP logging."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import time

import pytest

from atls_gym.params import PREMIER_INTRIGUE as P
from atls_gym.record import EpisodeWriter, read_episode
from hardware.calibration import load_calibration
from hardware.link import Link, LinkError
from hardware.mcap_log import McapLog, read_messages
from hardware.protocol import MabxState, Reason, decode_body
from hardware.replay import plan, replay
from hardware.testing import PtyHarness, atls_command, read_jsonl

CAL = load_calibration()


def write_episode(path, n: int = 30, dt: float = 0.1) -> None:
    """Forward with a weave, then astern (so the gear dwell shows up), ``n`` steps of ``dt`` seconds."""
    with EpisodeWriter(path, boat=P.name, control_rate_hz=1.0 / dt, rpm_max=P.rpm_max,
                       azimuth_max=P.azimuth_max) as w:
        for k in range(n):
            a0 = 0.6 if k < n // 2 else -0.45
            w.step(dt * k, [a0, 0.5 * math.sin(k / 4)], [-30.0 + 0.1 * k, 0.0, 0.0, 1.0, 0.0, 0.0])


@pytest.fixture
def sim(mabx_sim):
    return mabx_sim[1:]


def applied_commands(events: list[dict]) -> list[dict]:
    return [e for e in events if e["event"] == "command" and e["applied"]]


KEYS = ("rpm", "azimuth_e4", "gear", "throttle_mv", "steer_mv")


def test_dry_run_prints_the_plan_and_opens_nothing(tmp_path) -> None:
    ep_path = tmp_path / "ep.jsonl"
    write_episode(ep_path)
    out = subprocess.run(atls_command("replay", "--dry-run", str(ep_path)), capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    rows = [json.loads(s) for s in out.stdout.splitlines()]
    expected = list(plan(read_episode(ep_path), CAL))
    assert rows == expected and len(rows) == 30
    for row in rows:
        msg = decode_body(bytes.fromhex(row["frame_hex"])[1:-1]).message
        assert tuple(getattr(msg, k) for k in KEYS) == tuple(row[k] for k in KEYS)
    gears = [r["gear"] for r in rows]
    assert 1 in gears and -1 in gears and gears.index(-1) > gears.index(0, gears.index(1))


def test_replay_arrives_command_for_command(sim, tmp_path) -> None:
    pty, log = sim
    ep_path = tmp_path / "ep.jsonl"
    write_episode(ep_path)
    mcap = tmp_path / "replay.mcap"
    out = subprocess.run(atls_command("replay", "--port", pty, "--log", str(mcap), str(ep_path), full=True),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.splitlines()[-1])
    assert summary["sent"] == 30 and summary["dropped"] == [], summary
    time.sleep(0.3)
    events = read_jsonl(log)
    got = applied_commands(events)
    expected = list(plan(read_episode(ep_path), CAL))
    # Every recorded step, in order, exactly as planned; then the final neutral before DISARM.
    assert [tuple(e[k] for k in KEYS) for e in got[:-1]] == [tuple(r[k] for k in KEYS) for r in expected]
    assert got[-1]["gear"] == 0
    # The MCAP log has every COMMAND the simulator received, with the same seqs.
    tx = [m for topic, m in read_messages(mcap) if topic == "/link/tx" and m["type"] == "COMMAND"]
    sim_cmds = [e for e in events if e["event"] == "command"]
    assert [m["seq"] for m in tx] == [e["seq"] for e in sim_cmds]
    # Never faster than recorded, by the sender's own clock (t_ms, floored to the ms): step k leaves at or
    # after start + 0.1 k s.
    by_seq = {m["seq"]: m["t_ms"] for m in tx}
    sent_ms = [by_seq[e["seq"]] for e in got[:-1]]
    for k, t_ms in enumerate(sent_ms):
        assert t_ms - sent_ms[0] >= 100 * k - 1, (k, t_ms - sent_ms[0])


def test_bad_file_is_refused_before_anything_is_sent(sim, tmp_path) -> None:
    pty, log = sim
    good = tmp_path / "ep.jsonl"
    write_episode(good, n=10)
    lines = good.read_text().splitlines()
    bad = tmp_path / "bad.jsonl"
    step = json.loads(lines[6])
    step["action"] = [0.3, float("nan")]
    bad.write_text("\n".join(lines[:6] + [json.dumps(step)] + lines[7:]) + "\n")
    gap = tmp_path / "gap.jsonl"
    write_episode(gap, n=5, dt=0.5)
    for path, words in ((bad, ":7: field 'action'"), (gap, "0.500 s after the previous one")):
        out = subprocess.run(atls_command("replay", "--port", pty, str(path)), capture_output=True, text=True,
                             timeout=60)
        assert out.returncode == 2 and words in out.stderr, out.stderr
        assert "Traceback" not in out.stderr
    time.sleep(0.2)
    assert [e["event"] for e in read_jsonl(log)] == ["boot"]   # not one byte reached the MABx


def test_late_steps_are_dropped_not_bursted() -> None:
    """Injected clock: the process stalls for 350 ms after step 5. Steps whose successor is already due
    are dropped; nothing is ever sent before its deadline."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = f"{d}/ep.jsonl"
        write_episode(path, n=20)
        ep = read_episode(path)
    h = PtyHarness(CAL)
    try:
        link = Link(h.transport, CAL, clock=h.clock, sleep=h.clock.sleep)
        sent_at: dict[int, float] = {}

        def on_sent(k: int) -> None:
            sent_at[k] = h.clock()
            if k == 5:
                h.clock.advance(0.35)    # a stall: the next deadlines (6, 7, 8) pass meanwhile

        result = replay(ep, link, on_sent=on_sent)
        start = sent_at[0]
        assert result.dropped == [6, 7]  # 8 is sent late (9 not yet due), 6 and 7 are skipped
        assert result.sent == [k for k in range(20) if k not in (6, 7)]
        for k, t in sent_at.items():
            assert t >= start + 0.1 * k - 1e-9, f"step {k} sent early"
        assert h.core.state == MabxState.DISARMED
        assert len(applied_commands(h.events)) == 18 + 1   # 18 steps and the final neutral
    finally:
        h.close()


def _episode(n: int):
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        write_episode(f"{d}/ep.jsonl", n=n)
        return read_episode(f"{d}/ep.jsonl")


def _mabx_goes_silent(h: PtyHarness, *, estop: bool) -> None:
    """The MABx's line to the laptop breaks (it stops sending STATUS); optionally it e-stops first."""
    if estop:
        h.core._goto(MabxState.ESTOP, Reason.ESTOP_FRAME, h.clock())
    h.core.outbox.clear()
    h.core._queue_status = lambda now: None


def test_replay_stops_when_the_mabx_goes_silent() -> None:
    """No STATUS for the peer timeout (here with the MABx e-stopped and its TX broken): the replay stops
    with a LinkError and commands neutral, instead of running to the end."""
    ep = _episode(50)
    h = PtyHarness(CAL)
    try:
        link = Link(h.transport, CAL, clock=h.clock, sleep=h.clock.sleep)

        def on_sent(k: int) -> None:
            if k == 5:
                _mabx_goes_silent(h, estop=True)

        with pytest.raises(LinkError, match="no STATUS"):
            replay(ep, link, on_sent=on_sent)
        sent = [e for e in h.events if e["event"] == "command"]
        assert len(sent) < 30                          # stopped at the peer timeout, not at step 50
        assert sent[-1]["gear"] == 0 and sent[-1]["throttle_mv"] == CAL.throttle.neutral_mv
        assert link.mabx_state() is None
    finally:
        h.close()


def test_replay_fails_if_the_mabx_does_not_answer_the_disarm() -> None:
    ep = _episode(10)
    h = PtyHarness(CAL)
    try:
        link = Link(h.transport, CAL, clock=h.clock, sleep=h.clock.sleep)

        def on_sent(k: int) -> None:
            if k == len(ep) - 1:
                _mabx_goes_silent(h, estop=False)

        with pytest.raises(LinkError, match="DISARM"):
            replay(ep, link, on_sent=on_sent)
        assert h.core.state == MabxState.DISARMED      # it did disarm; the laptop just cannot know
    finally:
        h.close()


def test_replay_stops_at_the_first_command_the_mabx_rejects() -> None:
    """A MABx whose calibration copy differs (rpm_at_max 2300 instead of 2100) refuses the first command
    above idle: the replay stops with a LinkError naming the reason, and commands neutral."""
    import tomllib

    from hardware.calibration import DEFAULT_CALIBRATION_PATH, Calibration

    with open(DEFAULT_CALIBRATION_PATH, "rb") as fh:
        data = tomllib.load(fh)
    data["throttle"]["rpm_at_max"] = 2300
    ep = _episode(30)
    h = PtyHarness(Calibration.from_dict(data))
    try:
        link = Link(h.transport, CAL, clock=h.clock, sleep=h.clock.sleep)
        with pytest.raises(LinkError, match="rejected COMMAND seq .*COMMAND_REJECTED_MISMATCH"):
            replay(ep, link)
        rejected = [e for e in h.events if e["event"] == "rejected"]
        assert len(rejected) == 1
        after = [e for e in h.events if e["event"] == "command" and e["seq"] > rejected[0]["seq"]]
        assert len(after) == 1 and after[0]["gear"] == 0            # the neutral on the way out, nothing else
    finally:
        h.close()


def test_read_messages_reads_a_log_cut_anywhere(tmp_path) -> None:
    """A log cut at any byte (a kill mid-write, power loss, a full disk) is read up to its last complete
    record, never raising."""
    path = tmp_path / "full.mcap"
    log = McapLog(path)
    for i in range(8):
        log.event("tick", i=i)
    data = path.read_bytes()               # flushed after each message; never closed (a killed writer)
    cut = tmp_path / "cut.mcap"
    counts = []
    for n in range(8, len(data) + 1):
        cut.write_bytes(data[:n])
        counts.append(len(list(read_messages(cut))))
    assert counts == sorted(counts) and counts[-1] == 8 and counts[0] == 0
    log.close()


def _interrupted_replay(sim, tmp_path, applied: int, stop) -> tuple[subprocess.Popen, str, object]:
    """Replay a long episode to the simulated MABx, wait for ``applied`` commands, then ``stop(proc)``;
    returns (the exited process, the MABx log, the replay's MCAP path)."""
    pty, log = sim
    ep_path = tmp_path / "long.jsonl"
    write_episode(ep_path, n=600)
    mcap = tmp_path / "replay.mcap"
    proc = subprocess.Popen(atls_command("replay", "--port", pty, "--log", str(mcap), str(ep_path)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_applied(log, applied)
        stop(proc)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc, log, mcap


def _wait_applied(log: str, n: int, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if len(applied_commands(read_jsonl(log))) >= n:
            return
        time.sleep(0.05)
    raise AssertionError(f"fewer than {n} applied commands within {timeout} s")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_sends_estop_and_neutral_before_exit(sim, tmp_path, sig) -> None:
    proc, log, mcap = _interrupted_replay(sim, tmp_path, 5, lambda p: p.send_signal(sig))
    assert proc.returncode == 128 + sig
    time.sleep(0.2)
    events = read_jsonl(log)
    names = [e["event"] for e in events]
    i = names.index("estop")
    after = [e for e in events[i + 1:] if e["event"] == "command"]
    assert after and after[0]["gear"] == 0 and after[0]["throttle_mv"] == CAL.throttle.neutral_mv
    assert events[-1]["event"] != "command" or events[-1]["gear"] == 0
    logged = list(read_messages(mcap))
    assert any(t == "/link/tx" and m["type"] == "ESTOP" for t, m in logged)
    assert any(t == "/link/event" and m["event"] == "estop" for t, m in logged)


def test_killed_replay_leaves_a_readable_mcap_missing_at_most_the_last_frame(sim, tmp_path) -> None:
    _, log, mcap = _interrupted_replay(sim, tmp_path, 8, lambda p: p.kill())
    time.sleep(0.1)
    received = [e["seq"] for e in read_jsonl(log) if e["event"] in ("command", "heartbeat")]
    logged = [m["seq"] for t, m in read_messages(mcap) if t == "/link/tx"]
    assert len(received) >= 8
    missing = sorted(set(received) - set(logged))
    assert missing in ([], [received[-1]]), missing
