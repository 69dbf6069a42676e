"""End-to-end PPO training throughput: the native batched env against SB3's vector envs of single envs.

    python benchmarks/rl_throughput.py [--n-envs 128 256] [--updates 2] [--vec native dummy subproc]

One run, the same PPO settings for every vector env (those of ``rl_agents/hyperparams/ppo_calm_truth.yml``:
``n_steps`` 128, batch 2048, 5 epochs, net [128, 128], VecNormalize on observations and rewards, one torch
thread), on ``calm`` with the true state. For each vector env and ``n_envs``: one PPO update is run first
(compiles, warms up the allocator; not counted), then ``--updates`` more are timed. Reported per row:

* training steps/s end to end (env steps of all boats / wall time of ``model.learn``);
* the share of that wall time spent in the env (``step_async`` + ``step_wait`` of the raw vector env,
  under VecNormalize and VecMonitor), in VecNormalize + VecMonitor, in the rest of the rollout (the policy's
  forward pass, the rollout buffer, callbacks, SB3's per-step bookkeeping), and in the update
  (``PPO.train``: the gradient epochs).

Targets (issue 24): native >= 3x DummyVecEnv at 128 envs; the env's share of the native run <= 10 %.
``SubprocVecEnv`` starts one forked process per env (the compiled kernel is inherited); on a 2-core machine
those processes compete with the learner for the same cores.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

CONFIG = Path(__file__).resolve().parent.parent / "rl_agents" / "hyperparams" / "ppo_calm_truth.yml"


class _Timer:
    """Accumulated wall time of the calls it wraps."""

    def __init__(self) -> None:
        self.total = 0.0

    def wrap(self, fn: Any) -> Any:
        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.total += time.perf_counter() - start
        return timed


def _build(vec: str, n_envs: int, env_kwargs: dict[str, Any], seed: int) -> tuple[Any, Any]:
    """(the raw vector env, the env PPO gets: VecNormalize over VecMonitor over it)."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from rl_agents.config import make_vec_env
    from rl_agents.vec import BatchedVecEnv

    if vec == "native":
        raw = BatchedVecEnv(n_envs, env_kwargs)
        raw.seed(seed)
        monitored = VecMonitor(raw, info_keywords=("is_success",))
    else:
        monitored = make_vec_env(n_envs, seed, env_kwargs, None, vec)   # Monitor-wrapped single envs
        raw = monitored
    return raw, VecNormalize(monitored, gamma=0.99)


def measure(vec: str, n_envs: int, updates: int, seed: int = 0) -> dict[str, float]:
    """Time ``updates`` PPO updates (after one untimed) with ``vec`` envs: rates and shares of wall time."""
    import torch
    from stable_baselines3 import PPO

    from rl_agents.config import load_hyperparams, resolve

    res = resolve(load_hyperparams("ppo", CONFIG))
    kwargs = {k: v for k, v in res.model_kwargs.items()}
    torch.set_num_threads(1)
    raw, env = _build(vec, n_envs, res.env_kwargs, seed)
    env_timer, norm_timer, train_timer = _Timer(), _Timer(), _Timer()
    # Instance attributes shadow the methods: the env's own time, then VecNormalize's and VecMonitor's
    # (their step minus the env's), then the gradient epochs.
    raw.step_async = env_timer.wrap(raw.step_async)
    raw.step_wait = env_timer.wrap(raw.step_wait)
    env.step = norm_timer.wrap(env.step)
    model = PPO(env=env, seed=seed, device="cpu", verbose=0, **kwargs)
    model.train = train_timer.wrap(model.train)
    per_update = model.n_steps * n_envs
    try:
        model.learn(per_update, progress_bar=False)      # warm-up (kernel compile, first allocations)
        for t in (env_timer, norm_timer, train_timer):
            t.total = 0.0
        start = time.perf_counter()
        model.learn(per_update * updates, reset_num_timesteps=False, progress_bar=False)
        wall = time.perf_counter() - start
    finally:
        env.close()
    steps = per_update * updates
    rollout = wall - train_timer.total
    return {"steps_per_s": steps / wall, "wall_s": wall, "env": env_timer.total / wall,
            "wrappers": (norm_timer.total - env_timer.total) / wall,
            "policy_and_bookkeeping": (rollout - norm_timer.total) / wall, "update": train_timer.total / wall}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-envs", type=int, nargs="+", default=[128, 256])
    parser.add_argument("--updates", type=int, default=2, help="timed PPO updates per row (after one untimed)")
    parser.add_argument("--vec", nargs="+", choices=("native", "dummy", "subproc"),
                        default=["native", "dummy", "subproc"])
    args = parser.parse_args(argv)
    print(f"PPO as {CONFIG.name}; {args.updates} timed updates of n_steps 128 x n_envs; {os.cpu_count()} cores")
    print(f"{'vec env':<8} {'n_envs':>6} {'steps/s':>9} {'wall s':>7} {'env':>6} {'VecNorm+Mon':>11} "
          f"{'policy+SB3':>10} {'update':>7}")
    rates: dict[tuple[str, int], float] = {}
    for n in args.n_envs:
        for vec in args.vec:
            r = measure(vec, n, args.updates)
            rates[vec, n] = r["steps_per_s"]
            print(f"{vec:<8} {n:>6} {r['steps_per_s']:>9.0f} {r['wall_s']:>7.1f} {r['env']:>6.1%} "
                  f"{r['wrappers']:>11.1%} {r['policy_and_bookkeeping']:>10.1%} {r['update']:>7.1%}", flush=True)
    for n in args.n_envs:
        for other in ("dummy", "subproc"):
            if ("native", n) in rates and (other, n) in rates:
                print(f"native / {other} at {n} envs: {rates['native', n] / rates[other, n]:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
