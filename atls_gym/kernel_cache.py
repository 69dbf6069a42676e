"""The simulator's compiled kernels, cached on disk once per machine and model version, in two forms.

**Compiled ahead of time** (the default, :func:`aot_kernels`). The entry points of :data:`AOT_KERNELS` are
compiled by numba's ahead-of-time compiler (``numba.pycc``) into one extension module, for the argument
types the simulator calls them with, under ``kernel/aot-<key>/``: the key is a hash of the model
(:func:`model_key`: the kernel's source, every file its model functions come from, numpy's and Python's
versions) and of those argument types. A later process imports the module like any other: numba is not
imported at all, which is what brings a new process's first step under a second (numba's import and the
initialisation of its compiler alone take 0.5-0.7 s on quiet cores). The module is the same compiled code as
numba's JIT, for a generic CPU of the architecture (no CPU in the key), and gives the same trajectories to
the last bit. Its SHA-256 is kept beside it and checked before every import: a damaged module is said on
stderr and built again. A build needs a C compiler and setuptools; where it fails, the reason is said on
stderr and recorded (``FAILED``), and numba's kernels below are used.

**numba's cache** (:func:`load_kernel`; ``$ATLS_GYM_KERNEL=jit``, a failed build, and the boats-in-parallel
kernel, which the ahead-of-time compiler cannot build). numba's own cache (``cache=True``) keys a
function on its own source file only: the step kernel calls model functions from a dozen other modules,
and an edit to any of them would run stale code. So the kernel module (:mod:`atls_gym.kernel`) is copied
into a directory named by a hash of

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
(``~/.cache/atls_gym/kernel``; :func:`atls_gym.files.cache_root`). Where it cannot be written, no
module is built and numba's kernels compile in memory in every process, as before this cache, said once
on stderr. A damaged numba cache file (cut short, overwritten: numba raises when it reads it) is said on
stderr too, and the kernels are compiled again into the same directory; a file damaged into
valid-looking machine code is not detected there (numba keeps no checksum of its own). The first process
that compiles says so on stderr too (~20-30 s for the ahead-of-time module on two quiet cores; ~30-60 s
for each of numba's kernels).
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import importlib.machinery
import importlib.util
import inspect
import os
import platform
import shutil
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any, Callable

from . import backend
from .files import cache_root, file_sha256

__all__ = ["load_kernel", "kernel_key", "model_key", "kernel_files", "kernel_cache_dir", "compile_entry_point",
           "aot_kernels", "aot_key", "kernel_mode", "AOT_KERNELS", "KERNEL_MODES", "KERNEL_SOURCE"]

KERNEL_SOURCE = Path(__file__).with_name("kernel.py")
"""The kernel module's source, the file that is copied into the cache."""

_LOADED: dict[tuple[str, str], ModuleType] = {}
_MODEL_KEYS: dict[str, str] = {}   # (per kernel source: the files are read once a process)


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


def model_key(source: str | None = None) -> str:
    """The hex SHA-256 of the model a kernel ``source`` (default: :data:`KERNEL_SOURCE`) is compiled from:
    its source, every file of :func:`kernel_files`, numpy's and Python's versions. It does not import
    numba (the ahead-of-time kernels' key, :func:`aot_kernels`)."""
    import numpy

    source = KERNEL_SOURCE.read_text(encoding="utf-8") if source is None else source
    if source not in _MODEL_KEYS:
        key = hashlib.sha256(source.encode())
        for path in sorted(kernel_files(source)):
            key.update(Path(path).name.encode())
            key.update(Path(path).read_bytes())
        key.update(f"numpy {numpy.__version__} python {platform.python_version()} {platform.machine()}".encode())
        _MODEL_KEYS[source] = key.hexdigest()
    return _MODEL_KEYS[source]


def kernel_key(source: str | None = None) -> str:
    """The hex SHA-256 that names the numba cache directory of the kernel ``source`` (default:
    :data:`KERNEL_SOURCE`): its :func:`model_key`, numba's and llvmlite's versions and the CPU (name and
    features)."""
    import llvmlite
    import llvmlite.binding as ll
    import numba

    key = hashlib.sha256(model_key(source).encode())
    key.update(f"numba {numba.__version__} llvmlite {llvmlite.__version__} {ll.get_host_cpu_name()} "
               f"{ll.get_host_cpu_features().flatten()}".encode())
    return key.hexdigest()


def kernel_cache_dir(key: str) -> Path:
    """The directory of the kernel whose :func:`kernel_key` is ``key``."""
    return cache_root() / "kernel" / key[:24]


def _probe_writable(directory: Path) -> None:
    """Create ``directory`` if absent and write and remove a file in it: raises OSError where it cannot be
    written (now, not while saving a compiled kernel)."""
    directory.mkdir(parents=True, exist_ok=True)
    probe = directory / f".probe-{os.getpid()}"
    probe.write_bytes(b"")
    probe.unlink()


def _install(directory: Path, source: str) -> Path:
    """The kernel copy in ``directory``, written there if absent (never rewritten: numba keys its cache
    on the copy's time stamp). Raises OSError where the directory cannot be written."""
    target = directory / "atls_kernel.py"
    _probe_writable(directory / "__pycache__")   # (numba writes there)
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


# --- The kernels compiled ahead of time -------------------------------------------------------------------

AOT_KERNELS = ("step_one_kernel", "step_kernel", "observe_kernel")
"""The entry points compiled ahead of time into one extension module (:func:`aot_kernels`): the single
env's step, the serial step of N boats and the first observation. ``step_kernel_parallel`` is not:
numba's ahead-of-time compiler cannot compile parallel loops, so from
:data:`~atls_gym.simulator.PARALLEL_MIN_BOATS` boats on the simulator loads numba."""

KERNEL_MODES = ("auto", "jit")
"""``$ATLS_GYM_KERNEL``: ``"auto"`` (default) the ahead-of-time kernels where they can be built, else
numba's; ``"jit"`` numba's always (its cache, :func:`load_kernel`)."""

_AOT: dict[tuple[str, str], ModuleType | None] = {}


def kernel_mode() -> str:
    """``$ATLS_GYM_KERNEL`` (one of :data:`KERNEL_MODES`; default ``"auto"``), checked."""
    mode = os.environ.get("ATLS_GYM_KERNEL") or "auto"
    if mode not in KERNEL_MODES:
        raise ValueError(f"ATLS_GYM_KERNEL must be one of {', '.join(map(repr, KERNEL_MODES))}, got {mode!r}")
    return mode


def _describe(value: Any) -> str:
    """What numba's type of an example argument is made of (``numba.typeof``, without numba): an array's
    dtype (fields, offsets, alignment), dimensions, layout ('C' before 'F', as numba picks), alignment and
    writeability, a scalar's Python type."""
    flags = getattr(value, "flags", None)
    if flags is None:
        return type(value).__name__
    layout = "C" if flags.c_contiguous else "F" if flags.f_contiguous else "A"
    return f"{value.dtype!r} ndim {value.ndim} {layout} aligned {flags.aligned} writeable {flags.writeable}"


def aot_key(examples: dict[str, tuple]) -> str:
    """The hex SHA-256 of the ahead-of-time kernels for arguments like ``examples``: the
    :func:`model_key` and every argument's :func:`_describe`. The compiled module does not check its
    arguments' types, so the key holds them: other types name another module."""
    key = hashlib.sha256(model_key().encode())
    for name in AOT_KERNELS:
        key.update(f"{name}({', '.join(_describe(a) for a in examples[name])})".encode())
    return key.hexdigest()


def aot_kernels(examples: dict[str, tuple]) -> ModuleType | None:
    """The extension module that holds :data:`AOT_KERNELS` compiled ahead of time for arguments of the
    types of ``examples`` (``{name: args}``, every name), or None: numba's kernels are to be used
    (``$ATLS_GYM_KERNEL=jit``, a cache that cannot be written, or a build that failed, said on stderr).

    The module is built once per machine, model and argument types by numba's ahead-of-time compiler
    (``numba.pycc``, generic CPU; needs a C compiler) into ``<cache>/kernel/aot-<key>/``, its SHA-256 beside
    it, and loaded by later processes without importing numba at all: that is what puts a new process's
    first step under a second. It runs the same compiled code as numba's JIT: the same trajectories to
    the last bit (``tests/test_trajectory_fixture.py`` runs both). A module whose checksum fails is said
    on stderr and built again; a failed build is recorded (``FAILED`` in the directory, with the reason), so
    later processes go to numba without trying again until it is removed.
    """
    if kernel_mode() == "jit":
        return None
    key = aot_key(examples)
    memo = (os.fspath(cache_root()), key)
    if memo not in _AOT:
        _AOT[memo] = _load_or_build_aot(key, examples)
    return _AOT[memo]


def _aot_paths(key: str) -> tuple[Path, str, Path]:
    """The directory, the module name and the extension file of the ahead-of-time kernels ``key``."""
    directory = cache_root() / "kernel" / f"aot-{key[:24]}"
    name = f"atls_kernel_aot_{key[:16]}"
    return directory, name, directory / (name + importlib.machinery.EXTENSION_SUFFIXES[0])


def _load_or_build_aot(key: str, examples: dict[str, tuple]) -> ModuleType | None:
    directory, name, path = _aot_paths(key)
    failed = directory / "FAILED"
    if failed.exists():
        return None
    try:
        _probe_writable(directory.parent)
    except OSError:
        return None   # an unwritable cache: numba compiles in memory (load_kernel says so)
    if path.exists():
        try:
            module = _import_checked(name, path, directory)
        except ImportError as exc:   # (its checksum holds: building it again would not help)
            sys.stderr.write(f"atls_gym: cannot load the ahead-of-time kernels {path} ({exc}); numba's cached "
                             f"kernels are used instead (first step ~1.5 s)\n")
            return None
        if module is not None:
            return module
        sys.stderr.write(f"atls_gym: the ahead-of-time kernels in {directory} are damaged (checksum); "
                         f"compiling them again\n")
        shutil.rmtree(directory, ignore_errors=True)
    sys.stderr.write(f"atls_gym: compiling the simulator kernels ahead of time (once on this machine for this "
                     f"model; ~20-60 s) into {directory}\n")
    start = time.perf_counter()
    try:
        _build_aot(directory, name, path.name, examples)
    except Exception as exc:   # noqa: BLE001 - no C compiler, no pycc, a full disk: numba's kernels instead
        reason = f"{type(exc).__name__}: {exc}"
        sys.stderr.write(f"atls_gym: cannot compile the simulator kernels ahead of time ({reason}); numba's "
                         f"cached kernels are used instead (first step ~1.5 s); remove {directory} to try again\n")
        try:
            directory.mkdir(parents=True, exist_ok=True)
            failed.write_text(reason + "\n", encoding="utf-8")
        except OSError:
            pass
        return None
    module = _import_checked(name, path, directory)
    if module is None:
        raise RuntimeError(f"the ahead-of-time kernels just built in {directory} fail their checksum")
    sys.stderr.write(f"atls_gym: simulator kernels compiled ahead of time in {time.perf_counter() - start:.0f} s\n")
    return module


def _import_checked(name: str, path: Path, directory: Path) -> ModuleType | None:
    """The extension module at ``path`` if its SHA-256 is the one recorded beside it, else None."""
    try:
        recorded = (directory / "sha256").read_text(encoding="utf-8").strip()
        if file_sha256(path) != recorded:
            return None
    except OSError:
        return None
    if name in sys.modules:
        return sys.modules[name]
    loader = importlib.machinery.ExtensionFileLoader(name, os.fspath(path))
    spec = importlib.util.spec_from_file_location(name, path, loader=loader)
    assert spec is not None
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    sys.modules[name] = module
    return module


def _build_aot(directory: Path, name: str, filename: str, examples: dict[str, tuple]) -> None:
    """Compile :data:`AOT_KERNELS` for the types of ``examples`` with numba's ahead-of-time compiler into a
    new directory, then rename it to ``directory`` (a concurrent process that got there first wins; its
    module is the same)."""
    import warnings

    import numba
    with warnings.catch_warnings():
        # numba.pycc has been pending deprecation since numba 0.57 (a numba without it: ImportError here,
        # and numba's JIT runs, said once); setuptools' distutils announces its own.
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        from numba.pycc import CC

    # atls_gym.kernel itself, compiled in memory: every function it calls is compiled afresh by this
    # build, none is taken from numba's cache.
    kernel = importlib.import_module("atls_gym.kernel")
    build = directory.parent / f".{directory.name}.{os.getpid()}.tmp"
    shutil.rmtree(build, ignore_errors=True)   # (left by a process that had this pid and was killed while building)
    build.mkdir()
    try:
        cc = CC(name)
        cc.output_dir = os.fspath(build)
        cc.verbose = False
        for function in AOT_KERNELS:
            signature = numba.void(*(numba.typeof(a) for a in examples[function]))
            cc.export(function, signature)(getattr(kernel, function).py_func)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            cc.compile()
        (build / "sha256").write_text(file_sha256(build / filename) + "\n", encoding="utf-8")
        for extra in build.iterdir():   # (only the module and its checksum are kept)
            if extra.name not in (filename, "sha256"):
                shutil.rmtree(extra) if extra.is_dir() else extra.unlink()
        try:
            os.rename(build, directory)
        except OSError:
            if not (directory / filename).exists():
                raise
    finally:
        shutil.rmtree(build, ignore_errors=True)
