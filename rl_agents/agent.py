"""Trained models as agents with SB3's ``predict`` on the raw env: :func:`load_agent` and :class:`RLAgent`.

A model trained through learning-only wrappers is evaluated on the plain 10 Hz env, so :class:`RLAgent`
does what the wrappers did: it normalises observations with the saved VecNormalize statistics and, for a
model trained with :class:`~rl_agents.wrappers.ActionRepeat`, holds each action for ``repeat`` calls.
The curriculum wrapper does nothing at evaluation (difficulty 1 is the env's own scenario).

Model files are pickles (SB3's zip and VecNormalize's pkl): load only files you trust.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from atls_gym import ENV_ID

from .config import ALGOS, algo_class, load_yaml, wrapper_specs
from .numpy_policy import numpy_policy

__all__ = ["RLAgent", "load_agent", "find_model_files"]

_ACTION_REPEAT = "rl_agents.wrappers.ActionRepeat"
_NO_EFFECT_AT_EVALUATION = ("rl_agents.curriculum.CurriculumWrapper",)
_CHECKPOINT = re.compile(r"^(?P<prefix>.+)_(?P<steps>\d+)_steps$")


class RLAgent:
    """An SB3 model behind SB3's ``predict``, on raw ``TrailerLoading-v0`` observations.

    :param model: the SB3 model (or its policy)
    :param vec_normalize: its VecNormalize statistics (used with ``training=False``), or ``None``
    :param action_repeat: control steps each decision is held for (as in training)

    Call :meth:`reset` (or pass ``episode_start``) at every new episode: with ``action_repeat > 1`` the
    agent counts calls, and a new episode must start with a fresh decision.

    Deterministic actions of the usual MLP policies are computed in numpy from the model's weights
    (:func:`~rl_agents.numpy_policy.numpy_policy`: the same actions to float32 rounding, several
    times cheaper per call than SB3's ``predict``). The weights are read once, here: train the model
    before wrapping it. Other policies, and ``deterministic=False``, go through SB3's ``predict``.
    """

    def __init__(self, model: Any, vec_normalize: Any = None, action_repeat: int = 1, name: str = "") -> None:
        if int(action_repeat) < 1:
            raise ValueError(f"action_repeat must be >= 1, got {action_repeat!r}")
        self.model = model
        self.vec_normalize = vec_normalize
        self.action_repeat = int(action_repeat)
        self.name = name
        self.observation_space = model.observation_space
        self.action_space = model.action_space
        self._act = numpy_policy(model)
        self.reset()

    def reset(self) -> None:
        """Forget the held actions: the next call decides afresh for every env."""
        self._held: np.ndarray | None = None
        self._age: np.ndarray | None = None

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """The normalised action for an observation of shape (13,), or actions for a batch (n, 13).

        ``episode_start`` (bool or bool array, one per row) starts those rows afresh; ``state`` is passed
        through (the policies here are not recurrent).
        """
        obs = np.asarray(observation, dtype=np.float32)
        batched = obs.ndim == len(self.observation_space.shape) + 1
        rows = obs if batched else obs[None]
        if rows.shape[1:] != self.observation_space.shape:
            raise ValueError(f"observation must have shape {self.observation_space.shape} or (n, "
                             f"{', '.join(map(str, self.observation_space.shape))}), got {obs.shape}")
        n = rows.shape[0]
        if self._held is None or self._held.shape[0] != n:
            self._held = np.zeros((n,) + self.action_space.shape, dtype=np.float32)
            self._age = np.full(n, self.action_repeat, dtype=np.int64)
        assert self._age is not None
        if episode_start is not None:
            starts = np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,))
            self._age[starts] = self.action_repeat
        due = self._age >= self.action_repeat
        if due.any():
            x = rows[due]
            if self.vec_normalize is not None:
                x = self.vec_normalize.normalize_obs(x)
            if deterministic and self._act is not None:
                actions = self._act(x)
            else:
                actions, _ = self.model.predict(x, deterministic=deterministic)
            self._held[due] = actions
            self._age[due] = 0
        self._age += 1
        out = self._held.copy()
        return (out if batched else out[0]), state

    def __repr__(self) -> str:
        return f"RLAgent({self.name or type(self.model).__name__}, action_repeat={self.action_repeat})"


def _resolve_model(path: Path) -> Path:
    if path.is_dir():
        for name in ("model.zip", f"{ENV_ID}.zip", "best_model.zip"):
            if (path / name).is_file():
                return path / name
        raise ValueError(f"no model in {path} (looked for model.zip, {ENV_ID}.zip, best_model.zip)")
    if path.is_file():
        return path
    if path.suffix != ".zip" and path.with_name(path.name + ".zip").is_file():
        return path.with_name(path.name + ".zip")
    raise ValueError(f"model file {path} does not exist")


def find_model_files(path: str | os.PathLike[str]) -> tuple[Path, Path | None, Path | None]:
    """(model zip, VecNormalize pkl or None, config yml or None) for a model file or run directory.

    Knows the layouts of ``atls train`` (``model.zip``, ``best/``, ``checkpoints/``) and rl-zoo3
    (``TrailerLoading-v0.zip`` with ``TrailerLoading-v0/vecnormalize.pkl`` and ``config.yml``).
    """
    model = _resolve_model(Path(path))
    here = model.parent
    stats = [here / "vecnormalize.pkl", here / ENV_ID / "vecnormalize.pkl"]
    match = _CHECKPOINT.match(model.stem)
    if match:  # SB3's CheckpointCallback: model_1000_steps.zip + model_vecnormalize_1000_steps.pkl
        stats.insert(0, here / f"{match['prefix']}_vecnormalize_{match['steps']}_steps.pkl")
    configs = [here / "config.yml", here / ENV_ID / "config.yml", here.parent / "config.yml"]
    vn = next((p for p in stats if p.is_file()), None)
    cfg = next((p for p in configs if p.is_file()), None)
    return model, vn, cfg


def _training_setup(config: Path | None) -> tuple[int, bool | None]:
    """(action repeat, normalize) from a run's config.yml; (1, None) without one."""
    if config is None:
        return 1, None
    data = load_yaml(config)
    if isinstance(data, dict) and ENV_ID in data:  # atls train's config.yml
        data = data[ENV_ID]
    if not isinstance(data, dict):
        raise ValueError(f"{config}: not a hyper-parameter file")
    specs = wrapper_specs(data.get("env_wrapper"))
    for name, _ in specs:
        if name != _ACTION_REPEAT and name not in _NO_EFFECT_AT_EVALUATION:
            raise ValueError(f"{config}: the model was trained with the wrapper {name}, which load_agent cannot "
                             "reproduce in predict")
    normalize = data.get("normalize", False)
    return action_repeat_of(specs), bool(normalize)


def action_repeat_of(specs: list[tuple[str, dict[str, Any]]]) -> int:
    """Control steps per decision for a run's ``env_wrapper`` specs: the product of its ActionRepeat
    wrappers' ``repeat`` (ActionRepeat's default 4 where a spec gives none)."""
    repeat = 1
    for name, kwargs in specs:
        if name == _ACTION_REPEAT:
            repeat *= int(kwargs.get("repeat", 4))
    return repeat


def load_agent(spec: str, env: Any = None) -> RLAgent:
    """An :class:`RLAgent` from ``"ALGO:PATH"`` (e.g. ``"sac:rl_agents/models/sac_clone_paper"``).

    ``PATH`` is a model zip or a run directory (see :func:`find_model_files`). VecNormalize statistics
    beside the model are loaded with ``training=False`` and ``norm_reward=False``; the action repeat comes
    from the run's ``config.yml``.

    :param env: the env the agent will act in (checked against the model's spaces), or ``None``
    :raises ValueError: unknown algorithm (listing the choices), missing or unreadable model file (named),
        spaces that do not match, statistics the config asks for but that are missing
    """
    algo, sep, path = str(spec).partition(":")
    if not sep or not path:
        raise ValueError(f"agent {spec!r} must look like ALGO:PATH, ALGO one of {', '.join(ALGOS)}")
    algo = algo.strip().lower()
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r} in {spec!r}; choose one of {', '.join(ALGOS)}")
    model_path, vn_path, config = find_model_files(path)
    cls = algo_class(algo)
    try:
        model = cls.load(str(model_path), device="cpu")
    except Exception as exc:  # noqa: BLE001 - a corrupt zip or another algorithm's model fails in many ways
        raise ValueError(f"cannot load {model_path} as a {algo.upper()} model ({type(exc).__name__}: {exc})") from None
    repeat, normalize = _training_setup(config)
    if env is not None:
        for what in ("observation_space", "action_space"):
            mine, theirs = getattr(model, what), getattr(env, what)
            if mine.shape != theirs.shape:
                raise ValueError(f"{model_path}: the model's {what} {mine} does not match the env's {theirs}")
    vec_normalize = None
    if normalize and vn_path is None:
        raise ValueError(f"{config} says the model was trained with VecNormalize, but there is no "
                         f"{model_path.parent / 'vecnormalize.pkl'}")
    if vn_path is not None:
        vec_normalize = _load_vecnormalize(vn_path, model)
    return RLAgent(model, vec_normalize, repeat, name=f"{algo}:{model_path}")


def _load_vecnormalize(path: Path, model: Any) -> Any:
    import pickle

    from stable_baselines3.common.vec_env import VecNormalize

    try:
        with open(path, "rb") as fh:
            vn = pickle.load(fh)  # what VecNormalize.load does before attaching a venv, which predict needs not
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ModuleNotFoundError) as exc:
        raise ValueError(f"cannot read VecNormalize statistics {path}: {exc}") from None
    if not isinstance(vn, VecNormalize):
        raise ValueError(f"{path} holds a {type(vn).__name__}, not VecNormalize statistics")
    if vn.norm_obs and vn.obs_rms.mean.shape != model.observation_space.shape:
        raise ValueError(f"{path}: statistics of shape {vn.obs_rms.mean.shape} for a model observing "
                         f"{model.observation_space.shape}")
    vn.training = False
    vn.norm_reward = False
    return vn
