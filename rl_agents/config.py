"""Hyper-parameter files in rl-zoo3's format, their resolution into SB3 arguments, and the env factory.

Shared by :mod:`rl_agents.train`, :mod:`rl_agents.tune` and :mod:`rl_agents.agent`. A file
``hyperparams/ALGO.yml`` maps the env id ``TrailerLoading-v0`` to the keys rl-zoo3 understands:

* ``n_timesteps``, ``n_envs``, ``policy`` and the algorithm's constructor arguments;
* ``normalize``: ``true`` or a dict (or rl-zoo3's string form ``"dict(norm_obs=True, norm_reward=False)"``)
  of :class:`~stable_baselines3.common.vec_env.VecNormalize` arguments;
* ``policy_kwargs``: a dict or rl-zoo3's string form ``"dict(net_arch=[256, 256])"``;
* ``learning_rate``/``clip_range``: a number or ``"lin_<initial value>"`` (linear decay to 0);
* ``env_wrapper``, ``callback``: a dotted class name or a list of names / ``{name: kwargs}``;
* ``env_kwargs`` (``gym.make`` arguments, e.g. ``scenario``), ``noise_type``/``noise_std``.

The same file drives ``atls train`` and ``python -m rl_zoo3.train --conf-file``. Nothing here imports
torch or SB3 at module level: the ``atls`` command line imports this package to build its parser.
"""

from __future__ import annotations

import ast
import copy
import difflib
import importlib
import inspect
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import gymnasium as gym
import yaml

from atls_gym import ENV_ID

from . import ALGOS

__all__ = ["ALGOS", "HYPERPARAMS_DIR", "algo_class", "check_model_kwargs", "check_env_kwargs",
           "read_hyperparams_file", "load_hyperparams", "parse_overrides", "Resolved", "resolve", "wrapper_specs",
           "build_wrapper", "import_object", "make_single_env", "make_vec_env", "warm_up", "load_yaml"]

HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"

# Keys rl-zoo3 takes out of the hyper-parameters before the rest goes to the algorithm's constructor.
_ZOO_KEYS = ("n_timesteps", "n_envs", "normalize", "env_wrapper", "callback", "env_kwargs", "noise_type",
             "noise_std", "policy_kwargs")
_UNSUPPORTED = ("frame_stack", "vec_env_wrapper", "monitor_kwargs", "replay_buffer_class", "replay_buffer_kwargs")


def algo_class(name: str) -> type:
    """The SB3 algorithm class for ``name`` (``sac``, ``td3``, ``ppo``, ``tqc``; case-insensitive)."""
    key = str(name).lower()
    if key not in ALGOS:
        raise ValueError(f"unknown algorithm {name!r}; choose one of {', '.join(ALGOS)}")
    module, cls = ALGOS[key]
    return getattr(importlib.import_module(module), cls)


class _ZooLoader(yaml.SafeLoader):
    """A safe loader that also reads the ``OrderedDict`` that rl-zoo3 writes into its ``config.yml``."""


def _ordered_dict(loader: yaml.Loader, node: yaml.Node) -> dict:
    (pairs,) = loader.construct_sequence(node, deep=True)
    return {k: v for k, v in pairs}


_ZooLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict)


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file safely (rl-zoo3's ``OrderedDict`` tag included); a missing file is a ValueError."""
    try:
        with open(path, encoding="utf-8") as fh:
            return yaml.load(fh, Loader=_ZooLoader)  # noqa: S506 - a SafeLoader subclass
    except OSError as exc:
        raise ValueError(f"cannot read {path}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"{path} is not valid YAML: {exc}") from None


def read_hyperparams_file(path: str | Path) -> dict[str, Any]:
    """The ``TrailerLoading-v0`` entry of an rl-zoo3 hyper-parameter file (a deep copy)."""
    data = load_yaml(path)
    if not isinstance(data, dict):
        raise ValueError(f"{path} must map env ids to hyper-parameters, got {type(data).__name__}")
    if ENV_ID not in data:
        raise ValueError(f"{path} has no entry for {ENV_ID!r} (keys: {', '.join(map(str, data)) or 'none'})")
    entry = data[ENV_ID]
    if not isinstance(entry, dict):
        raise ValueError(f"{path}: the {ENV_ID!r} entry must be a mapping, got {entry!r}")
    return copy.deepcopy(entry)


def load_hyperparams(algo: str, path: str | Path | None = None) -> dict[str, Any]:
    """Hyper-parameters of ``algo`` from ``path`` or the packaged ``hyperparams/ALGO.yml``."""
    key = str(algo).lower()
    if key not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGOS)}")
    return read_hyperparams_file(path or HYPERPARAMS_DIR / f"{key}.yml")


def _literal(text: str) -> Any:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text  # e.g. "lin_3e-4" or "dict(net_arch=[64])": kept as the string rl-zoo3 would see


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["learning_rate:1e-3", "policy_kwargs:dict(net_arch=[64])"]`` -> a dict (rl-zoo3's ``-params`` syntax).

    Values are Python literals where they parse as one, else strings.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = str(item).partition(":")
        if not sep or not key.strip():
            raise ValueError(f"hyper-parameter override {item!r} must look like key:value")
        out[key.strip()] = _literal(value.strip())
    return out


@dataclass
class Resolved:
    """Hyper-parameters turned into what SB3 takes. ``raw`` is the file's form (what ``config.yml`` keeps)."""

    raw: dict[str, Any]
    model_kwargs: dict[str, Any]
    n_timesteps: int
    n_envs: int
    normalize: bool
    normalize_kwargs: dict[str, Any]
    env_wrapper: list[tuple[str, dict[str, Any]]]
    callbacks: list[tuple[str, dict[str, Any]]]
    env_kwargs: dict[str, Any] = field(default_factory=dict)


def _eval_kwargs(text: str, key: str) -> dict[str, Any]:
    import torch
    from torch import nn

    try:
        # rl-zoo3 evaluates these strings too; only dict() and torch's names are in reach here.
        value = eval(text, {"__builtins__": {}}, {"dict": dict, "nn": nn, "th": torch, "True": True,  # noqa: S307
                                                  "False": False, "None": None})
    except Exception as exc:  # noqa: BLE001 - any error in the user's expression is a bad value
        raise ValueError(f"hyper-parameter {key}={text!r} does not evaluate: {exc}") from None
    if not isinstance(value, dict):
        raise ValueError(f"hyper-parameter {key}={text!r} must evaluate to a dict, got {value!r}")
    return value


def _schedule(value: Any, key: str) -> Any:
    from stable_baselines3.common.utils import LinearSchedule

    if isinstance(value, str):
        kind, _, initial = value.partition("_")
        try:
            start = float(initial)
        except ValueError:
            start = None
        if kind != "lin" or start is None:
            raise ValueError(f"hyper-parameter {key}={value!r}: a schedule must look like 'lin_0.001'")
        return LinearSchedule(start, 0.0, 1.0)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"hyper-parameter {key} must be a number or 'lin_<value>', got {value!r}")
    return float(value)


def wrapper_specs(value: Any, key: str = "env_wrapper") -> list[tuple[str, dict[str, Any]]]:
    """rl-zoo3's wrapper/callback list (a name, or a list of names or ``{name: kwargs}``) as (name, kwargs)."""
    if value is None:
        return []
    items = value if isinstance(value, list) else [value]
    specs: list[tuple[str, dict[str, Any]]] = []
    for item in items:
        if isinstance(item, str):
            specs.append((item, {}))
        elif isinstance(item, dict) and len(item) == 1:
            name, kwargs = next(iter(item.items()))
            if not isinstance(name, str) or not isinstance(kwargs or {}, dict):
                raise ValueError(f"hyper-parameter {key}: bad entry {item!r}; expected {{class name: kwargs}}")
            specs.append((name, dict(kwargs or {})))
        else:
            raise ValueError(f"hyper-parameter {key}: bad entry {item!r}; expected a class name or {{name: kwargs}}")
    return specs


def import_object(name: str, key: str) -> Any:
    """The object a dotted name (``package.module.Class``) names; a ValueError naming ``key`` if it fails."""
    module, _, attr = name.rpartition(".")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ValueError(f"hyper-parameter {key}: cannot import {name!r} ({exc})") from None


def build_wrapper(specs: Sequence[tuple[str, dict[str, Any]]]) -> Callable[[gym.Env], gym.Env] | None:
    """One callable applying the wrappers in order (innermost first, as rl-zoo3 does), or ``None``."""
    if not specs:
        return None
    classes = [(import_object(name, "env_wrapper"), kwargs) for name, kwargs in specs]
    return _WrapperChain(classes)


class _WrapperChain:
    """Picklable (for SubprocVecEnv) chain of wrapper classes with their keyword arguments."""

    def __init__(self, classes: list[tuple[type, dict[str, Any]]]) -> None:
        self.classes = classes

    def __call__(self, env: gym.Env) -> gym.Env:
        for cls, kwargs in self.classes:
            env = cls(env, **kwargs)
        return env


def resolve(hyperparams: dict[str, Any]) -> Resolved:
    """Turn a file's hyper-parameters into SB3 constructor arguments, rl-zoo3's way.

    :raises ValueError: on a missing ``n_timesteps``/``policy``, a key rl-zoo3 has but ``atls train`` does
        not support, or a value that does not parse.
    """
    raw = copy.deepcopy(hyperparams)
    hp = copy.deepcopy(hyperparams)
    for key in ("n_timesteps", "policy"):
        if key not in hp:
            raise ValueError(f"hyper-parameters need {key!r}")
    bad = [k for k in _UNSUPPORTED if k in hp]
    if bad:
        raise ValueError(f"hyper-parameter(s) {', '.join(bad)} are not supported by atls train (rl-zoo3 has them)")
    n_timesteps = int(float(hp["n_timesteps"]))
    n_envs = int(hp.get("n_envs", 1))
    if n_timesteps < 1 or n_envs < 1:
        raise ValueError(f"n_timesteps and n_envs must be >= 1, got {n_timesteps} and {n_envs}")
    normalize = hp.get("normalize", False)
    normalize_kwargs: dict[str, Any] = {}
    if isinstance(normalize, str):
        normalize_kwargs, normalize = _eval_kwargs(normalize, "normalize"), True
    elif isinstance(normalize, dict):
        normalize_kwargs, normalize = dict(normalize), True
    elif not isinstance(normalize, bool):
        raise ValueError(f"hyper-parameter normalize must be a bool, a dict or a dict string, got {normalize!r}")
    if normalize and "gamma" in hp:
        normalize_kwargs["gamma"] = hp["gamma"]  # as rl-zoo3: reward normalisation with the algorithm's discount
    env_kwargs = hp.get("env_kwargs") or {}
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"hyper-parameter env_kwargs must be a mapping, got {env_kwargs!r}")
    model_kwargs = {k: v for k, v in hp.items() if k not in _ZOO_KEYS}
    for key in ("learning_rate", "clip_range", "clip_range_vf"):
        if key in model_kwargs and not (isinstance(model_kwargs[key], (int, float)) and model_kwargs[key] < 0):
            model_kwargs[key] = _schedule(model_kwargs[key], key)
    if isinstance(model_kwargs.get("train_freq"), list):
        model_kwargs["train_freq"] = tuple(model_kwargs["train_freq"])
    policy_kwargs = hp.get("policy_kwargs")
    if isinstance(policy_kwargs, str):
        policy_kwargs = _eval_kwargs(policy_kwargs, "policy_kwargs")
    if policy_kwargs is not None:
        if not isinstance(policy_kwargs, dict):
            raise ValueError(f"hyper-parameter policy_kwargs must be a dict, got {policy_kwargs!r}")
        model_kwargs["policy_kwargs"] = policy_kwargs
    if hp.get("noise_type") is not None:
        model_kwargs["action_noise"] = _action_noise(str(hp["noise_type"]), hp.get("noise_std", 0.1))
    return Resolved(raw=raw, model_kwargs=model_kwargs, n_timesteps=n_timesteps, n_envs=n_envs,
                    normalize=bool(normalize), normalize_kwargs=normalize_kwargs,
                    env_wrapper=wrapper_specs(hp.get("env_wrapper")),
                    callbacks=wrapper_specs(hp.get("callback"), "callback"),
                    env_kwargs=dict(env_kwargs))


# What atls train passes to the algorithm itself: a file may not set these.
_SET_BY_TRAIN = {"env": "the env", "seed": "--seed", "verbose": "--verbose", "device": "cpu",
                 "tensorboard_log": "--tensorboard"}


def _unknown(keys: Any, allowed: Any, what: str, source: str) -> None:
    unknown = sorted(set(keys) - set(allowed))
    if unknown:
        key = unknown[0]
        close = difflib.get_close_matches(key, sorted(allowed), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"{source} {key!r} is not an argument of {what}{hint}")


def _arguments(fn: Any) -> set[str] | None:
    """The keyword arguments ``fn`` takes, or None if it takes any (``**kwargs``)."""
    params = inspect.signature(fn).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return None
    return {k for k, p in params.items() if p.kind is not inspect.Parameter.VAR_POSITIONAL} - {"self"}


def check_model_kwargs(algo: str, model_kwargs: dict[str, Any]) -> None:
    """Refuse, before any work, hyper-parameters that the algorithm's constructor (or its policy's, for
    ``policy_kwargs``) does not take: a mistyped key is a ``ValueError`` naming it and the closest
    argument, instead of SB3's ``TypeError`` after the envs were built. Imports SB3."""
    cls = algo_class(algo)
    for key in model_kwargs:
        if key in _SET_BY_TRAIN:
            raise ValueError(f"hyper-parameter {key!r} is set by atls train ({_SET_BY_TRAIN[key]}), not by the file")
    allowed = _arguments(cls.__init__)
    if allowed is not None:
        _unknown(model_kwargs, allowed - set(_SET_BY_TRAIN), cls.__name__, "hyper-parameter")
    policy = model_kwargs.get("policy")
    policy_cls = getattr(cls, "policy_aliases", {}).get(policy, policy) if isinstance(policy, str) else policy
    if isinstance(policy, str) and policy not in getattr(cls, "policy_aliases", {}):
        raise ValueError(f"hyper-parameter policy {policy!r} is not a policy of {cls.__name__} "
                         f"(choose {', '.join(getattr(cls, 'policy_aliases', {}))})")
    if isinstance(policy_cls, type) and model_kwargs.get("policy_kwargs"):
        allowed = _arguments(policy_cls.__init__)
        if allowed is not None:
            _unknown(model_kwargs["policy_kwargs"], allowed - {"observation_space", "action_space", "lr_schedule"},
                     f"{cls.__name__}'s {policy_cls.__name__}", "policy_kwargs key")


def check_env_kwargs(env_kwargs: dict[str, Any]) -> None:
    """Refuse ``env_kwargs`` that ``gym.make("TrailerLoading-v0", ...)`` would reject: keys that are neither the
    env's arguments nor ``gym.make``'s own (``max_episode_steps``...), an unknown scenario."""
    from atls_gym.envs import TrailerLoadingEnv
    from atls_gym.scenarios import get_scenario

    make_own = {k for k in inspect.signature(gym.make).parameters if k not in ("id", "kwargs")}
    allowed = (_arguments(TrailerLoadingEnv.__init__) or set()) | make_own
    _unknown(env_kwargs, allowed, "TrailerLoading-v0", "env_kwargs key")
    if "scenario" in env_kwargs:
        get_scenario(env_kwargs["scenario"])


def _action_noise(kind: str, std: Any) -> Any:
    import numpy as np
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    sigma = float(std) * np.ones(2)
    if "normal" in kind:
        return NormalActionNoise(np.zeros(2), sigma)
    if "ornstein-uhlenbeck" in kind:
        return OrnsteinUhlenbeckActionNoise(np.zeros(2), sigma)
    raise ValueError(f"unknown noise_type {kind!r}; choose 'normal' or 'ornstein-uhlenbeck'")


def make_single_env(**kwargs: Any) -> gym.Env:
    """``gym.make("TrailerLoading-v0", **kwargs)``.

    Module-level, so a SubprocVecEnv worker unpickles it by importing this module, which imports
    ``atls_gym`` and with it the env's registration.
    """
    return gym.make(ENV_ID, **kwargs)


def warm_up(env_kwargs: dict[str, Any]) -> None:
    """Compile the env's step kernel in this process (one step), so that forked workers inherit it."""
    warm = make_single_env(**env_kwargs)
    warm.reset(seed=0)
    warm.step(warm.action_space.sample() * 0)
    warm.close()


def _default_start_method() -> str | None:
    import multiprocessing as mp

    return "fork" if "fork" in mp.get_all_start_methods() else None


def make_vec_env(n_envs: int, seed: int | None, env_kwargs: dict[str, Any] | None = None,
                 wrapper: Callable[[gym.Env], gym.Env] | None = None, vec_env: str = "auto",
                 monitor_dir: str | None = None, start_method: str | None = "default") -> Any:
    """``n_envs`` Monitor-wrapped ``TrailerLoading-v0`` in an SB3 VecEnv (env ``i`` first seeded ``seed + i``).

    :param vec_env: ``"dummy"``, ``"subproc"``, or ``"auto"`` (subprocesses when ``n_envs > 1``). A script
        using subprocesses must build them under ``if __name__ == "__main__":``.
    :param start_method: of the worker processes; by default ``"fork"`` where the platform has it. The env's
        step kernel is compiled by numba on first use in each process (10-30 s on a busy 2-core machine);
        forked workers inherit the parent's compiled kernel, which is compiled here first, while
        ``forkserver``/``spawn`` workers each compile their own.
    """
    from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    if vec_env not in ("auto", "dummy", "subproc"):
        raise ValueError(f"vec_env must be 'auto', 'dummy' or 'subproc', got {vec_env!r}")
    use_subproc = vec_env == "subproc" or (vec_env == "auto" and n_envs > 1)
    kwargs = dict(env_kwargs or {})
    vec_env_kwargs: dict[str, Any] = {}
    if use_subproc:
        method = _default_start_method() if start_method == "default" else start_method
        if method == "fork":
            warm_up(kwargs)
        if method is not None:
            vec_env_kwargs["start_method"] = method
    return sb3_make_vec_env(make_single_env, n_envs=n_envs, seed=seed, env_kwargs=kwargs,
                            wrapper_class=wrapper, monitor_dir=monitor_dir,
                            vec_env_cls=SubprocVecEnv if use_subproc else DummyVecEnv, vec_env_kwargs=vec_env_kwargs)
