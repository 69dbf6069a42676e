"""``atls train`` and ``atls tune``: registered into the ``atls`` command line by :func:`register`.

Nothing of the rl extra is imported to register them (SB3, torch, pyyaml; Ray for tune), so both are
listed, and say which extra to install, on an install without it; ``atls --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys

from atls_gym.cli import non_negative_int, positive_float, positive_int
from atls_gym.extras import require_extra
from atls_gym.scenarios import SCENARIOS
from atls_gym.sensors import SENSOR_PRESETS

from . import ALGOS

__all__ = ["register", "train_main", "tune_main"]


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--algo", required=True, type=str.lower, choices=sorted(ALGOS), help="algorithm")
    p.add_argument("--scenario", default=None, choices=tuple(SCENARIOS),
                   help="scenario to train on (default: the file's env_kwargs, else paper)")
    p.add_argument("--sensors", default=None, choices=tuple(SENSOR_PRESETS),
                   help="sensors preset of the env (default: the file's env_kwargs, else paper)")
    p.add_argument("--config", default=None, metavar="YAML",
                   help="rl-zoo3 hyper-parameter file (default: rl_agents/hyperparams/ALGO.yml)")
    p.add_argument("--hyperparams", "-params", nargs="+", default=[], metavar="KEY:VALUE",
                   help="override hyper-parameters, rl-zoo3 style: learning_rate:1e-3 "
                        "'policy_kwargs:dict(net_arch=[64])'")
    p.add_argument("--action-repeat", type=positive_int, default=None, metavar="K",
                   help="hold each action for K control steps (1: off; default: the file's)")
    p.add_argument("--curriculum", action=argparse.BooleanOptionalAction, default=None,
                   help="calm-to-scenario curriculum on or off (default: the file's)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed of the run (and of the training envs)")
    p.add_argument("--eval-episodes", type=positive_int, default=None,
                   help="episodes per evaluation (default: train 20, tune 5)")
    p.add_argument("--eval-freq", type=positive_int, default=None,
                   help="timesteps between evaluations (default: train 20000, tune a quarter of --timesteps)")
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads per process")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``train`` and ``tune`` to the ``atls`` command line."""
    p = subparsers.add_parser("train", help="train an RL agent (SB3 SAC, TD3, PPO or TQC) on TrailerLoading-v0 "
                                            "[needs the rl extra]",
                              description="Train an SB3 agent from an rl-zoo3 hyper-parameter file. Writes "
                                          "model.zip, vecnormalize.pkl and config.yml (the resolved settings) "
                                          "to --out. Timesteps count agent decisions (K control steps of 0.1 s "
                                          "with action repeat K); SB3's ep_len_mean counts control steps. Needs "
                                          'the rl extra: pip install "atls-gym[rl]".')
    _common(p)
    p.add_argument("--timesteps", type=positive_int, default=None,
                   help="training timesteps (agent decisions; default: the file's)")
    p.add_argument("--n-envs", type=positive_int, default=None, help="parallel envs (default: the file's)")
    p.add_argument("--vec", "--vec-env", dest="vec_env", choices=("auto", "native", "dummy", "subproc"),
                   default="auto",
                   help="training envs: native = the batched env, N boats in one kernel call (auto for PPO); "
                        "dummy/subproc = SB3's vector envs of single envs (auto for the others: subproc when "
                        "--n-envs > 1)")
    p.add_argument("--resume", action="store_true",
                   help="go on from the latest checkpoint in --out (same hyper-parameters as its config.yml)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--tensorboard", action="store_true", help="write TensorBoard logs to OUT/tb")
    p.add_argument("--checkpoint-freq", type=non_negative_int, default=50_000,
                   help="timesteps between checkpoints (0: none)")
    p.add_argument("--eval-seed", type=non_negative_int, default=10_000, help="seed of the evaluation env")
    p.add_argument("--no-progress-bar", dest="progress_bar", action="store_false", help="no progress bar")
    p.add_argument("--bc-teacher", choices=("mpc",), default=None,
                   help="warm start: behaviour cloning from the planner's demonstrations")
    p.add_argument("--bc-episodes", type=positive_int, default=20, help="teacher episodes to collect")
    p.add_argument("--bc-demos", default=None, metavar="NPZ", help="use saved demonstrations instead of collecting")
    p.add_argument("--bc-epochs", type=positive_int, default=20, help="behaviour-cloning epochs")
    p.add_argument("--bc-scenario", default=None, choices=tuple(SCENARIOS),
                   help="scenario of the teacher's episodes (default: --scenario)")
    p.add_argument("--bc-dagger-rounds", type=non_negative_int, default=0, metavar="N",
                   help="DAgger rounds after cloning: the clone drives, the planner labels its states")
    p.add_argument("--bc-dagger-episodes", type=positive_int, default=20,
                   help="episodes the clone drives per DAgger round")
    p.add_argument("--bc-workers", type=positive_int, default=1,
                   help="processes for the teacher's and the clone's episodes")
    p.add_argument("--verbose", type=non_negative_int, default=1, help="SB3's verbosity (0: quiet)")
    p.set_defaults(func=train_main)

    t = subparsers.add_parser("tune", help="hyper-parameter sweep on Ray Tune [needs the rl and cluster extras]",
                              description="Search the hyper-parameters of an rl-zoo3 file with Ray Tune, stopping "
                                          "poor trials early (ASHA). Writes best_config.yml and trials.csv to --out. "
                                          "Refuses a --timesteps below the algorithm's first update. Needs the rl "
                                          'and cluster extras: pip install "atls-gym[rl,cluster]".')
    _common(t)
    t.add_argument("--out", required=True, help="output directory (Ray's results go under it too)")
    t.add_argument("--space", default=None, metavar="YAML",
                   help="search space: {param: {loguniform|uniform|randint: [lo, hi]} or {choice: [...]}}; "
                        "default: around the file's values")
    t.add_argument("--samples", type=positive_int, default=8, help="trials")
    t.add_argument("--timesteps", type=positive_int, default=50_000, help="timesteps per trial (agent decisions)")
    t.add_argument("--metric", choices=("mean_reward", "success_rate"), default="mean_reward",
                   help="what ASHA and the best trial go by")
    t.add_argument("--cpus", type=positive_int, default=None, help="CPUs for a local Ray (default: all)")
    t.add_argument("--cpus-per-trial", type=positive_float, default=1.0, help="CPUs Ray reserves per trial")
    t.add_argument("--concurrent", type=positive_int, default=None, help="trials at once (default: as CPUs allow)")
    t.add_argument("--address", default=None, help="a running Ray cluster to join (e.g. auto)")
    t.set_defaults(func=tune_main)


def train_main(args: argparse.Namespace) -> int:
    """``atls train``."""
    require_extra("rl", "atls train")
    from .config import parse_overrides
    from .train import BCOptions, train

    bc = None
    if args.bc_teacher or args.bc_demos:
        bc = BCOptions(teacher=args.bc_teacher or "mpc", episodes=args.bc_episodes, demos=args.bc_demos,
                       epochs=args.bc_epochs, scenario=args.bc_scenario, dagger_rounds=args.bc_dagger_rounds,
                       dagger_episodes=args.bc_dagger_episodes, workers=args.bc_workers)
    extra = {k: v for k, v in (("eval_episodes", args.eval_episodes), ("eval_freq", args.eval_freq)) if v is not None}
    result = train(args.algo, args.out, config=args.config, overrides=parse_overrides(args.hyperparams),
                   timesteps=args.timesteps, n_envs=args.n_envs, scenario=args.scenario,
                   action_repeat=args.action_repeat, curriculum=args.curriculum, sensors=args.sensors,
                   seed=args.seed, bc=bc,
                   checkpoint_freq=args.checkpoint_freq, eval_seed=args.eval_seed, tensorboard=args.tensorboard,
                   progress_bar=args.progress_bar, vec_env=args.vec_env, torch_threads=args.threads,
                   verbose=args.verbose, resume=args.resume, **extra)
    rate = "n/a" if result.eval_success_rate is None else f"{result.eval_success_rate:.0%}"
    print(f"trained {args.algo.upper()} for {result.timesteps} timesteps (agent decisions) in "
          f"{result.wall_time_s:.0f} s; "
          f"last evaluation: success {rate}; wrote {result.model_path}"
          + (f" and {result.vecnormalize_path}" if result.vecnormalize_path else ""))
    return 0


def tune_main(args: argparse.Namespace) -> int:
    """``atls tune``."""
    require_extra("rl", "atls tune")
    require_extra("cluster", "atls tune", ["ray"])
    from .config import parse_overrides
    from .tune import tune

    extra = {k: v for k, v in (("eval_episodes", args.eval_episodes), ("eval_freq", args.eval_freq)) if v is not None}
    summary = tune(args.algo, args.out, config=args.config, space=args.space,
                   overrides=parse_overrides(args.hyperparams), num_samples=args.samples, timesteps=args.timesteps,
                   scenario=args.scenario, action_repeat=args.action_repeat, curriculum=args.curriculum,
                   sensors=args.sensors, seed=args.seed, metric=args.metric, cpus=args.cpus, cpus_per_trial=args.cpus_per_trial,
                   max_concurrent=args.concurrent, address=args.address, torch_threads=args.threads, **extra)
    print(f"best of {summary.trials} trials: {summary.metric} {summary.best_value:.3g} with {summary.best_params}")
    print(f"wrote {summary.best_config} and {summary.table}")
    return 0


if __name__ == "__main__":  # pragma: no cover - `python -m rl_agents.cli train ...`
    from atls_gym.cli import ArgumentParser, run

    parser = ArgumentParser(prog="python -m rl_agents.cli")
    register(parser.add_subparsers(dest="command", required=True))
    sys.exit(run(parser))
