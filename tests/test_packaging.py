"""Packaging: metadata, the extras, and the built wheel installed (not editable) into a clean venv.

The clean venv has no site packages but the wheel's own: the packages a requirement set needs (the core's,
or the core's plus one extra's, with their requirements, from the wheel's metadata) are laid out as
symbolic links to this venv's installed copies, one directory per set, and put on the clean venv's path.
This works offline, takes seconds, and only what the wheel declares can be imported: a package an extra
forgets fails its import here, even where the test venv has it for another reason.
"""

from __future__ import annotations

import importlib.metadata as md
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet
from packaging.utils import canonicalize_name
from packaging.version import Version

import atls_gym
from atls_gym.extras import EXTRA_MODULES

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
PACKAGES = ("atls_gym", "mpc_agent", "rl_agents", "hardware")


# ------------------------------------------------------------------------------------------ metadata
def test_requires_python_and_classifiers_agree_with_this_python():
    project = PYPROJECT["project"]
    requires = SpecifierSet(project["requires-python"])
    here = f"{sys.version_info.major}.{sys.version_info.minor}"
    assert Version(here) in requires
    listed = [c.rsplit(" :: ", 1)[1] for c in project["classifiers"]
              if re.fullmatch(r"Programming Language :: Python :: 3\.\d+", c)]
    assert here in listed, f"the suite runs on Python {here}, which the classifiers do not list"
    assert all(Version(v) in requires for v in listed), listed
    assert "Typing :: Typed" in project["classifiers"]


def test_version_and_changelog():
    assert PYPROJECT["project"]["version"] == atls_gym.__version__
    text = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    assert re.search(r"^## Unreleased$", text, re.M)
    assert re.search(rf"^## {re.escape(atls_gym.__version__)} ", text, re.M)
    from atls_gym.envs import TrailerLoadingEnv

    assert "## Version History" in TrailerLoadingEnv.__doc__ and "CHANGELOG.md" in TrailerLoadingEnv.__doc__


def test_every_extra_has_its_modules_listed():
    extras = set(PYPROJECT["project"]["optional-dependencies"]) - {"test"}
    assert extras == set(EXTRA_MODULES)
    # The test venv has every extra (through the test extra, directly or by another extra), so the suite runs them.
    declared = PYPROJECT["project"]["optional-dependencies"]
    included, todo = set(), ["test"]
    while todo:
        for line in declared[todo.pop()]:
            req = Requirement(line)
            if canonicalize_name(req.name) == "atls-gym":
                todo += sorted(set(req.extras) - included)
                included |= set(req.extras)
    assert extras <= included, extras - included


# ------------------------------------------------------------------------------------------ requirement sets
def _wheel_requirements(wheel: Path) -> list[Requirement]:
    with zipfile.ZipFile(wheel) as zf:
        meta = next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA"))
        text = zf.read(meta).decode()
    return [Requirement(line.split(":", 1)[1].strip()) for line in text.splitlines()
            if line.startswith("Requires-Dist:")]


def _wanted(req: Requirement, extras: set[str]) -> bool:
    if req.marker is None:
        return True
    env = default_environment()
    return any(req.marker.evaluate({**env, "extra": e}) for e in extras | {""})


def requirement_closure(wheel: Path, extras: set[str]) -> dict[str, md.Distribution]:
    """The installed distributions the wheel with ``extras`` needs, transitively, by canonical name.
    Each must be installed here at a version its requirement allows."""
    own = canonicalize_name("atls-gym")
    todo = [(r, set(r.extras)) for r in _wheel_requirements(wheel) if _wanted(r, extras)]
    found: dict[str, md.Distribution] = {}
    seen: set[tuple[str, frozenset[str]]] = set()
    while todo:
        req, req_extras = todo.pop()
        name = canonicalize_name(req.name)
        if (name, frozenset(req_extras)) in seen:
            continue
        seen.add((name, frozenset(req_extras)))
        if name == own:   # atls-gym[rl] in another extra: the wheel's own requirements of those extras
            todo += [(r, set(r.extras)) for r in _wheel_requirements(wheel) if _wanted(r, req_extras)
                     and not _wanted(r, set())]
            continue
        dist = md.distribution(req.name)
        assert req.specifier.contains(dist.version, prereleases=True), f"{req} but {dist.version} is installed"
        found[name] = dist
        for line in dist.requires or []:
            sub = Requirement(line)
            if _wanted(sub, req_extras):
                todo.append((sub, set(sub.extras)))
    return found


def site_view(dists: dict[str, md.Distribution], where: Path) -> Path:
    """A directory of links to the installed files (top-level packages, modules, .dist-info) of ``dists``."""
    where.mkdir(parents=True)
    for dist in dists.values():
        base = Path(dist.locate_file(""))
        for top in {Path(f).parts[0] for f in dist.files or []}:
            if top.startswith("..") or top == "__pycache__" or (where / top).exists():
                continue
            if (base / top).exists():
                (where / top).symlink_to(base / top)
    return where


# ------------------------------------------------------------------------------------------ the wheel
def _sources(dst: Path) -> None:
    """The project's files as a release would have them (tracked or new, not ignored), copied to ``dst``."""
    try:
        out = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT, check=True,
                             capture_output=True, timeout=60).stdout
        files = [f for f in out.decode().split("\0") if f and (ROOT / f).is_file()]
    except (OSError, subprocess.CalledProcessError):   # not a git checkout: what the packages hold
        files = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*") if p.is_file()
                 and not {".git", ".venv", "build", "dist", "__pycache__"} & set(p.relative_to(ROOT).parts)]
    for f in files:
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dst / f)


@pytest.fixture(scope="module")
def clean_venv(tmp_path_factory):
    """(the built wheel, the python of a clean venv with it installed, that venv's site-packages)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    _sources(src)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "-w", str(tmp / "dist"), str(src)], check=True, timeout=600)
    (wheel,) = (tmp / "dist").glob("atls_gym-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=300)
    python = venv / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps",
                    "--no-index", str(wheel)], check=True, timeout=600)
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                               check=True, capture_output=True, text=True).stdout.strip())
    core = site_view(requirement_closure(wheel, set()), tmp / "core")
    (site / "_atls_core_dependencies.pth").write_text(f"import site; site.addsitedir({str(core)!r})\n")
    return wheel, python, site


def _run(args: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


SMOKE = """
import importlib.util, os, sys
import gymnasium as gym
import numpy as np
import atls_gym, mpc_agent, rl_agents, hardware
from gymnasium.utils.env_checker import check_env

site = sys.argv[1]
for module in (atls_gym, mpc_agent, rl_agents, hardware):
    assert module.__file__.startswith(site), module.__file__          # the wheel's copy, not the sources
    assert os.path.exists(os.path.join(os.path.dirname(module.__file__), "py.typed")), module
for name in ("pygame", "torch", "stable_baselines3", "yaml", "ray"):
    assert importlib.util.find_spec(name) is None, name                # the core only
env = gym.make("TrailerLoading-v0")
obs, info = env.reset(seed=0)
obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
assert obs.shape == (13,) and np.isfinite(reward) and info.get("failure_reason") is None
assert env.metadata["render_modes"] == ["rgb_array"]
check_env(env.unwrapped)                                                # no pygame: no human mode to fail
frame = gym.make("TrailerLoading-v0", render_mode="rgb_array")
frame.reset(seed=0)
assert frame.render().shape == (480, 640, 3)
data = os.path.dirname(rl_agents.__file__)
assert os.path.exists(os.path.join(data, "hyperparams", "sac.yml"))
assert os.path.exists(os.path.join(data, "models", "sac_clone_paper", "model.zip"))
print("smoke ok")
"""


@pytest.mark.slow
def test_wheel_installs_and_runs_in_a_clean_venv(clean_venv, tmp_path):
    """Cost: ~5 s to build the wheel and the venv, then seconds: the env's kernels are found compiled in the
    session's cache (the same model: the same key, whatever the install)."""
    _, python, site = clean_venv
    proc = _run([str(python), "-c", SMOKE, str(site)], tmp_path)
    assert proc.returncode == 0 and "smoke ok" in proc.stdout, proc.stderr
    atls = str(python.parent / "atls")
    proc = _run([atls, "--help"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    for name in ("demo", "evaluate", "reproduce", "sysid", "train", "tune", "mabx-sim", "replay", "drive"):
        assert name in proc.stdout
    assert "[needs the rl extra]" in proc.stdout
    for cmd, extra in (("train", "rl"), ("tune", "rl")):   # listed, and refused naming the extra
        proc = _run([atls, cmd, "--algo", "sac", "--out", "o"], tmp_path)
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
        assert f'atls {cmd}: error: atls {cmd} needs the {extra} extra: pip install "atls-gym[{extra}]"' in proc.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
@pytest.mark.parametrize("extra", sorted(EXTRA_MODULES))
def test_each_extra_brings_what_its_features_import(clean_venv, tmp_path, extra):
    """The core plus one extra, nothing else: its features' modules import (rl_zoo3.enjoy needs requests,
    which only the zoo extra declares). Cost: 1-10 s per extra (torch's import)."""
    wheel, python, _ = clean_venv
    view = site_view(requirement_closure(wheel, {extra}), tmp_path / "view")
    code = (f"import site; site.addsitedir({str(view)!r})\n"
            f"import importlib\nfor m in {EXTRA_MODULES[extra]!r}: importlib.import_module(m)\nprint('imported')")
    proc = _run([str(python), "-c", code], tmp_path)
    assert proc.returncode == 0 and "imported" in proc.stdout, proc.stderr[-3000:]


def test_the_extras_import_here():
    """The test venv has every extra (``[test]``), so the suite runs all of their code."""
    import importlib

    for modules in EXTRA_MODULES.values():
        for name in modules:
            importlib.import_module(name)


def test_record_video_writes_a_video(tmp_path):
    """Gymnasium's RecordVideo with the video extra (moviepy) and the rgb_array render."""
    import gymnasium as gym
    from gymnasium.wrappers import RecordVideo

    folder = tmp_path / "videos"
    env = RecordVideo(gym.make("TrailerLoading-v0", render_mode="rgb_array"), str(folder), disable_logger=True)
    env.reset(seed=0)
    for _ in range(15):
        env.step(env.action_space.sample())
    env.close()
    (video,) = folder.glob("*.mp4")
    assert video.stat().st_size > 1000


def test_site_view_holds_only_the_closure(tmp_path):
    dists = {canonicalize_name(n): md.distribution(n) for n in ("cobs", "crc")}
    view = site_view(dists, tmp_path / "v")
    names = {p.name for p in view.iterdir()}
    assert "cobs" in names and "crc" in names and not {"numpy", "scipy", "torch"} & names
    assert any(n.endswith(".dist-info") for n in names)
    assert sysconfig.get_path("purelib")   # (the venv these links point into)
