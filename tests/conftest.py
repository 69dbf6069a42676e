"""Shared test helpers, and the compiled-planner cache of the test session."""

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session", autouse=True)
def planner_cache(tmp_path_factory: pytest.TempPathFactory):
    """``$ATLS_GYM_CACHE`` for the whole session: a fresh directory (``mpc_agent.compiled.cache_dir``).

    The tests then never read nor fill the user's ``~/.cache/atls_gym``: a first run of the suite and a
    later one both compile the planner once (:func:`compiled_planner`) and cost the same. Set in
    ``os.environ``, so campaign workers, Ray actors and CLI subprocesses see it too.
    """
    root = tmp_path_factory.mktemp("atls_gym_cache")
    patch = pytest.MonkeyPatch()
    patch.setenv("ATLS_GYM_CACHE", str(root))
    patch.delenv("XDG_CACHE_HOME", raising=False)
    yield root
    patch.undo()


@pytest.fixture(scope="session")
def compiled_planner(planner_cache: Path) -> "Path | None":
    """The default planner's NLP compiled once into the session cache: the one warm-up compile (~30 s on
    two quiet cores) that every test running the planner shares. Later ``DockingNLP``/``MPCAgent``
    builds of the same NLP, in this process or a worker, load the library in about a second. None
    without a C compiler (the planner then runs interpreted, as ``jit='auto'`` does)."""
    from atls_gym.params import PREMIER_INTRIGUE
    from mpc_agent.config import MPCConfig
    from mpc_agent.nlp import DockingNLP

    return DockingNLP(PREMIER_INTRIGUE, MPCConfig()).library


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
