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
(regenerating the C code to hash it). Written to
a temporary name and renamed into place, so parallel workers that compile the same NLP at once do not
corrupt each other's result.

CasADi's own ``jit`` option compiles too, but into a temporary file per process with no cache, so every
campaign worker and every test would pay the compile again.

Cache directory: ``$ATLS_GYM_CACHE`` if set, else ``$XDG_CACHE_HOME/atls_gym`` (``~/.cache/atls_gym``),
sub-directory ``mpc``. Compiler: ``$CC`` if set, else ``cc`` or ``gcc`` on the ``PATH``.
"""

from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import casadi as ca

from atls_gym.files import cache_root

__all__ = ["cache_dir", "find_compiler", "compiled_library"]

FLAGS = ("-O1", "-fPIC", "-shared")
"""-O1 (~29 s here): -O0 compiles in ~13 s but makes a re-plan ~1.5x slower (median 3.9 against 2.6 ms)."""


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


def compiled_library(solver: ca.Function, *, required: bool) -> Path | None:
    """The shared library of ``solver``'s NLP functions: from the cache, else compiled into it.

    :param solver: an ``nlpsol`` built from the symbolic NLP (its functions are the ones compiled).
    :param required: raise instead of returning None when no compiler is found or compiling fails.
    :returns: path of the library, to pass as ``nlpsol(name, plugin, str(path), opts)``; None when
        ``required`` is False and nothing could be compiled (the caller stays interpreted).
    :raises RuntimeError: ``required`` and no C compiler, or the compiler failed (its output included).
    """
    compiler = find_compiler()
    if compiler is None:
        if required:
            raise RuntimeError("MPCConfig.jit='on' needs a C compiler: none found ($CC, cc, gcc); "
                               "install one or use jit='auto'/'off'")
        return None
    with tempfile.TemporaryDirectory(prefix="atls_mpc_") as tmp:
        gen = ca.CodeGenerator("atls_nlp", {"with_header": False})
        for fn in _functions(solver):
            gen.add(fn)
        source = Path(gen.generate(tmp + os.sep))
        key = hashlib.sha256(source.read_bytes())
        key.update(f"{ca.__version__} {' '.join(compiler)} {' '.join(FLAGS)}".encode())
        directory = cache_dir()
        library = directory / f"nlp_{key.hexdigest()[:24]}.so"
        if library.exists():
            return library
        partial = directory / f".{library.name}.{os.getpid()}.tmp"
        sys.stderr.write(f"mpc_agent: compiling the planner's NLP functions with {compiler[0]} (once for this "
                         f"NLP, ~30 s) into {library}\n")
        try:
            directory.mkdir(parents=True, exist_ok=True)
            run = subprocess.run([*compiler, *FLAGS, str(source), "-o", str(partial)], capture_output=True,
                                 text=True, timeout=1800)
            if run.returncode != 0:
                tail = (run.stderr or run.stdout).strip()[-2000:]
                raise RuntimeError(f"compiling the NLP functions failed ({' '.join(compiler)}, exit "
                                   f"{run.returncode}): {tail}")
            os.replace(partial, library)
        except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
            partial.unlink(missing_ok=True)
            if required:
                raise RuntimeError(str(exc)) from exc
            sys.stderr.write(f"mpc_agent: {exc}; the planner stays interpreted (slower)\n")
            return None
    return library
