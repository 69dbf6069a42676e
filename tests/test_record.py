"""Recorded episodes (``atls_gym.record``): writer, reader, and validation that names line and field."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from atls_gym.params import PREMIER_INTRIGUE as P
from atls_gym.record import EpisodeWriter, RecordError, read_episode


def write_episode(path, n: int = 5, **meta) -> None:
    with EpisodeWriter(path, boat=P.name, control_rate_hz=10.0, rpm_max=P.rpm_max, azimuth_max=P.azimuth_max,
                       meta=meta) as w:
        for k in range(n):
            w.step(0.1 * k, [0.5, -0.25], [-30.0 + k, 0.5, 0.01, 1.0, 0.0, 0.0])
        w.set_outcome({"is_success": True})


def test_round_trip(tmp_path) -> None:
    path = tmp_path / "ep.jsonl"
    write_episode(path, n=7, seed=3)
    ep = read_episode(path)
    assert len(ep) == 7 and ep.boat == P.name and ep.control_rate_hz == 10.0 and ep.meta == {"seed": 3}
    np.testing.assert_allclose(ep.t, 0.1 * np.arange(7))
    np.testing.assert_allclose(ep.rpm, 0.5 * P.rpm_max)
    np.testing.assert_allclose(ep.azimuth, -0.25 * P.azimuth_max)
    assert ep.state_estimate.shape == (7, 6) and ep.outcome == {"is_success": True}


def test_writer_clips_like_the_env_and_rejects_non_finite(tmp_path) -> None:
    path = tmp_path / "ep.jsonl"
    with EpisodeWriter(path, boat="b", control_rate_hz=10.0, rpm_max=2000.0, azimuth_max=0.6) as w:
        w.step(0.0, [1.5, -2.0], [0, 0, 0, 0, 0, 0])
        with pytest.raises(RecordError, match="'action'"):
            w.step(0.1, [math.nan, 0.0], [0, 0, 0, 0, 0, 0])
        with pytest.raises(RecordError, match="'state_estimate'"):
            w.step(0.1, [0.0, 0.0], [0, 0, 0, 0, 0])
        with pytest.raises(RecordError, match="increase"):
            w.step(0.0, [0.0, 0.0], [0, 0, 0, 0, 0, 0])
        w.step(0.1, [0.0, 0.0], [0, 0, 0, 0, 0, 0])
    ep = read_episode(path)
    assert ep.action[0].tolist() == [1.0, -1.0] and ep.rpm[0] == 2000.0 and len(ep) == 2


def test_an_exception_leaves_no_file(tmp_path) -> None:
    path = tmp_path / "ep.jsonl"
    with pytest.raises(RuntimeError):
        with EpisodeWriter(path, boat="b", control_rate_hz=10.0, rpm_max=2000.0, azimuth_max=0.6) as w:
            w.step(0.0, [0.1, 0.0], [0, 0, 0, 0, 0, 0])
            raise RuntimeError("agent crashed")
    assert os.listdir(tmp_path) == []


def _lines(tmp_path) -> list[dict]:
    path = tmp_path / "ok.jsonl"
    write_episode(path)
    return [json.loads(s) for s in path.read_text().splitlines()]


def _write(tmp_path, rows, name="bad.jsonl") -> str:
    path = tmp_path / name
    path.write_text("\n".join(r if isinstance(r, str) else json.dumps(r) for r in rows) + "\n")
    return str(path)


@pytest.mark.parametrize("edit, line, words", [
    (lambda r: r[0].update(format="other"), 1, "'format'"),
    (lambda r: r[0].update(version=2), 1, "'version'"),
    (lambda r: r[0].update(version=True), 1, "'version'"),     # (True == 1 in Python)
    (lambda r: r[0].update(rpm_max=-1), 1, "'rpm_max'"),
    (lambda r: r[0].update(extra=1), 1, "unknown header"),
    (lambda r: r[2].update(t="soon"), 3, "'t'"),
    (lambda r: r[3].update(t=0.05), 4, "increase"),
    (lambda r: r[2].update(action=[0.5]), 3, "'action'"),
    (lambda r: r[2].update(action=[1.5, 0.0], rpm=3000.0), 3, "[-1, 1]"),
    (lambda r: r[2].update(rpm=999.0), 3, "'rpm'"),
    (lambda r: r[2].update(azimuth_rad=0.3), 3, "'azimuth_rad'"),
    (lambda r: r[4].update(state_estimate=[0, 0, 0, 0, 0, None]), 5, "'state_estimate'"),
    (lambda r: r[4].update(colour="red"), 5, "unknown step"),
    (lambda r: r[-1].update(steps=4), 7, "truncated"),
    (lambda r: r[-1].update(steps=True), 7, "'steps'"),
])
def test_validation_names_line_and_field(tmp_path, edit, line, words) -> None:
    rows = _lines(tmp_path)
    edit(rows)
    path = _write(tmp_path, rows)
    with pytest.raises(RecordError) as err:
        read_episode(path)
    assert f"{path}:{line}:" in str(err.value) and words in str(err.value)


def test_nan_truncation_and_garbage_are_refused(tmp_path) -> None:
    rows = _lines(tmp_path)
    text = [json.dumps(r) for r in rows]
    nan_line = text[2].replace("-29.0", "NaN", 1)
    assert "NaN" in nan_line
    with pytest.raises(RecordError, match=":3: field 'state_estimate'"):
        read_episode(_write(tmp_path, text[:2] + [nan_line] + text[3:]))
    with pytest.raises(RecordError, match="missing footer"):
        read_episode(_write(tmp_path, text[:-1]))
    with pytest.raises(RecordError, match=":4: not valid JSON"):
        read_episode(_write(tmp_path, text[:3] + ['{"t": 0.3, "act'] + text[4:]))
    with pytest.raises(RecordError, match="empty file"):
        read_episode(_write_empty(tmp_path))
    with pytest.raises(RecordError, match="cannot read"):
        read_episode(tmp_path / "missing.jsonl")


def _write_empty(tmp_path) -> str:
    path = tmp_path / "empty.jsonl"
    path.write_text("")
    return str(path)
