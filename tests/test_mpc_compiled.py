"""Compiled NLP functions (mpc_agent.compiled, MPCConfig.jit): the same solutions as the interpreted
ones, compiled once per NLP and cached, and a clear outcome without a working compiler."""

import numpy as np
import pytest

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
    assert [p.name for p in cache.iterdir()] == [fast.library.name]  # no temporary files left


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
    nlp = DockingNLP(P, SHORT)
    assert nlp.library is None
    assert "stays interpreted" in capsys.readouterr().err
    assert not cache.exists() or list(cache.iterdir()) == []  # the partial output was removed
    with pytest.raises(RuntimeError, match="exit 3.*no space left"):
        DockingNLP(P, SHORT.replace(jit="on"))


def test_jit_mode_is_validated():
    with pytest.raises(ValueError, match="jit must be one of .*True"):
        MPCConfig(jit=True)
