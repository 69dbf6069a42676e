"""``atls sysid``: simulate the identification maneuvers, and fit a boat parameter file to maneuver logs.

    atls sysid maneuvers --out DIR [--seed S] [--params FILE] [--set paper|short] [--noise-scale K] [--calm]
                         [--helm-delay S]
    atls sysid fit LOGS... --out boat.toml [--params FILE] [--name NAME] [--window S] [--fix NAME[=VALUE]]
                   [--helm-delay S] [--no-checks] [--truth FILE]

``LOGS`` are CSV files in the log format of :mod:`atls_gym.sysid.log_format`, or directories of them.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from typing import Any

from ..params import PREMIER_INTRIGUE, BoatParams
from .fit import FitOptions, fit_logs, format_report, write_boat_toml
from .log_format import read_logs
from .maneuvers import CALM, MANEUVER_SETS, SensorNoise, WindConditions, simulate_maneuvers, write_maneuvers

__all__ = ["register"]


def _boat(path: str | None) -> BoatParams:
    return PREMIER_INTRIGUE if path is None else BoatParams.from_toml(path)


def _check_out(path: str, directory: bool) -> None:
    """Refuse an --out that cannot be written before the minutes of simulating or fitting, not after."""
    path = os.fspath(path)
    if directory:
        if os.path.exists(path) and not os.path.isdir(path):
            raise ValueError(f"--out {path!r} exists and is not a directory")
    else:
        parent = os.path.dirname(os.path.abspath(path))
        if os.path.isdir(path) or not os.path.isdir(parent):
            raise ValueError(f"--out {path!r}: " + ("is a directory" if os.path.isdir(path)
                                                      else f"its directory {parent!r} does not exist"))


def _maneuvers(args: argparse.Namespace) -> int:
    params = _boat(args.params)
    if not (math.isfinite(args.noise_scale) and args.noise_scale >= 0):
        raise ValueError(f"--noise-scale must be a number >= 0, got {args.noise_scale!r}")
    _check_out(args.out, directory=True)
    programme = MANEUVER_SETS[args.set]()
    logs = simulate_maneuvers(programme, params, SensorNoise().scaled(args.noise_scale),
                              CALM if args.calm else WindConditions(), seed=args.seed, helm_delay=args.helm_delay)
    paths = write_maneuvers(args.out, logs)
    minutes = sum(log.duration for log in logs) / 60
    print(f"wrote {len(paths)} logs ({minutes:.1f} min of maneuvers, boat {params.name!r}, seed {args.seed}) "
          f"to {os.fspath(args.out)}")
    for path, log in zip(paths, logs):
        print(f"  {os.path.basename(path):<28} {log.duration:6.1f} s  {log.meta.get('kind', '')}")
    return 0


def _fixed(specs: list[str], base: BoatParams) -> dict[str, float]:
    """``NAME`` (hold at the base boat's value) or ``NAME=VALUE`` -> {name: value}."""
    fixed = {}
    for spec in specs:
        name, _, value = spec.partition("=")
        name = name.strip()
        if not hasattr(base, name):
            raise ValueError(f"--fix {spec!r}: unknown coefficient {name!r}")
        try:
            fixed[name] = float(value) if value else float(getattr(base, name))
        except ValueError:
            raise ValueError(f"--fix {spec!r}: {value!r} is not a number") from None
        if not math.isfinite(fixed[name]):
            raise ValueError(f"--fix {spec!r}: the value must be finite")
    return fixed


def _fit(args: argparse.Namespace) -> int:
    base = _boat(args.params)
    truth = _boat(args.truth) if args.truth else None
    fixed = _fixed(args.fix, base)
    _check_out(args.out, directory=False)
    logs = read_logs(args.logs)
    result = fit_logs(logs, base, FitOptions(window=args.window), name=args.name, fixed=fixed,
                      helm_delay=args.helm_delay, checks=not args.no_checks)
    if result.params is None:   # the coefficients for the user to see, no boat file for the simulator
        print(format_report(result, truth))
        raise ValueError(result.params_error)
    write_boat_toml(args.out, result)   # first: the fit is kept whatever the report does
    print(format_report(result, truth))
    print(f"\nwrote {os.fspath(args.out)}")
    return 0


def register(subparsers: Any) -> None:
    """Add ``sysid`` with its ``maneuvers`` and ``fit`` subcommands to the ``atls`` parser."""
    from ..cli import RawDescriptionHelpFormatter, non_negative_int, positive_float

    parser = subparsers.add_parser("sysid", help="system identification: maneuver logs in, a boat file out",
                                   description=__doc__, formatter_class=RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="sysid_command", metavar="SUBCOMMAND", required=True)

    man = sub.add_parser("maneuvers", help="simulate the identification maneuvers and write their logs",
                         description="Fly the paper's maneuver set (straight runs, steady turns, zigzags; ahead "
                                     "and astern) with sensor noise and light gusty wind, and write one CSV log "
                                     "per maneuver.")
    man.add_argument("--out", required=True, help="directory for the CSV logs (created if needed)")
    man.add_argument("--seed", type=non_negative_int, default=0, help="random seed (headings, wind, noise)")
    man.add_argument("--params", metavar="FILE", help="boat TOML to simulate (default: the paper's boat)")
    man.add_argument("--set", choices=sorted(MANEUVER_SETS), default="paper",
                     help="maneuver programme: paper (9.9 min) or short (4 min)")
    man.add_argument("--noise-scale", type=float, default=1.0,
                     help="multiply every sensor noise level by this (0 = perfect sensors)")
    man.add_argument("--calm", action="store_true", help="no wind")
    man.add_argument("--helm-delay", type=float, default=0.0, metavar="S",
                     help="log the helm channels (n_rpm, alpha_rad) S seconds late against the motion, as a "
                          "logger on two clocks does; default 0")
    man.set_defaults(func=_maneuvers)

    fit = sub.add_parser("fit", help="identify the boat's coefficients from maneuver logs",
                         description="Fit m11..m33, X_u..N_|r|r to maneuver logs (CSV files or directories) "
                                     "and write a boat TOML that BoatParams.from_toml loads.")
    fit.add_argument("logs", nargs="+", metavar="LOGS", help="CSV logs, or directories of them")
    fit.add_argument("--out", required=True, metavar="FILE", help="boat TOML to write")
    fit.add_argument("--params", metavar="FILE",
                     help="base boat TOML: propulsion, lever arms and windage, taken as known (default: the "
                          "paper's boat)")
    fit.add_argument("--name", help="name of the identified boat (default: '<base name> (identified)')")
    fit.add_argument("--window", type=positive_float, default=FitOptions().window,
                     help="derivative/smoothing window [s]")
    fit.add_argument("--fix", action="append", default=[], metavar="NAME[=VALUE]",
                     help="hold a coefficient instead of fitting it, at VALUE or the base boat's value (e.g. "
                          "--fix m23=0: m23 is not identifiable from maneuvers); repeatable")
    fit.add_argument("--helm-delay", type=float, default=None, metavar="S",
                     help="how late the helm channels are logged against the motion [s] (0: time-aligned), held "
                          "instead of fitted; default: fitted, with its standard error")
    fit.add_argument("--no-checks", action="store_true",
                     help="skip the unit and convention checks of the logs (velocities against the track, yaw "
                          "rate against the heading, angle ranges, the wind's convention)")
    fit.add_argument("--truth", metavar="FILE", help="a boat TOML to compare with (for simulated logs)")
    fit.set_defaults(func=_fit)


if __name__ == "__main__":  # pragma: no cover
    from ..cli import main

    sys.exit(main(["sysid", *sys.argv[1:]]))
