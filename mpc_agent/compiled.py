"""The planner's NLP functions compiled to C, once per machine, and cached (``MPCConfig.jit``).

fatrop spends most of a re-plan evaluating the NLP's functions (the Lagrangian Hessian alone is ~90k
operations for 80 stages). CasADi evaluates them in its SX virtual machine; compiled to machine code they
make a re-plan ~2x faster (median 2.8 against 6.1 ms, ``benchmarks/mpc_speed.py``). This module writes
them as C with CasADi's code generator, compiles them into a shared library with the machine's C compiler
and loads it back as the solver's functions (``nlpsol(name, "fatrop", "lib.so")``, CasADi's route for
generated NLP code).

The library is cached under a hash of the C source, the CasADi version and the compiler command, so a
machine compiles each distinct NLP (boat parameters, horizon, stage length, integrator, neutral blend)
once (~30 s at -O1), and every later agent, worker process or run finds and loads it in about a second
(regenerating the C code to hash it). Written to a temporary name and renamed into place, so parallel
workers that compile the same NLP at once do not corrupt each other's result.

A damaged cache cannot take the process down. Loading a shared library maps it into the process: a
truncated one dies with SIGBUS inside ``nlpsol``, random bytes raise. So the library's SHA-256 is stored
beside it (``nlp_<key>.so.sha256``, written before the library is renamed into place) and checked before
every load, and each library is first loaded and evaluated in a short-lived child process (once per file
and process, ~0.5 s), where a crash only kills the child. A library that fails either check (or has no
stored hash) is compiled again; if that is impossible (no compiler, a read-only cache) ``jit="auto"``
warns (:class:`CacheWarning`, naming the file) and the planner stays interpreted, ``jit="on"`` raises. An
unwritable cache directory is detected before compiling, not after the ~30 s compile.

CasADi's own ``jit`` option compiles too, but into a temporary file per process with no cache, so every
campaign worker and every test would pay the compile again.

Cache directory: ``$ATLS_GYM_CACHE`` if set, else ``$XDG_CACHE_HOME/atls_gym`` (``~/.cache/atls_gym``),
sub-directory ``mpc``. Compiler: ``$CC`` if set, else ``cc`` or ``gcc`` on the ``PATH``.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Iterator

import casadi as ca

from atls_gym.files import cache_root, file_sha256

__all__ = ["cache_dir", "find_compiler", "compiled_library", "check_library", "CacheWarning"]

FLAGS = ("-O1", "-fPIC", "-shared")
"""-O1 (~29 s here): -O0 compiles in ~13 s but makes a re-plan ~1.5x slower (median 3.9 against 2.6 ms)."""

TRIAL_TIMEOUT = 300.0
"""Seconds the child process may take to load and evaluate a library (it takes ~0.5 s)."""

# Loads and evaluates every function of a library (argv: path, function names); a crash kills only this.
_TRIAL = """
import sys
import casadi as ca
path = sys.argv[1]
for name in sys.argv[2:]:
    f = ca.external(name, path)
    f.call([ca.DM(f.sparsity_in(i), 0.0) for i in range(f.n_in())])
"""

_VERIFIED: set[tuple[str, str]] = set()
"""(path, SHA-256) of the libraries that loaded in a child process, so each is tried once per process."""


class CacheWarning(RuntimeWarning):
    """The compiled-planner cache could not be used; the planner runs interpreted (slower)."""


def cache_dir() -> Path:
    """Where compiled NLP libraries are kept (see the module docstring)."""
    return cache_root() / "mpc"


def find_compiler() -> list[str] | None:
    """The C compiler command: ``$CC`` (may hold arguments), else ``cc`` or ``gcc``; None if none is found."""
    env = os.environ.get("CC")
    if env:
        cmd = shlex.split(env)
        return cmd if cmd and shutil.which(cmd[0]) else None
    for name in ("cc", "gcc"):
        path = shutil.which(name)
        if path:
            return [path]
    return None


def _functions(solver: ca.Function) -> list[ca.Function]:
    # The oracle ("nlp": x, p -> f, g) and every derivative function the solver built from it.
    return [solver.oracle()] + [solver.get_function(name) for name in solver.get_function()]


def _hash_file(library: Path) -> Path:
    return library.with_name(library.name + ".sha256")


@contextlib.contextmanager
def _locked(directory: Path, exclusive: bool) -> Iterator[None]:
    """Hold the cache directory's lock: a library and its hash are published (exclusive) and read (shared)
    as a pair. A cache where no lock file can be opened (read-only) is only read: no lock needed."""
    try:
        fh = open(directory / ".lock", "a" if exclusive else "a+")
    except OSError:
        if exclusive:
            raise
        yield
        return
    with fh:
        fcntl.flock(fh, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        yield


def _trial_load(library: Path, names: list[str]) -> str | None:
    """Load ``library`` and evaluate ``names`` from it in a child process: None if that worked, else why not."""
    try:
        run = subprocess.run([sys.executable, "-c", _TRIAL, str(library), *names], capture_output=True,
                             text=True, timeout=TRIAL_TIMEOUT)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"a test load in a child process did not run ({exc})"
    if run.returncode < 0:
        try:
            name = signal.Signals(-run.returncode).name
        except ValueError:
            name = f"signal {-run.returncode}"
        return f"loading it killed a test process with {name}"
    if run.returncode != 0:
        lines = [line for line in (run.stderr or run.stdout).strip().splitlines() if line.strip()]
        return f"loading it failed in a test process: {lines[-1] if lines else f'exit {run.returncode}'}"
    return None


def check_library(library: Path, names: list[str]) -> str | None:
    """Whether ``library`` may be loaded: None if so, else the reason (a sentence fragment).

    It must match the SHA-256 stored beside it and load and evaluate ``names`` in a child process (done
    once per file and process).
    """
    try:
        with _locked(library.parent, exclusive=False):
            digest = file_sha256(library)
            stored = _hash_file(library).read_text(encoding="ascii").split()
    except FileNotFoundError:
        return "no SHA-256 is stored beside it" if library.exists() else "it does not exist"
    except (OSError, UnicodeDecodeError) as exc:
        return f"it or its stored SHA-256 cannot be read ({exc})"
    if not stored or stored[0] != digest:
        return f"its SHA-256 {digest[:16]}... does not match the stored {(stored or ['nothing'])[0][:16]}..."
    if (str(library), digest) in _VERIFIED:
        return None
    problem = _trial_load(library, names)
    if problem is None:
        _VERIFIED.add((str(library), digest))
    return problem


def _unusable(required: bool, message: str) -> None:
    if required:
        raise RuntimeError(message)
    warnings.warn(f"mpc_agent: {message}; the planner stays interpreted (slower)", CacheWarning, stacklevel=4)


def compiled_library(solver: ca.Function, *, required: bool) -> Path | None:
    """The shared library of ``solver``'s NLP functions: from the cache, else compiled into it.

    A cached library is used only if it passes :func:`check_library`; otherwise it is compiled again.

    :param solver: an ``nlpsol`` built from the symbolic NLP (its functions are the ones compiled).
    :param required: raise instead of returning None when no usable library can be had.
    :returns: path of the library, to pass as ``nlpsol(name, plugin, str(path), opts)``; None when
        ``required`` is False and nothing usable could be compiled (the caller stays interpreted, and a
        :class:`CacheWarning` says why).
    :raises RuntimeError: ``required`` and no C compiler, an unwritable cache, the compiler failed (its
        output included) or the fresh library does not load.
    """
    compiler = find_compiler()
    if compiler is None:
        if required:
            raise RuntimeError("MPCConfig.jit='on' needs a C compiler: none found ($CC, cc, gcc); "
                               "install one or use jit='auto'/'off'")
        return None
    functions = _functions(solver)
    names = [fn.name() for fn in functions]
    with tempfile.TemporaryDirectory(prefix="atls_mpc_") as tmp:
        gen = ca.CodeGenerator("atls_nlp", {"with_header": False})
        for fn in functions:
            gen.add(fn)
        source = Path(gen.generate(tmp + os.sep))
        key = hashlib.sha256(source.read_bytes())
        key.update(f"{ca.__version__} {' '.join(compiler)} {' '.join(FLAGS)}".encode())
        directory = cache_dir()
        library = directory / f"nlp_{key.hexdigest()[:24]}.so"
        if library.exists():
            problem = check_library(library, names)
            if problem is None:
                return library
            warnings.warn(f"mpc_agent: the cached planner library {library} is unusable ({problem}); "
                          f"compiling it again", CacheWarning, stacklevel=3)
        partial = directory / f".{library.name}.{os.getpid()}.tmp"
        try:
            # Claim the output name first: a read-only cache fails here, not after the compile.
            directory.mkdir(parents=True, exist_ok=True)
            os.close(os.open(partial, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644))
        except OSError as exc:
            _unusable(required, f"the planner cache {directory} is not writable ({exc}), so {library.name} "
                                f"cannot be compiled there")
            return None
        sys.stderr.write(f"mpc_agent: compiling the planner's NLP functions with {compiler[0]} (once for this "
                         f"NLP, ~30 s) into {library}\n")
        try:
            # The source by its bare name from its own directory: the library's bytes do not depend on the
            # temporary directory, so workers compiling the same NLP at once produce the same file.
            run = subprocess.run([*compiler, *FLAGS, source.name, "-o", str(partial.resolve())],
                                 capture_output=True, text=True, timeout=1800, cwd=tmp)
            if run.returncode != 0:
                tail = (run.stderr or run.stdout).strip()[-2000:]
                raise RuntimeError(f"compiling the NLP functions failed ({' '.join(compiler)}, exit "
                                   f"{run.returncode}): {tail}")
            problem = _trial_load(partial, names)
            if problem is not None:
                raise RuntimeError(f"the freshly compiled library {library} is unusable ({problem})")
            digest = file_sha256(partial)
            hash_partial = directory / f".{library.name}.sha256.{os.getpid()}.tmp"
            hash_partial.write_text(f"{digest}  {library.name}\n", encoding="ascii")
            with _locked(directory, exclusive=True):
                os.replace(hash_partial, _hash_file(library))
                os.replace(partial, library)
            _VERIFIED.add((str(library), digest))
        except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
            partial.unlink(missing_ok=True)
            (directory / f".{library.name}.sha256.{os.getpid()}.tmp").unlink(missing_ok=True)
            _unusable(required, str(exc))
            return None
    return library
