"""Shared test helpers."""

import os

import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def mabx_sim(tmp_path):
    """A simulated MABx (`atls mabx-sim`) behind a pty: (process, pty path, JSONL event log path)."""
    import subprocess

    from hardware.testing import start_mabx_sim

    log = str(tmp_path / "sim.jsonl")
    proc, pty = start_mabx_sim(log)
    yield proc, pty, log
    proc.terminate()
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
