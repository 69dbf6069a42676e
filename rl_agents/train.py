"""Train an SB3 agent on ``TrailerLoading-v0`` from an rl-zoo3 hyper-parameter file: ``atls train``.

Outputs in ``out``: ``model.zip`` and ``vecnormalize.pkl`` (the final model and its observation
statistics), ``config.yml`` (the resolved hyper-parameters under ``TrailerLoading-v0``, reusable as
``--config``, and the run's settings and timing under ``atls_train``), ``best/`` (the best evaluated model
with its statistics), ``checkpoints/``, ``eval/evaluations.npz``, ``monitor/`` (per-episode CSVs) and,
with ``tensorboard=True``, ``tb/``.

Timesteps count agent decisions: with :class:`~rl_agents.wrappers.ActionRepeat` (``repeat`` k) a
timestep is k control steps of 0.1 s. The episode statistics SB3 prints and logs (``rollout/ep_len_mean``,
``eval/mean_ep_length``) count control steps: the Monitor wrapper sits inside the action repeat, on the
10 Hz env, so an episode of 200 s is 2000 long whatever k is (:func:`counting_note` says it at the start
of a run).

Every argument is checked before ``out`` is created or any env is built (:func:`check_train`); a
hyper-parameter that SB3 still refuses when the model is built leaves no ``out`` behind either.
"""

from __future__ import annotations

import json
import os
import platform
import re
import shutil
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml

from atls_gym import ENV_ID

from .config import (Resolved, algo_class, build_wrapper, check_env_kwargs, check_model_kwargs, import_object,
                     load_hyperparams, load_yaml, make_vec_env, resolve)

__all__ = ["BCOptions", "TrainResult", "train", "prepare_hyperparams", "check_train", "counting_note",
           "resolve_vec", "native_curriculum", "shaping_gamma_note", "latest_checkpoint", "VEC_CHOICES",
           "ACTION_REPEAT", "CURRICULUM_WRAPPER", "CURRICULUM_CALLBACK"]

ACTION_REPEAT = "rl_agents.wrappers.ActionRepeat"
CURRICULUM_WRAPPER = "rl_agents.curriculum.CurriculumWrapper"
CURRICULUM_CALLBACK = "rl_agents.curriculum.CurriculumCallback"
DEFAULT_CURRICULUM = {"start": 0.0, "success_threshold": 0.6, "increment": 0.1, "window": 20}
"""Used by ``curriculum=True`` when the file names no curriculum callback."""


@dataclass
class BCOptions:
    """Behaviour-cloning warm start (:mod:`rl_agents.bc`).

    :param teacher: ``"mpc"`` (the paper's planner, its bail off: see :func:`~rl_agents.bc.collect_parallel`)
        or a ``teacher(obs) -> action`` callable
    :param episodes: teacher episodes to collect
    :param demos: an ``.npz`` from :meth:`~rl_agents.bc.Demonstrations.save` to use instead of collecting
    :param scenario: scenario of the teacher's episodes (default: the training scenario)
    :param only_successful: keep only the episodes the teacher loaded the boat in
    :param dagger_rounds: DAgger rounds after the first cloning (:func:`~rl_agents.bc.dagger`): the clone
        drives ``dagger_episodes`` episodes per round, the teacher labels its states, and the policy is
        cloned again on all the pairs (needs a teacher, also with ``demos``)
    :param workers: processes for the teacher's and the clone's episodes (:func:`~rl_agents.bc.collect_parallel`)
    """

    teacher: Any = "mpc"
    episodes: int = 20
    demos: str | None = None
    scenario: str | None = None
    only_successful: bool = True
    epochs: int = 20
    batch_size: int = 256
    learning_rate: float = 1e-3
    dagger_rounds: int = 0
    dagger_episodes: int = 20
    workers: int = 1


@dataclass
class TrainResult:
    """Where a run put its files, how long it took, its last evaluation, and the trained model itself."""

    out: Path
    model_path: Path
    vecnormalize_path: Path | None
    timesteps: int
    wall_time_s: float
    eval_success_rate: float | None = None
    eval_mean_reward: float | None = None
    bc_losses: list[float] = field(default_factory=list)
    model: Any = field(default=None, repr=False)


def _without(specs: list[Any], name: str) -> list[Any]:
    return [s for s in specs if not (s == name or (isinstance(s, dict) and name in s))]


def _as_list(value: Any) -> list[Any]:
    if value is None:
        return []
    return list(value) if isinstance(value, list) else [value]


def prepare_hyperparams(algo: str, config: str | os.PathLike[str] | None = None,
                        overrides: dict[str, Any] | None = None, *, timesteps: int | None = None,
                        n_envs: int | None = None, scenario: str | None = None, action_repeat: int | None = None,
                        curriculum: bool | None = None, sensors: str | None = None) -> dict[str, Any]:
    """The hyper-parameters of a run in the file's (rl-zoo3's) form: file, then ``overrides``, then the flags.

    ``scenario`` and ``sensors`` (a preset name of :data:`atls_gym.sensors.SENSOR_PRESETS`) go into
    ``env_kwargs``, of the training and the evaluation envs alike.

    ``action_repeat`` sets the :class:`~rl_agents.wrappers.ActionRepeat` wrapper (1 removes it);
    ``curriculum`` True adds the curriculum wrapper and callback (default settings when the file has
    none), False removes them; ``None`` leaves the file's choice.
    """
    hp = load_hyperparams(algo, config)
    hp.update(overrides or {})
    if timesteps is not None:
        hp["n_timesteps"] = int(timesteps)
    if n_envs is not None:
        hp["n_envs"] = int(n_envs)
    for key, value in (("scenario", scenario), ("sensors", sensors)):
        if value is not None:
            hp["env_kwargs"] = {**(hp.get("env_kwargs") or {}), key: value}
    wrappers = _as_list(hp.get("env_wrapper"))
    callbacks = _as_list(hp.get("callback"))
    if action_repeat is not None:
        if int(action_repeat) < 1:
            raise ValueError(f"action_repeat must be >= 1, got {action_repeat!r}")
        wrappers = _without(wrappers, ACTION_REPEAT)
        if int(action_repeat) > 1:
            wrappers.append({ACTION_REPEAT: {"repeat": int(action_repeat)}})
    if curriculum is False:
        wrappers = _without(wrappers, CURRICULUM_WRAPPER)
        callbacks = _without(callbacks, CURRICULUM_CALLBACK)
    elif curriculum:
        if not any(s == CURRICULUM_WRAPPER or (isinstance(s, dict) and CURRICULUM_WRAPPER in s) for s in wrappers):
            wrappers.insert(0, CURRICULUM_WRAPPER)  # innermost: it sets the scenario before the env resets
        if not any(s == CURRICULUM_CALLBACK or (isinstance(s, dict) and CURRICULUM_CALLBACK in s) for s in callbacks):
            callbacks.append({CURRICULUM_CALLBACK: dict(DEFAULT_CURRICULUM)})
    for key, value in (("env_wrapper", wrappers), ("callback", callbacks)):
        if value:
            hp[key] = value
        else:
            hp.pop(key, None)
    return hp


def _check_bc(bc: BCOptions) -> None:
    from atls_gym.scenarios import get_scenario

    for name in ("episodes", "epochs", "batch_size", "dagger_episodes", "workers"):
        if int(getattr(bc, name)) < 1:
            raise ValueError(f"behaviour cloning: {name} must be >= 1, got {getattr(bc, name)!r}")
    if int(bc.dagger_rounds) < 0:
        raise ValueError(f"dagger_rounds must be >= 0, got {bc.dagger_rounds!r}")
    if bc.dagger_rounds and not (bc.teacher == "mpc" or callable(bc.teacher)):
        raise ValueError("DAgger needs a teacher to label the clone's states ('mpc' or a callable), "
                         f"got {bc.teacher!r}")
    if not bc.demos and not (bc.teacher == "mpc" or callable(bc.teacher)):
        raise ValueError(f"behaviour cloning needs demonstrations or a teacher ('mpc' or a callable), "
                         f"got teacher {bc.teacher!r}")
    if bc.demos and not os.path.isfile(bc.demos):
        raise ValueError(f"demonstrations file {os.fspath(bc.demos)!r} does not exist")
    if bc.scenario:
        get_scenario(bc.scenario)


VEC_CHOICES = ("auto", "native", "dummy", "subproc")
"""``vec_env`` values: ``native`` the batched env (:class:`~rl_agents.vec.BatchedVecEnv`), ``dummy`` /
``subproc`` SB3's vector envs of single envs; ``auto`` is ``native`` for PPO and otherwise ``subproc`` with
more than one env, ``dummy`` with one."""


def resolve_vec(algo: str, vec_env: str) -> str:
    """The vector env ``vec_env`` (:data:`VEC_CHOICES`) stands for when training ``algo``."""
    if vec_env not in VEC_CHOICES:
        raise ValueError(f"vec_env must be one of {', '.join(VEC_CHOICES)}, got {vec_env!r}")
    if vec_env != "auto":
        return vec_env
    return "native" if algo.lower() == "ppo" else "auto"


def native_curriculum(specs: Sequence[tuple[str, dict[str, Any]]]) -> Any:
    """The :class:`~rl_agents.curriculum.StartCurriculum` that the wrapper specs ask for on the native env, or
    ``None``; the native env takes no other wrapper (ValueError naming it)."""
    from .curriculum import StartCurriculum

    curriculum = None
    for name, kwargs in specs:
        if name != CURRICULUM_WRAPPER:
            raise ValueError(f"the native vector env (--vec native) takes no env_wrapper but {CURRICULUM_WRAPPER}; "
                             f"{name} needs single envs (--vec dummy or subproc)")
        try:
            curriculum = StartCurriculum(**kwargs)
        except TypeError as exc:
            raise ValueError(f"hyper-parameter env_wrapper {name}: {exc}") from None
    return curriculum


def shaping_gamma_note(algo: str, res: Resolved) -> str | None:
    """A warning when the env's reward shaping discounts with another gamma than the algorithm (the shaping
    then no longer keeps the best policy: :mod:`atls_gym.reward`); ``None`` when they agree or there is no
    shaping."""
    import inspect

    from atls_gym.reward import resolve_reward

    weights = resolve_reward(res.env_kwargs.get("reward_weights"))
    if weights.potential == 0:
        return None
    default = inspect.signature(algo_class(algo).__init__).parameters.get("gamma")
    gamma = float(res.model_kwargs.get("gamma", default.default if default is not None else 0.99))
    if abs(gamma - weights.gamma) <= 1e-12:
        return None
    return (f"the reward's shaping discounts with gamma {weights.gamma:g} but {algo.upper()} with {gamma:g}: "
            "potential-based shaping keeps the best policy only with the same discount")


def check_train(algo: str, res: Resolved, *, bc: BCOptions | None = None, eval_freq: int = 0,
                eval_episodes: int = 0, checkpoint_freq: int = 0, torch_threads: int | None = 1,
                vec_env: str = "auto") -> None:
    """Every check :func:`train` makes before it creates ``out``: the algorithm's and its policy's arguments,
    the env's, the wrappers and callbacks (imported and built), the vector env, the warm start, the
    frequencies.

    :raises ValueError: naming the bad value
    """
    check_model_kwargs(algo, res.model_kwargs)
    check_env_kwargs(res.env_kwargs)
    build_wrapper(res.env_wrapper)
    _callbacks(res.callbacks)
    if resolve_vec(algo, vec_env) == "native":
        native_curriculum(res.env_wrapper)
    if "reward_weights" in res.env_kwargs:
        from atls_gym.reward import resolve_reward

        resolve_reward(res.env_kwargs["reward_weights"])
    for name, value in (("eval_freq", eval_freq), ("eval_episodes", eval_episodes),
                        ("checkpoint_freq", checkpoint_freq)):
        if int(value) < 0:
            raise ValueError(f"{name} must be >= 0, got {value!r}")
    if torch_threads is not None and int(torch_threads) < 1:
        raise ValueError(f"torch_threads must be >= 1, got {torch_threads!r}")
    if bc is not None:
        _check_bc(bc)


def counting_note(res: Resolved) -> str:
    """What a timestep and SB3's episode lengths count, for the run of ``res``."""
    from .agent import action_repeat_of

    k = action_repeat_of(res.env_wrapper)
    per = f"{k} control steps of 0.1 s (action repeat {k})" if k > 1 else "one control step of 0.1 s"
    return (f"timesteps count agent decisions, each {per}; SB3's ep_len_mean and mean_ep_length count "
            "control steps (2000 = the 200 s time limit)")


def _versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3
    import torch

    import atls_gym

    out = {"python": platform.python_version(), "atls_gym": atls_gym.__version__, "gymnasium": gymnasium.__version__,
           "stable_baselines3": stable_baselines3.__version__, "torch": str(torch.__version__)}
    try:
        import sb3_contrib

        out["sb3_contrib"] = str(sb3_contrib.__version__)
    except ImportError:
        pass
    return out


def _write_yaml(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w", encoding="utf-8") as fh:
        yaml.safe_dump(data, fh, sort_keys=False)
    os.replace(tmp, path)


def _callbacks(specs: Sequence[tuple[str, dict[str, Any]]]) -> list[Any]:
    out = []
    for name, kwargs in specs:
        cls = import_object(name, "callback")
        try:
            out.append(cls(**kwargs))
        except TypeError as exc:
            raise ValueError(f"hyper-parameter callback {name}: {exc}") from None
    return out


def _seeded_eval_callback(*args: Any, eval_seed: int, **kwargs: Any) -> Any:
    from stable_baselines3.common.callbacks import EvalCallback

    class SeededEvalCallback(EvalCallback):
        """EvalCallback that reseeds its env before every evaluation: every evaluation plays the same
        episodes, so the best model is picked on one fixed set instead of on changing luck."""

        def _on_step(self) -> bool:
            if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
                self.eval_env.seed(eval_seed)
            return super()._on_step()

    return SeededEvalCallback(*args, **kwargs)


def _save_vecnormalize_callback(path: Path) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class SaveVecNormalize(BaseCallback):
        """Saves the training env's VecNormalize statistics beside a new best model."""

        def _on_step(self) -> bool:
            vn = self.model.get_vec_normalize_env()
            if vn is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                vn.save(str(path))
            return True

    return SaveVecNormalize()


_STATE = re.compile(r"^model_state_(?P<steps>\d+)_steps\.json$")


@dataclass
class _Resume:
    """The latest complete checkpoint of a run: what a resumed run starts from."""

    steps: int
    model: Path
    vecnormalize: Path | None
    replay_buffer: Path | None
    state: dict[str, Any]


def latest_checkpoint(out: str | os.PathLike[str], normalize: bool = True) -> _Resume | None:
    """The latest checkpoint in ``out/checkpoints`` whose files are all there (model, statistics, and the
    state file written last), or ``None``."""
    folder = Path(out) / "checkpoints"
    found = []
    for path in folder.glob("model_state_*_steps.json") if folder.is_dir() else ():
        match = _STATE.match(path.name)
        if match:
            found.append(int(match["steps"]))
    for steps in sorted(found, reverse=True):
        model = folder / f"model_{steps}_steps.zip"
        vn = folder / f"model_vecnormalize_{steps}_steps.pkl"
        rb = folder / f"model_replay_buffer_{steps}_steps.pkl"
        if not model.is_file() or (normalize and not vn.is_file()):
            continue
        try:
            state = json.loads((folder / f"model_state_{steps}_steps.json").read_text())
        except (OSError, ValueError):
            continue
        return _Resume(steps, model, vn if vn.is_file() else None, rb if rb.is_file() else None, state)
    return None


def _checkpoint_callback(save_freq: int, path: Path, normalize: bool, off_policy: bool, clock: Any,
                         curriculum: Any) -> Any:
    from stable_baselines3.common.callbacks import CheckpointCallback

    class Checkpoint(CheckpointCallback):
        """SB3's checkpoint, plus a state file (timesteps, wall time, curriculum) written last: the mark of a
        complete checkpoint that ``--resume`` starts from. Older replay buffers are removed (they are large)."""

        def _on_step(self) -> bool:
            if self.n_calls % self.save_freq:
                return True
            previous = sorted(Path(self.save_path).glob("model_replay_buffer_*_steps.pkl"))
            super()._on_step()
            state = {"num_timesteps": int(self.num_timesteps), "wall_time_s": round(clock(), 3),
                     "curriculum": curriculum.state() if curriculum is not None else None}
            final = Path(self._checkpoint_path("state_", extension="json"))
            tmp = final.with_name(f".{final.name}.tmp")
            tmp.write_text(json.dumps(state))
            os.replace(tmp, final)
            for old in previous:
                if old.name != Path(self._checkpoint_path("replay_buffer_", extension="pkl")).name:
                    old.unlink(missing_ok=True)
            return True

    return Checkpoint(save_freq, str(path), name_prefix="model", save_vecnormalize=normalize,
                      save_replay_buffer=off_policy)


def _curve_callback(path: Path, clock: Any, after: Any) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class EvalCurve(BaseCallback):
        """After each evaluation: one row of ``eval/curve.csv`` (timesteps, training wall time, success
        rate, mean return), then ``after`` (an SB3 callback whose parent is the EvalCallback)."""

        def _init_callback(self) -> None:
            if after is not None:
                after.init_callback(self.model)

        def _on_step(self) -> bool:
            ev = self.parent
            success = float(np.mean(ev.evaluations_successes[-1])) if ev.evaluations_successes else float("nan")
            new = not path.exists()
            with open(path, "a", encoding="utf-8") as fh:
                if new:
                    fh.write("timesteps,wall_time_s,success_rate,mean_reward\n")
                fh.write(f"{self.num_timesteps},{clock():.3f},{success:.6f},{float(ev.last_mean_reward):.6f}\n")
            if after is not None:
                after.parent = ev
                return bool(after.on_step())
            return True

    return EvalCurve()


def _build_envs(vec: str, res: Resolved, seed: int, eval_seed: int, eval_episodes: int, want_eval: bool,
                out: Path, segment: int) -> tuple[Any, Any, Any]:
    """(training env, evaluation env or None, the native env's curriculum or None), not yet normalised."""
    monitor = out / "monitor"
    monitor.mkdir(parents=True, exist_ok=True)
    if vec == "native":
        from .vec import make_batched_env

        curriculum = native_curriculum(res.env_wrapper)
        train_env = make_batched_env(res.n_envs, seed, res.env_kwargs, curriculum=curriculum,
                                     monitor_file=str(monitor / str(segment)))
        eval_env = make_batched_env(eval_episodes, eval_seed, res.env_kwargs) if want_eval else None
        return train_env, eval_env, curriculum
    wrapper = build_wrapper(res.env_wrapper)
    train_env = make_vec_env(res.n_envs, seed, res.env_kwargs, wrapper, vec, monitor_dir=str(monitor))
    eval_env = make_vec_env(1, eval_seed, res.env_kwargs, wrapper, "dummy") if want_eval else None
    return train_env, eval_env, None


def _restore_evaluations(eval_cb: Any, folder: Path, steps: int) -> None:
    """Give a resumed run's EvalCallback the evaluations up to its checkpoint at ``steps`` (it rewrites
    ``evaluations.npz``), and cut ``curve.csv`` there: the evaluations after it are made again."""
    path = folder / "evaluations.npz"
    if path.is_file():
        with np.load(path) as data:
            keep = [i for i, t in enumerate(data["timesteps"]) if int(t) <= steps]
            eval_cb.evaluations_timesteps = [int(data["timesteps"][i]) for i in keep]
            eval_cb.evaluations_results = [list(data["results"][i]) for i in keep]
            eval_cb.evaluations_length = [list(data["ep_lengths"][i]) for i in keep]
            if "successes" in data:
                eval_cb.evaluations_successes = [list(data["successes"][i]) for i in keep]
        if eval_cb.evaluations_results:
            eval_cb.best_mean_reward = float(max(np.mean(r) for r in eval_cb.evaluations_results))
    curve = folder / "curve.csv"
    if curve.is_file():
        lines = curve.read_text().splitlines()
        kept = lines[:1] + [line for line in lines[1:] if int(line.split(",")[0]) <= steps]
        curve.write_text("\n".join(kept) + "\n")


def train(algo: str, out: str | os.PathLike[str], *, hyperparams: dict[str, Any] | None = None,
          config: str | os.PathLike[str] | None = None, overrides: dict[str, Any] | None = None,
          timesteps: int | None = None, n_envs: int | None = None, scenario: str | None = None,
          action_repeat: int | None = None, curriculum: bool | None = None, sensors: str | None = None,
          seed: int = 0, bc: BCOptions | None = None, eval_freq: int = 20_000, eval_episodes: int = 20, eval_seed: int = 10_000,
          checkpoint_freq: int = 50_000, tensorboard: bool = False, progress_bar: bool = True,
          vec_env: str = "auto", torch_threads: int | None = 1, extra_callbacks: Sequence[Any] = (),
          after_eval: Any = None, verbose: int = 1, resume: bool = False) -> TrainResult:
    """Train ``algo`` on ``TrailerLoading-v0`` and save it in ``out`` (see the module docstring).

    :param hyperparams: the file-form hyper-parameters as is (from :func:`prepare_hyperparams`); else
        they are prepared from ``config``, ``overrides`` and the flags
    :param eval_freq: timesteps between evaluations on a separate env seeded ``eval_seed`` (0: none)
    :param checkpoint_freq: timesteps between checkpoints (0: none)
    :param vec_env: the training env (:data:`VEC_CHOICES`); with ``"native"`` the evaluation env is a
        batched env of ``eval_episodes`` boats, boat i seeded ``eval_seed + i``, one episode each
    :param torch_threads: ``torch.set_num_threads`` (``None`` leaves torch's default); small MLPs gain
        nothing from more threads and the machine is shared
    :param extra_callbacks: more SB3 callbacks
    :param after_eval: an SB3 callback run after each evaluation (its ``parent`` is the EvalCallback;
        :mod:`rl_agents.tune` reports to Ray Tune with it)
    :param resume: go on from the latest complete checkpoint in ``out/checkpoints`` (model, statistics,
        replay buffer, curriculum, evaluations, wall time) to ``n_timesteps``; the hyper-parameters must be
        those of ``out/config.yml``. Without a checkpoint the run starts afresh. The episodes in flight at
        the interruption are lost, so a resumed run is not bit-identical to an uninterrupted one.
    """
    import torch
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    cls = algo_class(algo)
    algo = algo.lower()
    if hyperparams is None:
        hyperparams = prepare_hyperparams(algo, config, overrides, timesteps=timesteps, n_envs=n_envs,
                                          scenario=scenario, action_repeat=action_repeat, curriculum=curriculum,
                                          sensors=sensors)
    res = resolve(hyperparams)
    check_train(algo, res, bc=bc, eval_freq=eval_freq, eval_episodes=eval_episodes,
                checkpoint_freq=checkpoint_freq, torch_threads=torch_threads, vec_env=vec_env)
    vec = resolve_vec(algo, vec_env)
    out = Path(out)
    start_from = None
    saved: dict[str, Any] = {}
    if resume and (out / "config.yml").is_file():
        saved = load_yaml(out / "config.yml") or {}
        if saved.get(ENV_ID) != res.raw:
            keys = sorted(k for k in set(res.raw) | set(saved.get(ENV_ID) or {})
                          if res.raw.get(k) != (saved.get(ENV_ID) or {}).get(k))
            raise ValueError(f"--resume: the hyper-parameters differ from those of {out / 'config.yml'} "
                             f"({', '.join(map(str, keys))}); resume with the same ones")
        start_from = latest_checkpoint(out, res.normalize)
        prior = saved.get("atls_train") or {}
        if prior.get("timesteps_done", 0) >= res.n_timesteps and not prior.get("interrupted") \
                and (out / "model.zip").is_file():
            print(f"--resume: {out} is complete ({prior['timesteps_done']} timesteps), nothing to do")
            vn = out / "vecnormalize.pkl"
            return TrainResult(out, out / "model.zip", vn if vn.is_file() else None, int(prior["timesteps_done"]),
                               float(prior.get("wall_time_s", 0.0)), prior.get("final_eval_success_rate"),
                               prior.get("final_eval_mean_reward"))
    note = shaping_gamma_note(algo, res)
    if note:
        warnings.warn(note, stacklevel=2)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    if start_from is not None:
        settings = dict(saved.get("atls_train") or {})
        settings.setdefault("resumed_from", []).append(start_from.steps)
        settings.pop("interrupted", None)
    else:
        settings = {"algo": algo, "seed": int(seed), "n_envs": res.n_envs, "n_timesteps": res.n_timesteps,
                    "scenario": res.env_kwargs.get("scenario", "paper"), "vec_env": vec, "eval_seed": int(eval_seed),
                    "eval_episodes": int(eval_episodes), "bc": None, "versions": _versions()}
        if bc is not None:
            settings["bc"] = {k: (v if isinstance(v, (str, int, float, bool, type(None))) else repr(v))
                              for k, v in vars(bc).items()}
        for stale in (out / "eval" / "curve.csv", out / "eval" / "evaluations.npz"):
            stale.unlink(missing_ok=True)   # a fresh run in an old directory starts its records afresh
    _write_yaml(out / "config.yml", {ENV_ID: res.raw, "atls_train": settings})
    segment = len(settings.get("resumed_from", []))
    wall_before = float(start_from.state.get("wall_time_s", 0.0)) if start_from is not None else 0.0

    if torch_threads is not None:
        torch.set_num_threads(int(torch_threads))
    set_random_seed(int(seed) + (start_from.steps if start_from is not None else 0))
    want_eval = bool(eval_freq and eval_episodes)
    try:
        train_env, eval_env, native_cur = _build_envs(vec, res, int(seed), int(eval_seed), int(eval_episodes),
                                                      want_eval, out, segment)
    except (TypeError, ValueError) as exc:
        _discard(out, created)
        raise ValueError(f"cannot build the env with env_kwargs {res.env_kwargs}: {exc}") from None
    try:
        try:
            if res.normalize:
                if start_from is not None and start_from.vecnormalize is not None:
                    train_env = VecNormalize.load(str(start_from.vecnormalize), train_env)
                    train_env.training = True
                else:
                    train_env = VecNormalize(train_env, **res.normalize_kwargs)
            tb = str(out / "tb") if tensorboard else None
            if start_from is not None:
                model = cls.load(str(start_from.model), env=train_env, device="cpu", verbose=verbose,
                                 tensorboard_log=tb)
                if start_from.replay_buffer is not None and hasattr(model, "load_replay_buffer"):
                    model.load_replay_buffer(str(start_from.replay_buffer))
            else:
                model = cls(env=train_env, seed=int(seed), verbose=verbose, device="cpu", tensorboard_log=tb,
                            **res.model_kwargs)
        except (TypeError, ValueError) as exc:   # a value SB3 refuses: nothing was learnt, nothing is kept
            train_env.close()
            if eval_env is not None:
                eval_env.close()
            _discard(out, created)
            raise ValueError(f"{algo.upper()} refuses these hyper-parameters: {exc}") from None
        if verbose:
            print(counting_note(res))
            if start_from is not None:
                print(f"--resume: from the checkpoint at {start_from.steps} timesteps ({start_from.model})")
        bc_losses: list[float] = []
        if bc is not None and start_from is None:
            bc_start = time.perf_counter()
            bc_losses = _warm_start(model, bc, res, out, int(seed), verbose, settings)
            settings["bc"].update(losses=[float(v) for v in bc_losses],
                                  wall_time_s=round(time.perf_counter() - bc_start, 1))
        callbacks = _callbacks(res.callbacks) + list(extra_callbacks)
        schedule = next((c for c in callbacks if type(c).__name__ == "CurriculumCallback"), None)
        if schedule is not None and start_from is not None and start_from.state.get("curriculum"):
            schedule.restore(start_from.state["curriculum"])
        start = time.perf_counter()

        def clock() -> float:
            return wall_before + time.perf_counter() - start

        if checkpoint_freq:
            callbacks.append(_checkpoint_callback(max(int(checkpoint_freq) // res.n_envs, 1), out / "checkpoints",
                                                  res.normalize, hasattr(model, "replay_buffer"), clock, schedule))
        eval_cb = None
        if want_eval:
            if res.normalize:
                kwargs = {k: v for k, v in res.normalize_kwargs.items() if k not in ("training", "norm_reward")}
                eval_env = VecNormalize(eval_env, training=False, norm_reward=False, **kwargs)
            (out / "eval").mkdir(parents=True, exist_ok=True)
            eval_cb = _seeded_eval_callback(
                eval_env, eval_seed=int(eval_seed), n_eval_episodes=int(eval_episodes),
                eval_freq=max(int(eval_freq) // res.n_envs, 1), best_model_save_path=str(out / "best"),
                log_path=str(out / "eval"), deterministic=True, verbose=verbose,
                callback_on_new_best=(_save_vecnormalize_callback(out / "best" / "vecnormalize.pkl")
                                      if res.normalize else None),
                callback_after_eval=_curve_callback(out / "eval" / "curve.csv", clock, after_eval))
            if start_from is not None:
                _restore_evaluations(eval_cb, out / "eval", start_from.steps)
            callbacks.append(eval_cb)
        interrupted = False
        remaining = res.n_timesteps - (start_from.steps if start_from is not None else 0)
        try:
            model.learn(max(remaining, 1), callback=CallbackList(callbacks), progress_bar=progress_bar,
                        tb_log_name=algo, reset_num_timesteps=start_from is None)
        except KeyboardInterrupt:  # as rl-zoo3: keep what was learnt, then let the caller see the interrupt
            interrupted = True
        wall = clock()
        model_path = out / "model.zip"
        model.save(str(model_path))
        vn_path = None
        if res.normalize:
            vn_path = out / "vecnormalize.pkl"
            model.get_vec_normalize_env().save(str(vn_path))
        if interrupted:
            settings.update(wall_time_s=round(wall, 1), timesteps_done=int(model.num_timesteps), interrupted=True)
            _write_yaml(out / "config.yml", {ENV_ID: res.raw, "atls_train": settings})
            raise KeyboardInterrupt
        result = TrainResult(out, model_path, vn_path, int(model.num_timesteps), wall, bc_losses=bc_losses, model=model)
        if eval_cb is not None and eval_cb.evaluations_results:
            result.eval_mean_reward = float(eval_cb.last_mean_reward)
            if eval_cb.evaluations_successes:
                result.eval_success_rate = float(np.mean(eval_cb.evaluations_successes[-1]))
        settings.update(wall_time_s=round(wall, 1), timesteps_done=result.timesteps,
                        final_eval_success_rate=result.eval_success_rate,
                        final_eval_mean_reward=result.eval_mean_reward)
        _write_yaml(out / "config.yml", {ENV_ID: res.raw, "atls_train": settings})
        return result
    finally:
        train_env.close()
        if eval_env is not None:
            eval_env.close()


def _discard(out: Path, created: bool) -> None:
    """Remove ``out`` after a failure before training, if this run created it (nothing in it is worth keeping)."""
    if created:
        shutil.rmtree(out, ignore_errors=True)


def _warm_start(model: Any, bc: BCOptions, res: Any, out: Path, seed: int, verbose: int,
                settings: dict[str, Any]) -> list[float]:
    from .agent import action_repeat_of
    from .bc import Demonstrations, collect_parallel, dagger, pretrain

    kwargs = dict(res.env_kwargs)  # the raw 10 Hz env: the teacher acts every control step
    if bc.scenario:
        kwargs["scenario"] = bc.scenario
    if bc.demos:
        demos = Demonstrations.load(bc.demos)
    else:
        demos = collect_parallel(kwargs, bc.teacher, bc.episodes, seed=seed + 20_000, workers=bc.workers,
                                 only_successful=bc.only_successful)
        demos.save(out / "demonstrations.npz")  # at once: the planner's episodes are the slow part
    if verbose:
        print(f"behaviour cloning: {len(demos)} pairs from {sum(demos.successes)}/{len(demos.successes)} "
              "successful teacher episodes")
    vec_normalize = model.get_vec_normalize_env()
    fit = dict(epochs=bc.epochs, batch_size=bc.batch_size, learning_rate=bc.learning_rate)
    losses = pretrain(model, demos, vec_normalize, seed=seed, **fit)
    if bc.dagger_rounds:
        demos, outcomes, losses = dagger(model, bc.teacher, kwargs, demos, bc.dagger_rounds, bc.dagger_episodes,
                                         seed=seed + 30_000, vec_normalize=vec_normalize,
                                         action_repeat=action_repeat_of(res.env_wrapper), workers=bc.workers, **fit)
        settings["bc"]["dagger_clone_successes"] = [int(sum(o)) for o in outcomes]
        if verbose:
            print("DAgger: the clone loaded " + ", ".join(f"{sum(o)}/{len(o)}" for o in outcomes)
                  + f" episodes in rounds 1-{len(outcomes)}; {len(demos)} pairs in all")
        demos.save(out / "demonstrations.npz")
    return losses
