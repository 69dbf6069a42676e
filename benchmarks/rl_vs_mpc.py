"""Trained RL agents against the MPC planner on the same seeded episodes: the numbers of rl_vs_mpc.md.

    python benchmarks/rl_vs_mpc.py --agent mpc --agent sac:runs/sac_s0 --agent sac:runs/sac_s1 \\
        --agent bc=sac:runs/clone_s0 --episodes 200 --scenario paper --out results/rl_vs_mpc

Every agent plays episodes ``first_seed .. first_seed + episodes - 1`` of the scenario (the same starts,
winds and gusts for all). Per episode it records the outcome and the wall time of every ``predict`` call;
results go to ``OUT/LABEL.jsonl`` one line per episode, and a rerun skips the episodes already there (so a
long MPC run can be resumed). It prints a Markdown table: success rate with its Wilson 95 % interval, the
interquartile mean of the success rate across the training seeds of each algorithm, and the wall time of
``predict``: the mean per control step (an action-repeating agent decides on one call in k and returns
the held action on the others) and the median and 99th percentile per decision (the median over episodes
of each episode's value).
"""

from __future__ import annotations

import argparse
import json
import re
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import atls_gym  # noqa: F401 - registers the env
from atls_gym import ENV_ID


def make_agent(spec: str, env: gym.Env) -> tuple[str, Any]:
    """(group, agent) for ``mpc`` or ``ALGO:PATH``; the group pools the training seeds of one algorithm."""
    if spec == "mpc":
        from mpc_agent import MPCAgent

        return "mpc", MPCAgent(env)
    from rl_agents import load_agent

    return spec.partition(":")[0].lower(), load_agent(spec, env)


def run_episode(env: gym.Env, agent: Any, seed: int) -> dict[str, Any]:
    """One episode; the outcome and the per-call ``predict`` wall times."""
    obs, _ = env.reset(seed=seed)
    agent.reset()
    times: list[float] = []
    done = False
    while not done:
        t0 = time.perf_counter()
        action, _ = agent.predict(obs, deterministic=True)
        times.append(time.perf_counter() - t0)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    t = np.asarray(times)
    # An action-repeating RLAgent decides on calls 0, k, 2k, ... and returns the held action otherwise.
    decisions = t[::int(getattr(agent, "action_repeat", 1))]
    return {"seed": seed, "success": bool(info["is_success"]),
            "failure_reason": info.get("failure_reason", "timeout" if truncated else None), "steps": int(t.size),
            "compute_sum_s": float(t.sum()), "decision_median_s": float(np.median(decisions)),
            "decision_p99_s": float(np.percentile(decisions, 99))}


def wilson(k: int, n: int) -> tuple[float, float]:
    """Wilson 95 % interval of a success rate (DESIGN.md section 5)."""
    from scipy.stats import binomtest

    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)


def iqm(values: list[float]) -> float:
    """Interquartile mean: the mean of the middle 50 % (all values when fewer than 4)."""
    from scipy.stats import trim_mean

    return float(trim_mean(np.asarray(values, dtype=float), 0.25))


_WORKER: dict[str, Any] = {}


def _init_worker(spec: str, scenario: str, threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    env = gym.make(ENV_ID, scenario=scenario)
    _WORKER.update(env=env, agent=make_agent(spec, env)[1])


def _run_seed(seed: int) -> dict[str, Any]:
    return run_episode(_WORKER["env"], _WORKER["agent"], seed)


def evaluate(spec: str, scenario: str, seeds: list[int], out: Path, workers: int = 1,
             threads: int = 1) -> tuple[str, str, list[dict[str, Any]]]:
    """Play ``seeds`` with ``spec`` (``workers`` processes, each its own env and agent); resumable."""
    group, _, spec = spec.partition("=") if "=" in spec.partition(":")[0] else ("", "", spec)
    group = group or ("mpc" if spec == "mpc" else spec.partition(":")[0].lower())
    path = out / (re.sub(r"[^A-Za-z0-9._-]+", "_", spec).strip("_") + ".jsonl")
    done: dict[int, dict[str, Any]] = {}
    if path.exists():
        for line in path.read_text().splitlines():
            row = json.loads(line)
            done[row["seed"]] = row
    todo = [s for s in seeds if s not in done]
    with open(path, "a", encoding="utf-8") as fh:
        def keep(row: dict[str, Any]) -> None:
            done[row["seed"]] = row
            fh.write(json.dumps(row) + "\n")
            fh.flush()

        if workers <= 1:
            _init_worker(spec, scenario, threads)
            for seed in todo:
                keep(_run_seed(seed))
            _WORKER.pop("env").close()
        elif todo:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            ctx = mp.get_context("spawn")  # each worker compiles its own kernels and builds its own agent
            with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                     initargs=(spec, scenario, threads)) as pool:
                for row in pool.map(_run_seed, todo):
                    keep(row)
    return spec, group, [done[s] for s in seeds]


def table(results: list[tuple[str, str, list[dict[str, Any]]]]) -> str:
    lines = ["| agent | episodes | success | Wilson 95 % CI | failures | compute / control step (mean) "
             "| per decision (median) | per decision (p99) |", "|---|---|---|---|---|---|---|---|"]
    by_group: dict[str, list[float]] = defaultdict(list)
    for label, group, rows in results:
        n, k = len(rows), sum(r["success"] for r in rows)
        lo, hi = wilson(k, n)
        steps = sum(r["steps"] for r in rows)
        mean_ms = 1e3 * sum(r["compute_sum_s"] for r in rows) / max(steps, 1)
        med_ms = 1e3 * float(np.median([r["decision_median_s"] for r in rows]))
        p99_ms = 1e3 * float(np.median([r["decision_p99_s"] for r in rows]))
        failures: dict[str, int] = defaultdict(int)
        for r in rows:
            if not r["success"]:
                failures[str(r["failure_reason"])] += 1
        fail = ", ".join(f"{k_} {v}" for k_, v in sorted(failures.items(), key=lambda kv: -kv[1])) or "-"
        lines.append(f"| {label} | {n} | {k / n:.1%} | {lo:.1%} - {hi:.1%} | {fail} | {mean_ms:.3f} ms "
                     f"| {med_ms:.3f} ms | {p99_ms:.3f} ms |")
        by_group[group].append(k / n)
    lines.append("")
    lines.append("| algorithm | training seeds | IQM of success rate |")
    lines.append("|---|---|---|")
    for group, rates in by_group.items():
        lines.append(f"| {group} | {len(rates)} | {iqm(rates):.1%} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agent", action="append", required=True,
                        help="mpc or [GROUP=]ALGO:PATH (repeat; GROUP pools runs for the IQM, default ALGO)")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--out", default="results/rl_vs_mpc")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the per-step compute is single-core)")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes per agent (compute is then measured with that many episodes at once)")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    results = []
    for spec in args.agent:
        start = time.perf_counter()
        results.append(evaluate(spec, args.scenario, seeds, out, args.workers, args.threads))
        print(f"{spec}: {time.perf_counter() - start:.0f} s", flush=True)
    text = table(results)
    (out / "table.md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
