"""One source for the model equations, evaluated three ways.

The model functions of ATLS-Gym (propulsion, wind, dynamics, trailer checks, sensor errors) are written
once, as plain Python, against the math names defined here: ``sin``, ``cos``, ``sqrt``, ``atan2``,
``fabs``, ``exp``, ``fmin``, ``fmax`` and ``select(cond, if_true, if_false)``. They are marked with
:func:`model_function`.

* As written they run on **numpy** arrays of any batch shape (and on Python floats).
* :func:`casadi_version` returns a copy whose math names are CasADi's, so the planner builds its NLP from
  the very same equations on ``SX``/``MX`` symbols.
* :func:`numba_version` returns a compiled copy on Python scalars (``math``), which the environments use
  for their step kernel: a scalar compiled step is what makes a single env fast, and a loop over boats is
  what makes the vector env fast.

A copy rebinds every model function it calls, so a whole call tree switches backend together. Model
functions therefore use only arithmetic, these math names, constants and other model functions, and take
parameters as objects with attributes (a :class:`~atls_gym.params.BoatParams` on numpy and CasADi, a numpy
record on numba; see :meth:`~atls_gym.params.BoatParams.as_record`).
"""

from __future__ import annotations

import functools
import math
import types
from typing import Any, Callable

import numpy as np

__all__ = [
    "sin", "cos", "sqrt", "atan2", "fabs", "exp", "tanh", "fmin", "fmax", "select",
    "model_function", "is_model_function", "casadi_version", "numba_version", "scalar_version",
]

sin = np.sin
cos = np.cos
sqrt = np.sqrt
atan2 = np.arctan2
fabs = np.abs
exp = np.exp
tanh = np.tanh
fmin = np.minimum
fmax = np.maximum


def select(cond: Any, if_true: Any, if_false: Any) -> Any:
    """Elementwise ``if_true if cond else if_false`` (``np.where`` on numpy)."""
    return np.where(cond, if_true, if_false)


MATH_NAMES = ("sin", "cos", "sqrt", "atan2", "fabs", "exp", "tanh", "fmin", "fmax", "select")
_MODEL_FUNCTIONS: set[Callable[..., Any]] = set()
_VERSIONS: dict[tuple[str, Callable[..., Any]], Callable[..., Any]] = {}


def model_function(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Mark ``fn`` as a model function: backend-agnostic, rebound by the ``*_version`` helpers."""
    _MODEL_FUNCTIONS.add(fn)
    return fn


def is_model_function(fn: Any) -> bool:
    """Whether ``fn`` is marked with :func:`model_function`."""
    try:
        return fn in _MODEL_FUNCTIONS
    except TypeError:   # unhashable
        return False


@functools.cache
def _casadi_table() -> dict[str, Any]:
    import casadi as ca

    return dict(sin=ca.sin, cos=ca.cos, sqrt=ca.sqrt, atan2=ca.atan2, fabs=ca.fabs, exp=ca.exp,
                tanh=ca.tanh, fmin=ca.fmin, fmax=ca.fmax, select=ca.if_else)


def _select_scalar(cond: Any, if_true: Any, if_false: Any) -> Any:
    return if_true if cond else if_false


_SCALAR_TABLE = dict(sin=math.sin, cos=math.cos, sqrt=math.sqrt, atan2=math.atan2, fabs=math.fabs, exp=math.exp,
                     tanh=math.tanh, fmin=min, fmax=max, select=_select_scalar)


@functools.cache
def _numba_table() -> dict[str, Any]:
    import numba

    return {**_SCALAR_TABLE, "select": numba.njit(_select_scalar)}


def _rebind(fn: Callable[..., Any], backend: str, table: dict[str, Any],
            wrap: Callable[[Callable[..., Any]], Callable[..., Any]]) -> Callable[..., Any]:
    key = (backend, fn)
    if key not in _VERSIONS:
        if fn not in _MODEL_FUNCTIONS:
            raise TypeError(f"{fn!r} is not a model function (decorate it with @model_function)")
        g = dict(fn.__globals__)
        for name in MATH_NAMES:
            if name in g:
                g[name] = table[name]
        for name in fn.__code__.co_names:  # only the model functions this one calls
            value = fn.__globals__.get(name)
            if callable(value) and value in _MODEL_FUNCTIONS and value is not fn:
                g[name] = _rebind(value, backend, table, wrap)
        copy = types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__, fn.__closure__)
        copy.__doc__ = fn.__doc__
        copy.__qualname__ = fn.__qualname__
        g[fn.__name__] = copy  # recursion, if any, stays on the same backend
        _VERSIONS[key] = wrap(copy)
    return _VERSIONS[key]


def casadi_version(fn: Callable[..., Any]) -> Callable[..., Any]:
    """The model function ``fn`` evaluated with CasADi math (for ``SX``/``MX`` symbols)."""
    return _rebind(fn, "casadi", _casadi_table(), lambda f: f)


def scalar_version(fn: Callable[..., Any]) -> Callable[..., Any]:
    """The model function ``fn`` on Python floats with :mod:`math` (the numba version's arithmetic,
    interpreted): for code that evaluates the model one value at a time, e.g. the planner's wind estimate."""
    return _rebind(fn, "scalar", _SCALAR_TABLE, lambda f: f)


def numba_version(fn: Callable[..., Any]) -> Callable[..., Any]:
    """The model function ``fn`` compiled by numba on scalars (``math``), for the step kernels.

    The copy is shared: pass parameters as elements of one record dtype (the env kernels use the merged
    settings record of :class:`~atls_gym.simulator.BoatSimulator`). A second record dtype would be
    matched by numba's experimental record subtyping, with a warning.
    """
    import numba

    return _rebind(fn, "numba", _numba_table(), lambda f: numba.njit(f))
