"""Shared test helpers, and the compile caches of the test session (the simulator's kernels, the planner)."""

import importlib.util
import os
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]


def load_benchmark(name: str) -> ModuleType:
    """``benchmarks/<name>.py`` as a module (the benchmarks are scripts, not a package), for the tests that
    check a benchmark's figures or reuse its scripted policies."""
    spec = importlib.util.spec_from_file_location(f"benchmark_{name}", ROOT / "benchmarks" / f"{name}.py")
    assert spec is not None and spec.loader is not None, name
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session", autouse=True)
def planner_cache(tmp_path_factory: pytest.TempPathFactory):
    """``$ATLS_GYM_CACHE`` for the whole session: a fresh directory (``mpc_agent.compiled.cache_dir``).

    The tests then never read nor fill the user's ``~/.cache/atls_gym``: a first run of the suite and a
    later one both compile the planner once (:func:`compiled_planner`) and cost the same. Set in
    ``os.environ``, so campaign workers, Ray actors and CLI subprocesses see it too.
    ``$ATLS_GYM_TEST_CACHE`` names a directory to use instead, kept between sessions: a later session then
    finds the kernels and the planner compiled (the suite's time from a warm cache).
    """
    kept = os.environ.get("ATLS_GYM_TEST_CACHE")   # (a directory of your own, kept between sessions)
    root = Path(kept) if kept else tmp_path_factory.mktemp("atls_gym_cache")
    patch = pytest.MonkeyPatch()
    patch.setenv("ATLS_GYM_CACHE", str(root))
    patch.delenv("XDG_CACHE_HOME", raising=False)
    yield root
    patch.undo()


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels(planner_cache: Path) -> None:
    """The simulator's kernels (single env, vector env) compiled once into the session cache
    (:mod:`atls_gym.kernel_cache` reads ``$ATLS_GYM_CACHE`` too) before any test, both the ahead-of-time
    module and numba's (``ATLS_GYM_KERNEL=jit``): every later env, in this process, a campaign worker or a
    CLI subprocess, loads them in well under a second, and no test's stderr sees the one-time compile
    messages."""
    import gymnasium as gym

    import atls_gym  # noqa: F401

    patch = pytest.MonkeyPatch()
    for mode in ("auto", "jit"):   # the ahead-of-time kernels (the default), and numba's (ATLS_GYM_KERNEL=jit)
        patch.setenv("ATLS_GYM_KERNEL", mode)
        env = gym.make("TrailerLoading-v0")
        env.reset(seed=0)
        env.step(np.zeros(2, np.float32))
        env.close()
        vec = gym.make_vec("TrailerLoading-v0", num_envs=2, vectorization_mode="vector_entry_point")
        vec.reset(seed=0)
        vec.step(np.zeros((2, 2)))
        vec.close()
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
