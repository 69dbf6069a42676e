"""Success of the MPC agent over seeded episodes of ``scenario="paper"`` (sensor noise and gusts on).

Reports: loaded on the first attempt (no bail), loaded with bail-and-retry, failure reasons, and the
anemometer-off ablation (the paper: a miss of about 2 m) with the lateral miss of the bow at the trailer.
Rates with Wilson 95 % intervals. Targets (issue #3): >= 95 % first attempt, >= 99 % with retries.

    python benchmarks/mpc_success.py --episodes 200            # the issue's figure (long: ~1 h on 2 cores)
    python benchmarks/mpc_success.py --episodes 20 --ablation-episodes 10
    python benchmarks/mpc_success.py --episodes 20 --ablation-episodes 0 --localization truth  # planner only
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time

import gymnasium as gym
import numpy as np
from scipy.stats import binomtest

import atls_gym  # noqa: F401
from mpc_agent import MPCAgent, run_episode


def wilson(k: int, n: int) -> tuple[float, float]:
    if n == 0:
        return (float("nan"), float("nan"))
    ci = binomtest(k, n).proportion_ci(method="wilson")
    return (float(ci.low), float(ci.high))


def run(episodes: int, scenario: str, seed0: int, options: dict | None, localization: str = "kf",
        **agent_kw) -> dict:
    env = gym.make("TrailerLoading-v0", scenario=scenario, localization=localization)
    agent = MPCAgent(env, **agent_kw)
    rows = []
    t0 = time.perf_counter()
    for i in range(episodes):
        r = run_episode(env, agent, seed=seed0 + i, options=options, record=False)
        rows.append({k: r[k] for k in ("seed", "success", "first_attempt_success", "bails", "failure_reason",
                                       "miss", "steps", "solve_time_median", "solver_failures")})
        print(f"  seed {seed0 + i}: {'loaded' if r['success'] else r['failure_reason']}, bails {r['bails']}, "
              f"miss {r['miss']:.2f} m", file=sys.stderr, flush=True)
    n = len(rows)
    first = sum(r["first_attempt_success"] for r in rows)
    total = sum(r["success"] for r in rows)
    misses = np.array([r["miss"] for r in rows])
    return {"episodes": n, "first_attempt": first / n, "first_attempt_ci95": wilson(first, n),
            "with_retries": total / n, "with_retries_ci95": wilson(total, n),
            "failure_reasons": dict(collections.Counter(r["failure_reason"] for r in rows if not r["success"])),
            "bails_total": int(sum(r["bails"] for r in rows)),
            "miss_mean_m": float(np.mean(misses)), "miss_median_m": float(np.median(misses)),
            "solver_failures": int(sum(r["solver_failures"] for r in rows)),
            "wall_s": time.perf_counter() - t0, "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--ablation-episodes", type=int, default=None, help="default: same as --episodes")
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--localization", default="kf", choices=("kf", "raw", "truth"),
                    help="the env's state estimate: 'truth' isolates the planner's own limits from the sensors'")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    main_res = run(args.episodes, args.scenario, args.seed, None, args.localization)
    n_abl = args.episodes if args.ablation_episodes is None else args.ablation_episodes
    abl = run(n_abl, args.scenario, args.seed, {"anemometer": False}, args.localization) if n_abl > 0 else None
    out = {"scenario": args.scenario, "localization": args.localization, "anemometer_on": main_res, "anemometer_off": abl}
    summary = {k: v for k, v in main_res.items() if k != "rows"}
    print(json.dumps({"anemometer_on": summary,
                      "anemometer_off": None if abl is None else {k: v for k, v in abl.items() if k != "rows"}},
                     indent=2))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
