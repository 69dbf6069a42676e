"""Compiled NLP functions (mpc_agent.compiled, MPCConfig.jit): the same solutions as the interpreted
ones, compiled once per NLP and cached, and a clear outcome without a working compiler."""

import numpy as np
import pytest

from atls_gym.files import file_sha256
from atls_gym.params import PREMIER_INTRIGUE as P
from mpc_agent import compiled
from mpc_agent.config import MPCConfig
from mpc_agent.nlp import DockingNLP, PlanInput

SHORT = MPCConfig(horizon=1.0)  # 10 stages: compiles in seconds

needs_compiler = pytest.mark.skipif(compiled.find_compiler() is None, reason="no C compiler on this machine")


def plan_input(x0, wind=(5.0, 1.0)):
    return PlanInput(x0=np.asarray(x0, float), reference=np.array([-40.0, 2.0, 0.1, 2.0, 0.0, 0.0]),
                     q=np.array([0.05, 0.05, 2.0, 0.5, 0.0, 1.0]), r=np.array([SHORT.r_rpm, SHORT.r_azimuth]),
                     lambda_s=0.0, psi_d=0.0, wind=wind, rpm_limit=2000.0, rpm_min=570.0)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ATLS_GYM_CACHE", str(tmp_path))
    return tmp_path / "mpc"


@needs_compiler
def test_compiled_solves_exactly_like_interpreted_and_is_cached(cache, monkeypatch):
    fast = DockingNLP(P, SHORT)
    slow = DockingNLP(P, SHORT.replace(jit="off"))
    assert fast.library is not None and fast.library.parent == cache and fast.library.exists()
    assert slow.library is None
    x = np.array([-60.0, 3.0, 0.3, 1.5, 0.1, 0.0])
    for k in range(4):  # a cold start, then warm-started re-plans
        a, sa = fast.solve(plan_input(x), warm=k > 0)
        b, sb = slow.solve(plan_input(x), warm=k > 0)
        assert sa.success and sb.success
        assert sa.iterations == sb.iterations
        np.testing.assert_allclose(a.controls, b.controls, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-9)
        x = a.states[1]
    # A second agent with the same NLP loads the cached library without compiling.
    def no_compile(*args, **kwargs):
        raise AssertionError("compiled again despite the cache")
    monkeypatch.setattr(compiled.subprocess, "run", no_compile)
    again = DockingNLP(P, SHORT.replace(bail=False))  # a non-NLP field: the same functions
    assert again.library == fast.library
    name = fast.library.name
    # No temporary files left: the library, its SHA-256 and the cache's lock file.
    assert sorted(p.name for p in cache.iterdir()) == sorted([".lock", name, name + ".sha256"])


@needs_compiler
def test_a_different_nlp_gets_its_own_library(cache):
    a = DockingNLP(P, SHORT)
    b = DockingNLP(P, MPCConfig(horizon=2.0, dt=0.2))  # also 10 stages, another discretisation
    assert a.library is not None and b.library is not None and a.library != b.library


def test_without_a_compiler_auto_stays_interpreted_and_on_raises(cache, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert compiled.find_compiler() is None
    nlp = DockingNLP(P, SHORT)
    assert nlp.library is None
    plan, st = nlp.solve(plan_input([-60.0, 3.0, 0.3, 1.5, 0.1, 0.0]), warm=False)
    assert st.success
    with pytest.raises(RuntimeError, match="needs a C compiler"):
        DockingNLP(P, SHORT.replace(jit="on"))


def test_a_failing_compiler_leaves_nothing_behind(cache, monkeypatch, capsys, tmp_path):
    broken = tmp_path / "broken-cc"
    broken.write_text("#!/bin/sh\necho 'fatal: no space left' >&2\ntouch \"$(eval echo \\${$#})\"\nexit 3\n")
    broken.chmod(0o755)
    monkeypatch.setenv("CC", str(broken))
    with pytest.warns(compiled.CacheWarning, match="stays interpreted"):
        nlp = DockingNLP(P, SHORT)
    assert nlp.library is None
    assert not cache.exists() or [p.name for p in cache.iterdir()] == []  # the partial output was removed
    with pytest.raises(RuntimeError, match="exit 3.*no space left"):
        DockingNLP(P, SHORT.replace(jit="on"))


def test_jit_mode_is_validated():
    with pytest.raises(ValueError, match="jit must be one of .*True"):
        MPCConfig(jit=True)


# ---------------------------------------------------------------------------------------------- integrity
# A damaged cache (issue 20): the planner is built in a child process, so that a library that crashes the
# load (SIGBUS) fails the test instead of killing the test run.
_BUILD = """
import warnings
from atls_gym.params import PREMIER_INTRIGUE as P
from mpc_agent.config import MPCConfig
from mpc_agent.nlp import DockingNLP
warnings.simplefilter("always")
nlp = DockingNLP(P, MPCConfig(horizon=1.0, jit="{jit}"))
print("LIBRARY", nlp.library)
"""


def build_in_child(cache, jit="auto"):
    import os
    import subprocess
    import sys

    env = {**os.environ, "ATLS_GYM_CACHE": str(cache.parent)}
    return subprocess.run([sys.executable, "-c", _BUILD.format(jit=jit)], capture_output=True, text=True,
                          env=env, timeout=600)


def damage(library, how):
    if how == "truncated":
        data = library.read_bytes()
        library.write_bytes(data[: len(data) // 3])
    elif how == "empty":
        library.write_bytes(b"")
    else:
        library.write_bytes(np.random.default_rng(0).bytes(library.stat().st_size))


@pytest.fixture(scope="module")
def good_library(tmp_path_factory):
    """A compiled SHORT library and its hash, built once: (library bytes, hash text, file name)."""
    import os

    root = tmp_path_factory.mktemp("cache")
    old = os.environ.get("ATLS_GYM_CACHE")
    os.environ["ATLS_GYM_CACHE"] = str(root)
    try:
        library = DockingNLP(P, SHORT).library
    finally:
        if old is None:
            del os.environ["ATLS_GYM_CACHE"]
        else:
            os.environ["ATLS_GYM_CACHE"] = old
    assert library is not None
    return library.read_bytes(), (library.parent / (library.name + ".sha256")).read_text(), library.name


def install(cache, good_library):
    data, digest, name = good_library
    cache.mkdir(parents=True, exist_ok=True)
    (cache / name).write_bytes(data)
    (cache / (name + ".sha256")).write_text(digest)
    return cache / name


@needs_compiler
@pytest.mark.parametrize("how", ["truncated", "empty", "random"])
def test_a_damaged_cached_library_is_compiled_again_not_loaded(cache, good_library, how):
    library = install(cache, good_library)
    damage(library, how)
    run = build_in_child(cache)
    assert run.returncode == 0, run.stderr[-3000:]
    assert f"{library} is unusable (its SHA-256" in run.stderr and "compiling it again" in run.stderr
    assert f"LIBRARY {library}" in run.stdout
    assert library.read_bytes() == good_library[0]  # compiled again, identical, and its hash kept


@needs_compiler
def test_a_library_that_crashes_its_load_never_crashes_the_planner(cache, good_library):
    # Its stored hash matches (as after a bad compile): only the load in a child process can tell.
    library = install(cache, good_library)
    damage(library, "truncated")
    (cache / (library.name + ".sha256")).write_text(file_sha256(library) + "\n")
    assert compiled._trial_load(library, ["nlp"]) is not None
    run = build_in_child(cache)
    assert run.returncode == 0, run.stderr[-3000:]
    assert f"{library} is unusable (loading it" in run.stderr
    assert library.read_bytes() == good_library[0]


def test_a_library_without_its_stored_hash_is_not_trusted(cache, good_library):
    library = install(cache, good_library)
    (cache / (library.name + ".sha256")).unlink()
    assert compiled.check_library(library, ["nlp"]) == "no SHA-256 is stored beside it"
    (cache / (library.name + ".sha256")).write_text(good_library[1])
    assert compiled.check_library(library, ["nlp", "nlp_hess_l"]) is None


@pytest.fixture
def read_only():
    """Makes a directory read-only for this process, even as root (chattr +i); skips where impossible."""
    import subprocess

    locked = []

    def make(path):
        path.chmod(0o555)
        probe = path / ".probe"
        try:
            probe.touch()
        except OSError:
            return
        probe.unlink()
        if subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode != 0:
            pytest.skip("cannot make a directory read-only here (root without chattr)")
        locked.append(path)

    yield make
    for path in locked:
        subprocess.run(["chattr", "-i", str(path)], check=True)
        path.chmod(0o755)


@needs_compiler
def test_a_damaged_library_in_a_read_only_cache_leaves_auto_interpreted_and_on_raises(
        cache, good_library, read_only, monkeypatch):
    library = install(cache, good_library)
    damage(library, "random")
    read_only(cache)
    compiles = []
    real_run = compiled.subprocess.run

    def run(args, **kwargs):
        if "-shared" in args:
            compiles.append(args)
        return real_run(args, **kwargs)

    monkeypatch.setattr(compiled.subprocess, "run", run)
    with pytest.warns(compiled.CacheWarning) as caught:
        nlp = DockingNLP(P, SHORT)
    messages = [str(w.message) for w in caught]
    assert any(f"{library} is unusable (its SHA-256" in m for m in messages)
    assert any(f"the planner cache {cache} is not writable" in m and "stays interpreted" in m for m in messages)
    assert nlp.library is None
    plan, st = nlp.solve(plan_input([-60.0, 3.0, 0.3, 1.5, 0.1, 0.0]), warm=False)
    assert st.success
    assert compiles == []  # detected before compiling
    with pytest.raises(RuntimeError, match="not writable"), pytest.warns(compiled.CacheWarning, match="unusable"):
        DockingNLP(P, SHORT.replace(jit="on"))
    assert compiles == []


def test_each_library_is_tried_in_a_child_process_once_per_process(cache, good_library, monkeypatch):
    library = install(cache, good_library)
    trials = []
    real = compiled._trial_load
    monkeypatch.setattr(compiled, "_trial_load", lambda *a: trials.append(a) or real(*a))
    monkeypatch.setattr(compiled, "_VERIFIED", set())
    assert compiled.check_library(library, ["nlp"]) is None
    assert compiled.check_library(library, ["nlp"]) is None
    assert len(trials) == 1
