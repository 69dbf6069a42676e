"""The simulator's compiled kernels, cached on disk once per machine and model version.

numba's own cache (``cache=True``) keys a function on its own source file only: the step kernel calls
model functions from a dozen other modules, and an edit to any of them would run stale code. So the
kernel module (:mod:`atls_gym.kernel`) is copied into a directory named by a hash of

* its own source, and the source of every module it imports from;
* the source of the module of every model function it calls, directly or through others (the whole
  file, so module-level constants count too);
* numba's, llvmlite's, numpy's and Python's versions, and the CPU (name and features),

as the planner's C cache is keyed (:mod:`mpc_agent.compiled`), and the copy is loaded with numba's cache
switched on. numba then caches beside the copy, and its own checks (the file's time stamp, the entry
function's bytecode, the argument types, the CPU) do the rest. An edit anywhere in the model changes
the hash, hence the directory: the next process compiles afresh into a new one (old directories stay
until removed; each is a few MB).

Directory: ``$ATLS_GYM_CACHE/kernel`` if set, else ``$XDG_CACHE_HOME/atls_gym/kernel``
(``~/.cache/atls_gym/kernel``; :func:`atls_gym.files.cache_root`). Where it cannot be written, the
kernel compiles in memory in every process, as before this cache, and says so once on stderr. A damaged
cache file (cut short, overwritten: numba raises when it reads it) is said on stderr too, and the
kernels are compiled again into the same directory; a file damaged into valid-looking machine code is
not detected (numba keeps no checksum of its own). The
first process that compiles a kernel says so on stderr too (~30-60 s on two cores for the single env,
as much again for the vector env's kernels).
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import importlib.util
import inspect
import os
import platform
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any, Callable

from . import backend
from .files import cache_root

__all__ = ["load_kernel", "kernel_key", "kernel_files", "kernel_cache_dir", "compile_entry_point", "KERNEL_SOURCE"]

KERNEL_SOURCE = Path(__file__).with_name("kernel.py")
"""The kernel module's source, the file that is copied into the cache."""

_LOADED: dict[tuple[str, str], ModuleType] = {}


def _kernel_imports(source: str) -> dict[str, list[str]]:
    """``{module: [names]}`` of the ``from atls_gym... import names`` statements of the kernel's source."""
    found: dict[str, list[str]] = {}
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "atls_gym":
            found.setdefault(node.module, []).extend(alias.name for alias in node.names)
    return found


def _model_files(functions: list[Callable[..., Any]]) -> set[str]:
    """The source files of the model functions ``functions`` and of every model function they call."""
    files: set[str] = set()
    seen: set[Callable[..., Any]] = set()
    todo = [fn for fn in functions if backend.is_model_function(fn)]
    while todo:
        fn = todo.pop()
        if fn in seen:
            continue
        seen.add(fn)
        files.add(inspect.getsourcefile(fn) or fn.__code__.co_filename)
        for name in fn.__code__.co_names:
            value = fn.__globals__.get(name)
            if callable(value) and backend.is_model_function(value):
                todo.append(value)
    return files


def kernel_files(source: str) -> set[str]:
    """The source files a kernel ``source`` is compiled from: the modules it imports from, and the module of
    every model function it takes (directly, or in a registry such as ``INTEGRATORS``) or that those call."""
    files: set[str] = set()
    used: list[Callable[..., Any]] = []
    for module_name, names in _kernel_imports(source).items():
        module = importlib.import_module(module_name)
        files.add(inspect.getsourcefile(module) or "")
        for name in names:
            value = getattr(module, name, None)
            members = value.values() if isinstance(value, dict) else value if isinstance(value, (tuple, list)) \
                else [value]
            used += [member for member in members if callable(member)]
    return files | _model_files(used)


def kernel_key(source: str | None = None) -> str:
    """The hex SHA-256 that names the cache directory of the kernel ``source`` (default: :data:`KERNEL_SOURCE`)."""
    import llvmlite
    import llvmlite.binding as ll
    import numba
    import numpy

    source = KERNEL_SOURCE.read_text(encoding="utf-8") if source is None else source
    key = hashlib.sha256(source.encode())
    for path in sorted(kernel_files(source)):
        key.update(Path(path).name.encode())
        key.update(Path(path).read_bytes())
    key.update(f"numba {numba.__version__} llvmlite {llvmlite.__version__} numpy {numpy.__version__} "
               f"python {platform.python_version()} {platform.machine()} {ll.get_host_cpu_name()} "
               f"{ll.get_host_cpu_features().flatten()}".encode())
    return key.hexdigest()


def kernel_cache_dir(key: str) -> Path:
    """The directory of the kernel whose :func:`kernel_key` is ``key``."""
    return cache_root() / "kernel" / key[:24]


def _install(directory: Path, source: str) -> Path:
    """The kernel copy in ``directory``, written there if absent (never rewritten: numba keys its cache
    on the copy's time stamp). Raises OSError where the directory cannot be written."""
    directory.mkdir(parents=True, exist_ok=True)
    target = directory / "atls_kernel.py"
    pycache = directory / "__pycache__"
    pycache.mkdir(exist_ok=True)
    probe = pycache / f".probe-{os.getpid()}"
    probe.write_bytes(b"")   # numba writes here: fail now, not while saving a compiled kernel
    probe.unlink()
    if not target.exists():
        partial = directory / f".atls_kernel.py.{os.getpid()}.tmp"
        partial.write_text(source, encoding="utf-8")
        try:
            os.link(partial, target)   # create-if-absent: a concurrent process may have won
        except FileExistsError:
            pass
        finally:
            partial.unlink()
    if target.read_text(encoding="utf-8") != source:
        raise OSError(f"{target} differs from the kernel it is named for (edited by hand?); remove {directory}")
    return target


def load_kernel() -> ModuleType:
    """The kernel module for this process: the cached copy (compiled code from disk where there is some),
    or, where the cache cannot be written, :mod:`atls_gym.kernel` compiled in memory."""
    root = os.fspath(cache_root())
    source = KERNEL_SOURCE.read_text(encoding="utf-8")
    memo = (root, source)
    if memo in _LOADED:
        return _LOADED[memo]
    key = kernel_key(source)
    directory = kernel_cache_dir(key)
    try:
        target = _install(directory, source)
    except OSError as exc:
        sys.stderr.write(f"atls_gym: cannot use the kernel cache {directory} ({exc}); the simulator's kernels "
                         f"compile in memory, in every process\n")
        module = importlib.import_module("atls_gym.kernel")
    else:
        name = f"atls_kernel_{key[:16]}"
        module = sys.modules.get(name)
        if module is None:
            spec = importlib.util.spec_from_file_location(name, target)
            assert spec is not None and spec.loader is not None
            module = importlib.util.module_from_spec(spec)
            module.CACHE = True   # read by the module itself (atls_gym.kernel.CACHE)
            sys.modules[name] = module
            try:
                spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[name]
                raise
    _LOADED[memo] = module
    return module


def _on_disk(kernel: Any, sig: tuple) -> bool | None:
    """Whether numba's cache holds ``kernel`` compiled for ``sig`` (None: cannot tell, no cache)."""
    cache = getattr(kernel, "_cache", None)
    try:
        key = cache._index_key(sig, kernel.targetctx.codegen())   # numba internals: guarded
        return key in cache._cache_file._load_index()
    except Exception:   # noqa: BLE001 - a numba without these internals: no announcement
        return None


def _forget_cached(module: ModuleType) -> None:
    """Empty numba's cache index of every cached function of the kernel ``module`` (the damaged data files
    are then never read, and are overwritten by the next compile)."""
    for value in vars(module).values():
        cache = getattr(value, "_cache", None)
        if cache is not None and type(cache).__name__ != "NullCache":
            cache.flush()


def compile_entry_point(kernel: Any, args: tuple) -> Callable[..., Any]:
    """The compiled entry point of the numba function ``kernel`` for the types of ``args``: loaded from
    the cache, or compiled now (announced on stderr when it is the first time on this machine).

    Calling it skips numba's per-call type dispatch (``typeof`` of every argument and the overload
    lookup: ~0.9 us of a single boat's step). It does no type checks: it must only ever be called with
    arguments of exactly these types, which the simulator guarantees by binding its own arrays.
    """
    import numba

    sig = tuple(numba.typeof(a) for a in args)
    if tuple(sig) in kernel.overloads:
        return kernel.overloads[tuple(sig)].entry_point
    caching = getattr(kernel, "_cache", None) is not None and type(kernel._cache).__name__ != "NullCache"
    fresh = caching and _on_disk(kernel, sig) is False
    if fresh:
        sys.stderr.write(f"atls_gym: compiling the simulator kernel {kernel.__name__} (once on this machine "
                         f"for this model; ~30-60 s) into {Path(inspect.getfile(kernel.py_func)).parent}\n")
    start = time.perf_counter()
    try:
        entry = kernel.compile(sig)
    except Exception as exc:   # noqa: BLE001 - whatever a damaged file makes numba raise
        if not caching:
            raise
        # A damaged cache (a cut or overwritten file: numba's unpickling raises) must not stop the
        # simulator: forget every kernel the module cached, and compile them again into it.
        directory = Path(inspect.getfile(kernel.py_func)).parent
        sys.stderr.write(f"atls_gym: the kernel cache {directory} is damaged ({type(exc).__name__}: {exc}); "
                         f"compiling the simulator kernels again (~30-60 s each)\n")
        _forget_cached(sys.modules[kernel.py_func.__module__])
        fresh = True
        entry = kernel.compile(sig)
    if fresh:
        sys.stderr.write(f"atls_gym: {kernel.__name__} compiled in {time.perf_counter() - start:.0f} s\n")
    return entry
