"""Hyper-parameter sweeps on Ray Tune: ``atls tune`` (needs ``pip install "atls-gym[cluster]"``).

Each trial is an :func:`rl_agents.train.train` run with sampled values for some keys of the rl-zoo3 file;
it reports after every evaluation (``mean_reward``, ``success_rate``, ``timesteps``) and ASHA stops the
poor trials early. The search space covers only keys the file has: by default a range around each
value (:func:`default_search_space`), or an explicit YAML::

    learning_rate: {loguniform: [1.0e-4, 1.0e-3]}
    batch_size: {choice: [128, 256, 512]}
    gamma: {uniform: [0.97, 0.995]}
    n_epochs: {randint: [5, 20]}        # upper bound excluded, as in Ray

Outputs in ``out``: ``best_config.yml`` (the file with the best trial's values, for ``atls train
--config``), ``trials.csv`` (one row per trial), each trial's ``atls train`` output under
``out/runs/TRIAL_ID`` and Ray's own results under ``out/ray``. Runs on the local
machine by default; ``address="auto"`` joins a running Ray cluster.
"""

from __future__ import annotations

import copy
import csv
import inspect
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from atls_gym import ENV_ID
from atls_gym.extras import MissingExtra

from .config import Resolved, algo_class, load_yaml, resolve

__all__ = ["SPACE_KINDS", "default_search_space", "load_search_space", "first_update", "TuneSummary", "tune"]

SPACE_KINDS = ("loguniform", "uniform", "randint", "choice")


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _choices(*values: Any) -> list[Any]:
    return sorted(set(values))


def default_search_space(hyperparams: dict[str, Any]) -> dict[str, dict[str, list[Any]]]:
    """A search space around the values of ``hyperparams``, for the keys it has that are worth searching.

    Learning rate and ``tau`` within a factor 3 (log-uniform), batch size and PPO's ``n_steps`` halved
    or doubled, ``gamma``, ``gae_lambda``, ``clip_range`` and ``n_epochs`` among common values, a numeric
    ``ent_coef`` within a factor 10, TD3's ``noise_std`` within a factor 2.
    """
    space: dict[str, dict[str, list[Any]]] = {}
    v = hyperparams.get
    if _number(v("learning_rate")):
        lr = float(v("learning_rate"))
        space["learning_rate"] = {"loguniform": [lr / 3, lr * 3]}
    if _number(v("tau")):
        tau = float(v("tau"))
        space["tau"] = {"loguniform": [tau / 3, min(1.0, tau * 3)]}
    for key in ("batch_size", "n_steps"):
        if _number(v(key)) and int(v(key)) >= 2:
            n = int(v(key))
            space[key] = {"choice": _choices(n // 2, n, n * 2)}
    if _number(v("gamma")):
        space["gamma"] = {"choice": _choices(0.98, 0.99, 0.995, float(v("gamma")))}
    if _number(v("gae_lambda")):
        space["gae_lambda"] = {"choice": _choices(0.9, 0.95, 0.98, float(v("gae_lambda")))}
    if _number(v("clip_range")):
        space["clip_range"] = {"choice": _choices(0.1, 0.2, 0.3, float(v("clip_range")))}
    if _number(v("n_epochs")):
        space["n_epochs"] = {"choice": _choices(5, 10, 20, int(v("n_epochs")))}
    if _number(v("ent_coef")) and float(v("ent_coef")) > 0:
        e = float(v("ent_coef"))
        space["ent_coef"] = {"loguniform": [e / 10, e * 10]}
    if _number(v("noise_std")) and float(v("noise_std")) > 0:
        s = float(v("noise_std"))
        space["noise_std"] = {"uniform": [s / 2, min(1.0, s * 2)]}
    return space


def _check_space(space: Any, hyperparams: dict[str, Any], source: str) -> dict[str, dict[str, list[Any]]]:
    if not isinstance(space, dict) or not space:
        raise ValueError(f"{source}: a search space maps hyper-parameters to {{kind: values}}, got {space!r}")
    for key, spec in space.items():
        if key not in hyperparams:
            raise ValueError(f"{source}: {key!r} is not in the hyper-parameter file (keys: {', '.join(hyperparams)})")
        if not (isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in SPACE_KINDS):
            raise ValueError(f"{source}: {key}: {spec!r} must be one of {{{' | '.join(SPACE_KINDS)}: values}}")
        kind, values = next(iter(spec.items()))
        if not isinstance(values, list) or not values:
            raise ValueError(f"{source}: {key}: {kind} needs a non-empty list, got {values!r}")
        if kind != "choice" and (len(values) != 2 or not all(_number(x) for x in values) or values[0] >= values[1]):
            raise ValueError(f"{source}: {key}: {kind} needs [low, high] with low < high, got {values!r}")
        if kind == "loguniform" and values[0] <= 0:
            raise ValueError(f"{source}: {key}: loguniform needs a positive low bound, got {values!r}")
    return space


def load_search_space(path: str | os.PathLike[str], hyperparams: dict[str, Any]) -> dict[str, dict[str, list[Any]]]:
    """Read and check a search-space YAML against the keys of ``hyperparams``."""
    return _check_space(load_yaml(path), hyperparams, str(path))


def _ray_space(space: dict[str, dict[str, list[Any]]]) -> dict[str, Any]:
    from ray import tune as rt

    out: dict[str, Any] = {}
    for key, spec in space.items():
        kind, values = next(iter(spec.items()))
        if kind == "choice":
            out[key] = rt.choice(values)
        else:
            out[key] = getattr(rt, kind)(*values)
    return out


def _largest(key: str, res: Resolved, space: dict[str, dict[str, list[Any]]], default: Any) -> Any:
    """The largest value a trial may give ``key``: the search space's top, else the file's, else SB3's."""
    if key in space:
        kind, values = next(iter(space[key].items()))
        numbers = [v for v in values if _number(v)]
        if numbers:
            return max(numbers) if kind == "choice" else values[1]
    return res.raw.get(key, default)


def first_update(algo: str, res: Resolved, space: dict[str, dict[str, list[Any]]] | None = None) -> tuple[int, str]:
    """(timesteps before the first gradient update of every trial, why), over the whole search space.

    On-policy (PPO): one rollout, ``n_steps`` per env times ``n_envs``. Off-policy (SAC, TD3, TQC): SB3
    trains after the first rollout of ``train_freq`` steps (per env) that ends past ``learning_starts``.
    Imports SB3 (for its defaults).
    """
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

    cls = algo_class(algo)
    params = inspect.signature(cls.__init__).parameters
    space = space or {}

    def value(key: str) -> Any:
        return _largest(key, res, space, params[key].default if key in params else None)

    if issubclass(cls, OnPolicyAlgorithm):
        n_steps = int(value("n_steps"))
        return n_steps * res.n_envs, f"n_steps {n_steps} x n_envs {res.n_envs}"
    learning_starts = int(value("learning_starts"))
    train_freq = value("train_freq")
    steps = int(train_freq[0] if isinstance(train_freq, (list, tuple)) else train_freq)   # an episode: >= 1 step
    chunk = max(1, steps) * res.n_envs
    first = (learning_starts // chunk + 1) * chunk
    return first, f"learning_starts {learning_starts}, then train_freq {steps} x n_envs {res.n_envs}"


@dataclass
class TuneSummary:
    """The best trial of a sweep and where the results are."""

    metric: str
    best_value: float
    best_params: dict[str, Any]
    best_config: Path
    table: Path
    trials: int


def _ray_api(name: str) -> Any:
    """``ray.tune.NAME`` (Ray >= 2.41), else the ``ray.train.NAME`` that older Ray versions had."""
    from ray import tune as rt

    if hasattr(rt, name):
        return getattr(rt, name)
    from ray import train as rtrain

    return getattr(rtrain, name)


def _reporter() -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    report = _ray_api("report")

    class ReportToTune(BaseCallback):
        """Run after each evaluation of the EvalCallback (its ``parent``): report the result to Ray Tune."""

        def _on_step(self) -> bool:
            parent = self.parent
            successes = list(getattr(parent, "_is_success_buffer", []))
            report({"mean_reward": float(parent.last_mean_reward),
                       "success_rate": float(sum(successes) / len(successes)) if successes else 0.0,
                       "timesteps": int(self.num_timesteps)})
            return True

    return ReportToTune()


def tune(algo: str, out: str | os.PathLike[str], *, config: str | os.PathLike[str] | None = None,
         space: str | os.PathLike[str] | dict[str, Any] | None = None, overrides: dict[str, Any] | None = None,
         num_samples: int = 8, timesteps: int = 50_000, eval_freq: int | None = None, eval_episodes: int = 5,
         scenario: str | None = None, action_repeat: int | None = None, curriculum: bool | None = None,
         sensors: str | None = None, seed: int = 0, metric: str = "mean_reward", cpus: int | None = None, cpus_per_trial: float = 1.0,
         max_concurrent: int | None = None, address: str | None = None, grace_period: int | None = None,
         torch_threads: int = 1) -> TuneSummary:
    """Sweep ``algo``'s hyper-parameters with Ray Tune and ASHA early stopping (see the module docstring).

    :param eval_freq: timesteps between a trial's evaluations, i.e. its reports (default: a quarter of
        ``timesteps``); ASHA compares trials at equal numbers of reports
    :param grace_period: reports a trial always gets before it may be stopped (default: 1)
    :raises ValueError: bad arguments, an unknown key in the search space, a ``timesteps`` budget below the
        algorithm's first update (every trial would report its untrained policy);
        :class:`~atls_gym.extras.MissingExtra` (an ``ImportError``) names the extra when Ray Tune is missing
    """
    try:
        import ray
        from ray import tune as rt
        from ray.tune.schedulers import ASHAScheduler
    except ImportError as exc:
        raise MissingExtra("atls tune (Ray Tune)", "cluster", [exc.name or str(exc)]) from None
    from .config import check_env_kwargs, check_model_kwargs
    from .train import prepare_hyperparams, train

    if metric not in ("mean_reward", "success_rate"):
        raise ValueError(f"metric must be 'mean_reward' or 'success_rate', got {metric!r}")
    if int(num_samples) < 1 or int(timesteps) < 1 or int(eval_episodes) < 1:
        raise ValueError(f"num_samples, timesteps and eval_episodes must be >= 1, got {num_samples}, "
                         f"{timesteps}, {eval_episodes}")
    eval_freq = int(eval_freq) if eval_freq is not None else max(1, int(timesteps) // 4)
    if not 1 <= eval_freq <= int(timesteps):
        raise ValueError(f"eval_freq must be between 1 and timesteps ({timesteps}), got {eval_freq}")
    base = prepare_hyperparams(algo, config, overrides, timesteps=timesteps, scenario=scenario,
                               action_repeat=action_repeat, curriculum=curriculum, sensors=sensors)
    resolved = resolve(base)  # fail here, not in every trial, on a bad file
    check_model_kwargs(algo, resolved.model_kwargs)
    check_env_kwargs(resolved.env_kwargs)
    if space is None:
        search = default_search_space(base)
        if not search:
            raise ValueError(f"nothing to search: the {algo} file has none of the keys default_search_space knows; "
                             "give a search space")
    elif isinstance(space, dict):
        search = _check_space(space, base, "space")
    else:
        search = load_search_space(space, base)
    first, why = first_update(algo, resolved, search)
    if int(timesteps) < first:
        raise ValueError(f"--timesteps {timesteps} is below one update of {algo.upper()}: its first gradient step "
                         f"comes after {first} timesteps ({why}), so every trial would report its untrained "
                         f"policy and they would all score alike; give --timesteps >= {first} (a useful sweep: "
                         "many times that)")
    if eval_freq < first:
        warnings.warn(f"the first evaluation (every {eval_freq} timesteps) comes before {algo.upper()}'s first update "
                      f"(after {first} timesteps: {why}): the trials' first reports are of untrained policies, and "
                      f"ASHA compares trials from their first report on; consider --eval-freq >= {first}", stacklevel=2)
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    n_reports = max(1, int(timesteps) // eval_freq)

    def trainable(params: dict[str, Any]) -> None:
        hp = copy.deepcopy(base)
        hp.update(params)
        # Not the Ray trial dir: a reused actor may still see the previous trial's.
        trial_dir = out / "runs" / str(_ray_api("get_context")().get_trial_id())
        # train() divides eval_freq by n_envs, as rl-zoo3 does: pass timesteps, get reports every eval_freq.
        train(algo, trial_dir, hyperparams=hp, seed=seed, eval_freq=eval_freq, eval_episodes=eval_episodes,
              checkpoint_freq=0, progress_bar=False, verbose=0, torch_threads=torch_threads, vec_env="dummy",
              after_eval=_reporter())

    if not ray.is_initialized():
        ray.init(address=address, num_cpus=None if address else cpus, include_dashboard=False,
                 log_to_driver=False, configure_logging=True, logging_level="warning")
    scheduler = ASHAScheduler(time_attr="training_iteration", max_t=n_reports,
                              grace_period=max(1, int(grace_period or 1)), reduction_factor=2)
    tuner = rt.Tuner(
        rt.with_resources(trainable, {"cpu": float(cpus_per_trial)}),
        param_space=_ray_space(search),
        tune_config=rt.TuneConfig(metric=metric, mode="max", scheduler=scheduler, num_samples=int(num_samples),
                                  max_concurrent_trials=max_concurrent, reuse_actors=True),
        run_config=_ray_api("RunConfig")(name=f"{algo}_{ENV_ID}", storage_path=str(out / "ray"), verbose=0),
    )
    results = tuner.fit()
    errors = [r.error for r in results if r.error is not None]
    finished = [r for r in results if r.error is None and r.metrics and metric in r.metrics]
    if not finished:
        raise ValueError(f"no trial finished; first error: {errors[0] if errors else 'none reported'}")
    best = results.get_best_result(metric=metric, mode="max", scope="all")
    params = {k: best.config[k] for k in search}
    best_hp = copy.deepcopy(base)
    best_hp.update(params)
    best_path = out / "best_config.yml"
    _dump({ENV_ID: best_hp, "atls_tune": {"algo": algo, "metric": metric, "best": _best_of(best, metric),
                                          "trials": len(results), "timesteps_per_trial": int(timesteps),
                                          "search_space": search}}, best_path)
    table = out / "trials.csv"
    with open(table, "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(["trial", *search, "reports", "timesteps", "mean_reward", "success_rate", "error"])
        for r in results:
            m = r.metrics or {}
            writer.writerow([m.get("trial_id"), *(r.config.get(k) for k in search),
                             m.get("training_iteration"), m.get("timesteps"), m.get("mean_reward"),
                             m.get("success_rate"), "" if r.error is None else type(r.error).__name__])
    return TuneSummary(metric, _best_of(best, metric), params, best_path, table, len(results))


def _best_of(result: Any, metric: str) -> float:
    # scope="all": the best report of the trial, not only its last one.
    df = result.metrics_dataframe
    if df is not None and metric in df:
        return float(df[metric].max())
    return float(result.metrics[metric])


def _dump(data: dict[str, Any], path: Path) -> None:
    import yaml

    def plain(x: Any) -> Any:  # numpy scalars from Ray's samplers -> Python numbers, for safe_dump
        if isinstance(x, dict):
            return {k: plain(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        return x.item() if hasattr(x, "item") else x

    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w", encoding="utf-8") as fh:
        yaml.safe_dump(plain(data), fh, sort_keys=False)
    os.replace(tmp, path)
