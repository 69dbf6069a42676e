"""Accuracy of ``atls sysid`` on simulated maneuvers (issue #7 targets), and the MPC with the identified boat.

For each seed: fly the paper's maneuver programme (<= 10 min) with the default sensor noise and light
gusty wind, write the logs as CSV and read them back (the path a real log takes), fit, and compare with
the true boat. Prints per-coefficient relative errors and standard errors, the verdicts (every damping
coefficient within 5 %, every inertia term within 10 %; m23 shown separately, as it is not identifiable
to that precision), the maneuver minutes and the fit wall time.

With ``--mpc-episodes N`` it then runs the MPC agent on N seeded episodes of ``scenario="paper"`` twice,
planning with the true boat and with the boat identified from the first seed (the env always simulates
the true boat), and prints both success rates with Wilson 95 % intervals.

With ``--helm-delay D[,D...]`` it runs a sweep instead: the helm channels logged D seconds late (as
when the helm and the INS are on different clocks), each seed flown once per delay, and fitted twice:
with the delay fitted (the default of ``atls sysid fit``) and taken as aligned (``--helm-delay 0``, the
fit before the delay was a parameter). It prints the delay's estimate (error, standard error) and
every coefficient's rms and worst error both ways, with the verdicts.

With ``--crb`` it also prints the Cramer-Rao bound of each coefficient for the programme (the first
seed's wind): the smallest standard error any unbiased estimator can reach from these maneuvers, by
finite differences of the simulated logs over the 14 coefficients, with the default sensor noise taken
as white and the helm and wind known exactly (optimistic). Two bounds: from the velocities and yaw rate
(the signals the fit uses) and from every logged state (adding the position and heading tracks, which
an output-error fit of a perfect model could exploit over whole maneuvers).

    python benchmarks/sysid_accuracy.py                       # 10 seeds, ~1-2 min on 2 cores
    python benchmarks/sysid_accuracy.py --seeds 3 --mpc-episodes 10
    python benchmarks/sysid_accuracy.py --seeds 1 --crb       # + ~2 min for the bound
    python benchmarks/sysid_accuracy.py --helm-delay 0,0.02,0.05,0.1 --seeds 5   # ~2 min
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np
from scipy.special import erf

from dataclasses import replace

from atls_gym.params import PREMIER_INTRIGUE, BoatParams
from atls_gym.sysid.fit import DAMPING, INERTIA, PARAM_NAMES, fit_logs, format_report, write_boat_toml
from atls_gym.sysid.log_format import read_logs
from atls_gym.sysid.maneuvers import (CALM, MANEUVER_SETS, SensorNoise, WindConditions, simulate_maneuvers,
                                     write_maneuvers)

DAMPING_TARGET = 0.05
INERTIA_TARGET = 0.10


def run_seed(seed: int, programme: str, noise_scale: float, out_dir: str) -> dict:
    t0 = time.perf_counter()
    logs = simulate_maneuvers(MANEUVER_SETS[programme](), PREMIER_INTRIGUE, SensorNoise().scaled(noise_scale),
                              WindConditions(), seed=seed)
    sim_s = time.perf_counter() - t0
    write_maneuvers(out_dir, logs)
    t1 = time.perf_counter()
    read = read_logs([out_dir])
    t2 = time.perf_counter()
    result = fit_logs(read)
    t3 = time.perf_counter()
    return {"seed": seed, "result": result, "minutes": sum(log.duration for log in read) / 60.0,
            "sim_s": sim_s, "read_s": t2 - t1, "fit_s": t3 - t2}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=10, help="number of independent trials (default 10)")
    ap.add_argument("--seed0", type=int, default=100, help="first seed (default 100)")
    ap.add_argument("--set", choices=sorted(MANEUVER_SETS), default="paper")
    ap.add_argument("--noise-scale", type=float, default=1.0)
    ap.add_argument("--mpc-episodes", type=int, default=0, help="MPC campaign episodes per boat file (0: skip)")
    ap.add_argument("--mpc-seed0", type=int, default=0)
    ap.add_argument("--boat-out", default=None, help="also write the boat identified from the first seed here")
    ap.add_argument("--crb", action="store_true", help="also print the Cramer-Rao bound of the programme")
    ap.add_argument("--helm-delay", metavar="D[,D...]", default=None,
                    help="instead: sweep these helm delays [s], fitting with the delay fitted and not fitted")
    args = ap.parse_args(argv)
    if args.helm_delay is not None:
        try:
            delays = [float(x) for x in args.helm_delay.split(",")]
        except ValueError:
            ap.error(f"--helm-delay: {args.helm_delay!r} is not a comma-separated list of seconds")
        return delay_sweep(delays, args.seeds, args.seed0, args.set, args.noise_scale)

    truth = PREMIER_INTRIGUE
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.seeds):
            runs.append(run_seed(args.seed0 + k, args.set, args.noise_scale, os.path.join(tmp, f"s{k}")))
            r = runs[-1]
            print(f"seed {r['seed']}: {r['minutes']:.2f} min of maneuvers; simulate {r['sim_s']:.1f} s, read CSV "
                  f"{r['read_s']:.2f} s, fit {r['fit_s']:.3f} s", file=sys.stderr, flush=True)

    print(f"# sysid accuracy: programme {args.set!r}, sensor noise x{args.noise_scale:g} (SensorNoise defaults), "
          f"light gusty wind, {args.seeds} seeds from {args.seed0}")
    print(format_report(runs[0]["result"], truth))
    print()
    errors = np.array([[(r["result"].coefficients[c].value - getattr(truth, c)) / abs(getattr(truth, c))
                        for c in PARAM_NAMES] for r in runs])
    ses = np.array([[r["result"].coefficients[c].std_error / abs(getattr(truth, c)) for c in PARAM_NAMES]
                    for r in runs])
    head = f"{'coef':<5} {'target':>6}  " + " ".join(f"{r['seed']:>7}" for r in runs)
    print("relative error [%] per seed")
    print(head + f"  {'max|err|':>8} {'rms':>6} {'mean SE':>7} {'pass':>5}")
    for j, c in enumerate(PARAM_NAMES):
        target = DAMPING_TARGET if c in DAMPING else INERTIA_TARGET
        e = errors[:, j]
        passed = int(np.sum(np.abs(e) <= target))
        print(f"{c:<5} {100 * target:>5.0f}%  " + " ".join(f"{100 * x:>+7.2f}" for x in e)
              + f"  {100 * np.max(np.abs(e)):>8.2f} {100 * np.sqrt(np.mean(e ** 2)):>6.2f}"
              f" {100 * np.mean(ses[:, j]):>7.2f} {passed:>2}/{len(runs)}")
    d_idx = [PARAM_NAMES.index(c) for c in DAMPING]
    i_idx = [PARAM_NAMES.index(c) for c in INERTIA if c != "m23"]
    damping_ok = np.all(np.abs(errors[:, d_idx]) <= DAMPING_TARGET, axis=1)
    inertia_ok = np.all(np.abs(errors[:, i_idx]) <= INERTIA_TARGET, axis=1)
    m23_ok = np.abs(errors[:, PARAM_NAMES.index("m23")]) <= INERTIA_TARGET
    z = np.abs(errors) / ses
    minutes = max(r["minutes"] for r in runs)
    fit_times = np.array([r["fit_s"] for r in runs])
    read_times = np.array([r["read_s"] for r in runs])
    print()
    print(f"maneuver duration: {minutes:.2f} min per trial (limit 10)")
    print(f"fit wall time: median {np.median(fit_times):.3f} s, max {fit_times.max():.3f} s (limit 1 s); "
          f"reading the CSV logs: median {np.median(read_times):.2f} s")
    print(f"VERDICT damping within 5 %:                {int(damping_ok.sum())}/{len(runs)} trials "
          f"({'PASS' if damping_ok.all() else 'FAIL'})")
    print(f"VERDICT inertia within 10 % (without m23): {int(inertia_ok.sum())}/{len(runs)} trials "
          f"({'PASS' if inertia_ok.all() else 'FAIL'})")
    print(f"VERDICT m23 within 10 %:                   {int(m23_ok.sum())}/{len(runs)} trials "
          f"({'PASS' if m23_ok.all() else 'FAIL'}; not identifiable: mean standard error "
          f"{100 * np.mean(ses[:, PARAM_NAMES.index('m23')]):.0f} % of Table I's value)")
    print(f"VERDICT fit under 1 s:                     {'PASS' if fit_times.max() < 1.0 else 'FAIL'}")
    print(f"standard errors: |error| / SE median {np.median(z):.2f}, 95th percentile {np.percentile(z, 95):.2f} "
          f"(about 0.67 and 1.96 if calibrated)")
    delay = np.array([r["result"].helm_delay.value for r in runs])
    delay_se = np.array([r["result"].helm_delay.std_error for r in runs])
    print(f"helm delay (logs aligned, fitted): mean {1e3 * delay.mean():+.1f} ms, rms "
          f"{1e3 * np.sqrt(np.mean(delay ** 2)):.1f} ms, max |error| {1e3 * np.max(np.abs(delay)):.1f} ms; mean "
          f"standard error {1e3 * delay_se.mean():.1f} ms")

    # What the errors mean for behaviour: the true and the identified boat fly the same helm commands.
    quiet = SensorNoise().scaled(0.0)
    true_logs = simulate_maneuvers(MANEUVER_SETS[args.set](), truth, quiet, CALM, seed=0)
    id_logs = simulate_maneuvers(MANEUVER_SETS[args.set](), runs[0]["result"].params, quiet, CALM, seed=0)
    diff = {c: np.sqrt(np.mean(np.concatenate([getattr(a, c) - getattr(b, c)
                                                for a, b in zip(true_logs, id_logs)]) ** 2)) for c in ("u", "v", "r")}
    span = {c: np.sqrt(np.mean(np.concatenate([getattr(a, c) for a in true_logs]) ** 2)) for c in ("u", "v", "r")}
    print(f"boat of seed {runs[0]['seed']} vs true boat, same helm, calm, {minutes:.1f} min: rms difference "
          + ", ".join(f"{c} {diff[c]:.3g} ({100 * diff[c] / span[c]:.1f} % of rms {c})" for c in ("u", "v", "r")))

    if args.crb:
        cramer_rao(args.set, args.seed0, {c: float(np.mean(ses[:, j])) for j, c in enumerate(PARAM_NAMES)})

    boat_path = args.boat_out
    if args.mpc_episodes > 0 or boat_path:
        tmpdir = tempfile.mkdtemp()
        boat_path = boat_path or os.path.join(tmpdir, "identified.toml")
        write_boat_toml(boat_path, runs[0]["result"])
        print(f"\nboat identified from seed {runs[0]['seed']} written to {boat_path}")
    if args.mpc_episodes > 0:
        mpc_campaign(args.mpc_episodes, args.mpc_seed0, BoatParams.from_toml(boat_path))
    return 0


def delay_sweep(delays: list[float], seeds: int, seed0: int, programme: str, noise_scale: float) -> int:
    """Coefficient errors with the helm logged late by each delay, the delay fitted and taken as aligned."""
    truth = PREMIER_INTRIGUE
    modes = ("fitted", "aligned")
    errors = {(d, m): [] for d in delays for m in modes}
    estimates = {d: [] for d in delays}
    t0 = time.perf_counter()
    for d in delays:
        for k in range(seeds):
            logs = simulate_maneuvers(MANEUVER_SETS[programme](), truth, SensorNoise().scaled(noise_scale),
                                      WindConditions(), seed=seed0 + k, helm_delay=d)
            for mode in modes:
                result = fit_logs(logs, helm_delay=None if mode == "fitted" else 0.0)
                errors[(d, mode)].append([(result.coefficients[c].value - getattr(truth, c)) / abs(getattr(truth, c))
                                          for c in PARAM_NAMES])
                if mode == "fitted":
                    estimates[d].append((result.helm_delay.value, result.helm_delay.std_error))
            print(f"delay {1e3 * d:g} ms, seed {seed0 + k}: fitted {1e3 * estimates[d][-1][0]:+.1f} +- "
                  f"{1e3 * estimates[d][-1][1]:.1f} ms ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    print(f"# helm delay sweep: programme {programme!r}, sensor noise x{noise_scale:g}, light gusty wind, {seeds} "
          f"seeds from {seed0}; the helm channels logged late by each delay")
    print(f"{'true delay':<12} {'fitted: mean err':>16} {'rms err':>8} {'max|err|':>9} {'mean SE':>8} "
          f"{'|err|/SE med':>12}")
    for d in delays:
        e = np.array(estimates[d])
        err = e[:, 0] - d
        print(f"{1e3 * d:>9.0f} ms {1e3 * err.mean():>+13.1f} ms {1e3 * np.sqrt(np.mean(err ** 2)):>5.1f} ms "
              f"{1e3 * np.max(np.abs(err)):>6.1f} ms {1e3 * e[:, 1].mean():>5.1f} ms "
              f"{np.median(np.abs(err) / e[:, 1]):>12.2f}")
    print("\ncoefficient errors [%]: rms over seeds (worst |error| in brackets), delay fitted / taken as aligned")
    print(f"{'coef':<5} {'target':>6}  " + "  ".join(f"{f'{1e3 * d:g} ms ' + m:>17}" for d in delays for m in modes))
    for j, c in enumerate(PARAM_NAMES):
        target = DAMPING_TARGET if c in DAMPING else INERTIA_TARGET
        cells = []
        for d in delays:
            for m in modes:
                e = np.array(errors[(d, m)])[:, j]
                cells.append(f"{100 * np.sqrt(np.mean(e ** 2)):.1f} ({100 * np.max(np.abs(e)):.1f})")
        print(f"{c:<5} {100 * target:>5.0f}%  " + "  ".join(f"{x:>17}" for x in cells))
    d_idx = [PARAM_NAMES.index(c) for c in DAMPING]
    i_idx = [PARAM_NAMES.index(c) for c in INERTIA if c != "m23"]
    print()
    for d in delays:
        verdicts = []
        for m in modes:
            e = np.abs(np.array(errors[(d, m)]))
            ok_d = int(np.sum(np.all(e[:, d_idx] <= DAMPING_TARGET, axis=1)))
            ok_i = int(np.sum(np.all(e[:, i_idx] <= INERTIA_TARGET, axis=1)))
            verdicts.append(f"{m}: damping within 5 % {ok_d}/{seeds}, inertia (without m23) within 10 % {ok_i}/{seeds}")
        print(f"VERDICT delay {1e3 * d:g} ms: " + "; ".join(verdicts))
    return 0


def cramer_rao(programme: str, seed: int, fit_se: dict[str, float]) -> None:
    """Print the Cramer-Rao bound of each coefficient (relative, %) for ``programme`` flown with ``seed``."""
    noise = SensorNoise()
    sigma = np.array([noise.position, noise.position, noise.heading, noise.velocity, noise.velocity,
                      noise.yaw_rate])

    def states(params: BoatParams) -> np.ndarray:   # noise-free logs: the wind and helm depend on the seed only
        logs = simulate_maneuvers(MANEUVER_SETS[programme](), params, SensorNoise().scaled(0.0), WindConditions(),
                                  seed=seed)
        return np.concatenate([np.column_stack([g.x, g.y, np.unwrap(g.psi), g.u, g.v, g.r]) for g in logs])

    truth = PREMIER_INTRIGUE
    sens = []   # d(logged state / sigma) / d(coefficient / |truth|), samples x 6, per coefficient
    for c in PARAM_NAMES:
        value = getattr(truth, c)
        step = 1e-3 * abs(value) if c != "m23" else 2.0   # (m23 is small: a larger step, still linear)
        diff = states(replace(truth, **{c: value + step})) - states(replace(truth, **{c: value - step}))
        sens.append(diff / (2.0 * step) * abs(value) / sigma)
    bounds = {}
    for label, cols in (("velocities", slice(3, 6)), ("all states", slice(0, 6))):
        a = np.stack([s[:, cols].ravel() for s in sens], axis=1)
        bounds[label] = np.sqrt(np.diag(np.linalg.inv(a.T @ a)))
    print(f"\n# Cramer-Rao bound, programme {programme!r}, wind of seed {seed}: relative standard error [%]")
    print(f"{'coef':<5} {'fit SE':>7} {'CRB vel':>8} {'CRB all':>8}   P(within target) for an efficient estimator")
    for j, c in enumerate(PARAM_NAMES):
        target = DAMPING_TARGET if c in DAMPING else INERTIA_TARGET
        p_vel, p_all = (erf(target / (np.sqrt(2.0) * bounds[k][j])) for k in ("velocities", "all states"))
        print(f"{c:<5} {100 * fit_se[c]:>7.2f} {100 * bounds['velocities'][j]:>8.2f} {100 * bounds['all states'][j]:>8.2f}"
              f"   {p_vel:.2f} (velocities), {p_all:.2f} (all states)")


def mpc_campaign(episodes: int, seed0: int, identified: BoatParams) -> None:
    """Success of the MPC planning with the true and with the identified boat, on the same seeds."""
    try:
        import gymnasium as gym
        from scipy.stats import binomtest

        import atls_gym  # noqa: F401
        from mpc_agent import MPCAgent, run_episode
    except ImportError as exc:  # pragma: no cover - the MPC is another package of the repo
        print(f"MPC campaign skipped: {exc}")
        return
    print(f"\n# MPC campaign: scenario 'paper', seeds {seed0}..{seed0 + episodes - 1}; the env simulates the true "
          f"boat, the planner uses the boat file named")
    for label, params in (("true (Table I)", PREMIER_INTRIGUE), ("identified", identified)):
        env = gym.make("TrailerLoading-v0", scenario="paper")
        agent = MPCAgent(env, params=params)
        wins, first, t0 = 0, 0, time.perf_counter()
        for i in range(episodes):
            r = run_episode(env, agent, seed=seed0 + i, record=False)
            wins += bool(r["success"])
            first += bool(r["first_attempt_success"])
            print(f"  {label}: seed {seed0 + i}: {'loaded' if r['success'] else r['failure_reason']}, "
                  f"miss {r['miss']:.2f} m", file=sys.stderr, flush=True)
        env.close()
        ci = binomtest(wins, episodes).proportion_ci(method="wilson")
        print(f"{label:<15} loaded {wins}/{episodes} = {100 * wins / episodes:.0f} % (Wilson 95 % "
              f"{100 * ci.low:.0f}-{100 * ci.high:.0f} %), first attempt {first}/{episodes}; "
              f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    sys.exit(main())
