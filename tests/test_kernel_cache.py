"""The simulator kernel's on-disk caches (atls_gym.kernel_cache), numba's and the ahead-of-time module: keyed
on the whole model, found by later processes, and never in the way (an unwritable cache compiles in memory,
a failed build falls back to numba, a damaged file is built again)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Callable

import pytest

import atls_gym
from atls_gym import kernel_cache

PACKAGE = Path(atls_gym.__file__).parent


def _key_of_copy(root: Path) -> tuple[str, str]:
    """kernel_key() (numba's cache) and model_key() (the ahead-of-time kernels') computed by a process that
    imports the atls_gym copied under ``root``."""
    code = ("import atls_gym, atls_gym.kernel_cache as k; assert atls_gym.__file__.startswith(%r); "
            "print(k.kernel_key(), k.model_key())")
    proc = subprocess.run([sys.executable, "-c", code % str(root)], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(root)}, cwd=root)
    assert proc.returncode == 0, proc.stderr
    jit, aot = proc.stdout.split()
    return jit, aot


@pytest.fixture(scope="module")
def package_copy(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("copy")
    shutil.copytree(PACKAGE, root / "atls_gym", ignore=shutil.ignore_patterns("__pycache__"))
    return root


@pytest.mark.parametrize("module, old, new", [
    ("wind.py", "fmin(fmax(0.0, mean_speed + gust_speed)", "fmin(fmax(0.1, mean_speed + gust_speed)"),   # the kernel's
    ("dynamics.py", "w = h / 6.0", "w = h / 6.000001"),                       # rk4_step, through INTEGRATORS
    ("sensors/camera.py", "def normal_cdf(", "def normal_cdf(  "),            # a model function of a model function
    ("layout.py", '("camera", 3),', '("camera", 3), ("spare", 1),'),          # a layout the kernel reads
    ("reward.py", "w.w_gamma * potential(", "0.5 * w.w_gamma * potential("),   # the reward, a module of its own
    ("kernel.py", "reward -= c.w_failure", "reward -= 2.0 * c.w_failure"),    # the kernel itself
])
def test_editing_any_part_of_the_model_changes_the_key(package_copy, module, old, new):
    original = _key_of_copy(package_copy)
    assert original == (kernel_cache.kernel_key(), kernel_cache.model_key())   # the same model: the same caches
    path = package_copy / "atls_gym" / module
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    try:
        edited = _key_of_copy(package_copy)
        assert edited[0] != original[0] and edited[1] != original[1]
    finally:
        path.write_text(text)


def test_every_model_function_compiled_into_the_kernel_is_in_its_key():
    """The key's files hold every model function the kernel's module compiled (backend's numba copies):
    an edit to any of them, however it is reached, names a new cache directory."""
    import inspect

    from atls_gym import backend

    kernel_cache.load_kernel()
    compiled = {fn for kind, fn in backend._VERSIONS if kind == "numba"}
    assert len(compiled) > 40   # (the whole call tree: the kernel takes 25, which call the rest)
    files = kernel_cache.kernel_files(kernel_cache.KERNEL_SOURCE.read_text())
    assert {f"{fn.__module__}.{fn.__name__}" for fn in compiled if inspect.getsourcefile(fn) not in files} == set()


def test_a_model_module_the_kernel_does_not_use_leaves_the_key(package_copy):
    path = package_copy / "atls_gym" / "render.py"
    text = path.read_text()
    path.write_text(text + "\n# an edit\n")
    try:
        assert _key_of_copy(package_copy) == (kernel_cache.kernel_key(), kernel_cache.model_key())
    finally:
        path.write_text(text)


def test_an_unwritable_cache_compiles_in_memory(tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv("ATLS_GYM_CACHE", str(blocker / "cache"))   # below a file: cannot be created
    module = kernel_cache.load_kernel()
    assert module.__name__ == "atls_gym.kernel" and module.CACHE is False
    assert "compile in memory" in capsys.readouterr().err
    # and no ahead-of-time build is tried (numba's message above is the one said)
    assert kernel_cache.aot_kernels(_examples()) is None and capsys.readouterr().err == ""


def test_the_cache_is_keyed_in_its_own_directory_and_holds_the_kernel():
    module = kernel_cache.load_kernel()
    directory = kernel_cache.kernel_cache_dir(kernel_cache.kernel_key())
    assert module.CACHE is True and Path(module.__file__).parent == directory
    assert Path(module.__file__).read_text() == kernel_cache.KERNEL_SOURCE.read_text()
    assert str(directory).startswith(os.environ["ATLS_GYM_CACHE"])   # the session's cache (conftest)


_STEP_BOTH_ENVS = textwrap.dedent("""
    import sys
    import gymnasium as gym, numpy as np, atls_gym
    env = gym.make("TrailerLoading-v0")
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    vec = gym.make_vec("TrailerLoading-v0", num_envs=3, vectorization_mode="vector_entry_point")
    vec.reset(seed=0)
    vec.step(np.zeros((3, 2)))
""")
"""A new process's first steps of a single env and a vector env (3 boats)."""


def _later_process(then: str, **env: str) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-c", _STEP_BOTH_ENVS + textwrap.dedent(then)], capture_output=True,
                          text=True, timeout=300, env={**os.environ, **env})
    assert proc.returncode == 0, proc.stderr
    return proc


def test_a_later_process_steps_without_numba():
    """The session's warm-up built the ahead-of-time kernels (conftest): a new process finds them, steps a
    single env and a vector env without importing numba, and says nothing."""
    proc = _later_process('print("numba" in sys.modules)')
    assert (proc.stdout.strip(), proc.stderr) == ("False", ""), proc.stdout + proc.stderr


def test_the_jit_mode_loads_numbas_cached_kernels_without_compiling():
    """``ATLS_GYM_KERNEL=jit``: numba's kernels, which the warm-up compiled into its cache (conftest)."""
    proc = _later_process("""
        from atls_gym.kernel_cache import load_kernel
        k = load_kernel()
        print(sum(sum(f.stats.cache_hits.values()) for f in (k.step_one_kernel, k.observe_kernel, k.step_kernel)),
              sum(sum(f.stats.cache_misses.values()) for f in (k.step_one_kernel, k.observe_kernel, k.step_kernel)))
    """, ATLS_GYM_KERNEL="jit")
    assert proc.stdout.split() == ["3", "0"] and "compiling" not in proc.stderr, proc.stdout + proc.stderr


def _examples() -> dict[str, tuple]:
    """The kernels' example arguments of a one-boat simulator."""
    import gymnasium as gym

    env = gym.make("TrailerLoading-v0")
    return env.unwrapped._sim._kernel_examples()


def test_the_kernel_mode_is_checked(monkeypatch):
    monkeypatch.setenv("ATLS_GYM_KERNEL", "aot please")
    with pytest.raises(ValueError, match="ATLS_GYM_KERNEL must be one of 'auto', 'jit', got 'aot please'"):
        kernel_cache.aot_kernels(_examples())
    monkeypatch.setenv("ATLS_GYM_KERNEL", "jit")
    assert kernel_cache.aot_kernels(_examples()) is None


def test_the_ahead_of_time_key_holds_the_argument_types():
    """The compiled module does not check its arguments: other types (a settings record with another
    field, a non-contiguous array) must name another module; a vector env's arrays name the same one."""
    import gymnasium as gym
    import numpy as np

    examples = _examples()
    key = kernel_cache.aot_key(examples)
    vec = gym.make_vec("TrailerLoading-v0", num_envs=5, vectorization_mode="vector_entry_point")
    assert kernel_cache.aot_key(vec.unwrapped._sim._kernel_examples()) == key
    boats, cfg, *rest = examples["step_kernel"]
    wider = np.zeros(1, dtype=np.dtype(cfg.dtype.descr + [("spare", np.float64)]))
    assert kernel_cache.aot_key({**examples, "step_kernel": (boats, wider, *rest)}) != key
    strided = np.zeros(6, boats.dtype)[::2]
    assert kernel_cache.aot_key({**examples, "step_kernel": (strided, cfg, *rest)}) != key


def test_a_failed_build_is_said_once_and_numba_is_used(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("ATLS_GYM_CACHE", str(tmp_path))

    def no_compiler(*args):
        raise RuntimeError("no C compiler here")

    monkeypatch.setattr(kernel_cache, "_build_aot", no_compiler)
    examples = _examples()
    assert kernel_cache.aot_kernels(examples) is None
    err = capsys.readouterr().err
    assert "cannot compile the simulator kernels ahead of time (RuntimeError: no C compiler here)" in err
    directory = kernel_cache._aot_paths(kernel_cache.aot_key(examples))[0]
    assert (directory / "FAILED").read_text() == "RuntimeError: no C compiler here\n"
    kernel_cache._AOT.clear()   # a later process: it does not try again, and says nothing
    assert kernel_cache.aot_kernels(examples) is None and capsys.readouterr().err == ""


@pytest.mark.slow
def test_a_damaged_ahead_of_time_module_is_said_and_compiled_again(tmp_path):
    """A module whose bytes no longer match its checksum is never loaded: it is built again, once."""
    examples = _examples()
    directory, _, path = kernel_cache._aot_paths(kernel_cache.aot_key(examples))
    assert kernel_cache.aot_kernels(examples) is not None and path.exists()   # the session's (conftest)
    copy = tmp_path / "kernel" / directory.name
    shutil.copytree(directory, copy)
    damaged = bytearray((copy / path.name).read_bytes())
    damaged[len(damaged) // 2] ^= 0xFF
    (copy / path.name).write_bytes(bytes(damaged))
    code = textwrap.dedent("""
        import sys
        import gymnasium as gym, numpy as np, atls_gym
        env = gym.make("TrailerLoading-v0")
        env.reset(seed=0)
        print(env.step(np.full(2, 0.5, np.float32))[0][0], "numba" in sys.modules)
    """)
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                           env={**os.environ, "ATLS_GYM_CACHE": str(tmp_path)}) for _ in range(2)]
    reference = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert [r.returncode for r in runs] == [0, 0], runs[0].stderr + runs[1].stderr
    assert "are damaged (checksum); compiling them again" in runs[0].stderr
    assert "compiled ahead of time in" in runs[0].stderr
    assert runs[1].stderr == "" and runs[1].stdout == reference.stdout
    assert reference.stdout.split()[1] == "False"


def _tiny_kernel(directory: Path) -> Callable[[], subprocess.CompletedProcess]:
    """A small cached numba function in ``directory``, and a new process that gets its entry point through
    compile_entry_point and prints tiny(2.0) (3.0)."""
    module = directory / "tiny_kernel.py"
    module.write_text("import numba\n\n@numba.njit(cache=True)\ndef tiny(x):\n    return x + 1.0\n")
    code = textwrap.dedent(f"""
        import importlib.util, sys
        from atls_gym.kernel_cache import compile_entry_point
        spec = importlib.util.spec_from_file_location("tiny_kernel", {str(module)!r})
        m = importlib.util.module_from_spec(spec); sys.modules["tiny_kernel"] = m; spec.loader.exec_module(m)
        print(compile_entry_point(m.tiny, (1.0,))(2.0))
    """)
    return lambda: subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)


def test_a_first_compile_is_announced_and_a_second_process_hits(tmp_path):
    """compile_entry_point on a small cached function: stderr names the compile once, then the cache serves."""
    run = _tiny_kernel(tmp_path)
    runs = [run(), run()]
    assert [r.stdout.strip() for r in runs] == ["3.0", "3.0"], runs
    assert "compiling the simulator kernel tiny" in runs[0].stderr and runs[1].stderr == ""


def test_a_damaged_cache_file_is_said_and_compiled_again(tmp_path):
    """A cached kernel whose data file is cut short (numba raises reading it) is compiled again, not fatal."""
    run = _tiny_kernel(tmp_path)
    assert run().returncode == 0
    data = sorted((tmp_path / "__pycache__").glob("tiny_kernel.tiny-*.nbc"))
    assert len(data) == 1
    data[0].write_bytes(data[0].read_bytes()[:40])
    damaged, after = run(), run()
    assert (damaged.returncode, damaged.stdout.strip()) == (0, "3.0"), damaged.stderr
    assert "is damaged (UnpicklingError" in damaged.stderr and "tiny compiled in" in damaged.stderr
    assert (after.stdout.strip(), after.stderr) == ("3.0", "")   # compiled again into the cache, found there
