"""``atls mabx-sim``, ``atls replay`` and ``atls drive``: the hardware subcommands.

Registered by :mod:`atls_gym.cli` through :func:`register`. Heavy imports (OpenCV, the env, the agent)
happen inside the commands, so ``atls --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

from atls_gym.cli import ArgumentParser, non_negative_int, positive_float, positive_int, run
from atls_gym.scenarios import SCENARIOS

__all__ = ["register", "main", "check_output_file"]


def check_output_file(path: str | None, option: str) -> None:
    """Refuse an output file that cannot be created (missing directory, a directory) before a port opens."""
    if path is None:
        return
    parent = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise ValueError(f"{option} {path!r} is a directory")
    if not os.path.isdir(parent):
        raise ValueError(f"{option} {path!r}: its directory {parent!r} does not exist")


def register(sub: Any) -> None:
    """Add the hardware subcommands to the ``atls`` subparsers."""
    p = sub.add_parser("mabx-sim", help="simulate the MABx behind a pty (prints the pty path first)",
                       description="Run the receiving side of hardware/PROTOCOL.md behind a new pty. The first "
                                   "line of stdout is the pty path; then one JSON event per line goes to --log "
                                   "(or stdout); the events and their fields are in PROTOCOL.md section 11. "
                                   "Stops on SIGINT/SIGTERM.")
    p.add_argument("--log", metavar="FILE.jsonl", help="write events here instead of stdout")
    p.add_argument("--calibration", metavar="TOML", help="joystick calibration whose windows the MABx enforces "
                                                         "(default: the packaged placeholder)")
    p.add_argument("--command-timeout-ms", type=positive_float, default=250.0,
                   help="neutral after this long without a valid command")
    p.add_argument("--command-lost-ms", type=positive_float, default=1500.0,
                   help="failsafe after this long in COMMAND_TIMEOUT while armed")
    p.add_argument("--link-timeout-ms", type=positive_float, default=1500.0,
                   help="failsafe after this long without a valid frame")
    p.add_argument("--max-latency-ms", type=positive_float, default=250.0, help="reject frames held longer than this")
    p.set_defaults(func=_mabx_sim)

    p = sub.add_parser("replay", help="replay a recorded episode to the MABx with its original timing",
                       description="Validate FILE (from `atls evaluate --record`) completely, then arm the MABx "
                                   "and send each step at its recorded time (never faster; late steps dropped, "
                                   "not bursted). SIGINT/SIGTERM send an e-stop and neutral before exiting.")
    p.add_argument("file", metavar="FILE", help="recorded episode (atls-episode JSON Lines)")
    p.add_argument("--port", help="pyserial URL or device of the MABx link (/dev/ttyUSB0, a pty path, loop://)")
    p.add_argument("--dry-run", action="store_true", help="print what would be sent (JSON lines); open no port")
    p.add_argument("--calibration", metavar="TOML", help="joystick calibration (default: packaged placeholder)")
    p.add_argument("--log", metavar="FILE.mcap", help="MCAP log of every frame and state change")
    p.add_argument("--reset", action="store_true", help="clear a latched FAILSAFE/ESTOP before arming")
    p.add_argument("--baud", type=positive_int, default=115200, help="line rate")
    p.set_defaults(func=_replay)

    p = sub.add_parser("drive", help="live drive: sensors, localization, agent, MABx link",
                       description="Run an agent on the boat: NMEA GNSS/heading and anemometer, AprilTag pose "
                                   "from the camera, the localization estimate, the agent, the safe link. With "
                                   "--sim the sensors and the boat come from the env, against `atls mabx-sim`.")
    p.add_argument("--agent", required=True, help="'mpc' (mpc_agent.MPCAgent), 'ALGO:PATH' (a model saved by "
                                                  "atls train, ALGO one of sac, td3, ppo, tqc) or 'module:attr', a "
                                                  "class or factory taking the env, with predict(obs) -> (action, "
                                                  "state)")
    p.add_argument("--port", required=True, help="pyserial URL or device of the MABx link")
    p.add_argument("--gnss", help="GNSS/INS NMEA port (GGA/RMC/HDT); required without --sim")
    p.add_argument("--wind", help="anemometer NMEA port (MWV); required without --sim")
    p.add_argument("--camera", type=int, help="OpenCV camera index of the bow camera (AprilTag)")
    p.add_argument("--site", metavar="TOML", help="trailer position and camera/tag geometry (see "
                                                  "hardware/site_example.toml); required without --sim")
    p.add_argument("--sim", action="store_true", help="sensors and boat from the env (TrailerLoading-v0)")
    p.add_argument("--scenario", default="calm", choices=tuple(SCENARIOS),
                   help="env scenario (also the agent's boat/trailer)")
    p.add_argument("--estimator", metavar="MODULE:CLASS", help="live localization, called with (site, params) "
                                                               "(default: the env's Kalman filter, "
                                                               "atls_gym.localization)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="env seed with --sim")
    p.add_argument("--options", metavar="JSON", help="env reset options with --sim, e.g. "
                                                     "'{\"initial_pose\": [-30, 0, 0]}'")
    p.add_argument("--max-steps", type=positive_int, default=2000, help="stop after this many control steps")
    p.add_argument("--calibration", metavar="TOML", help="joystick calibration (default: packaged placeholder)")
    p.add_argument("--log", metavar="FILE.mcap", help="MCAP log of every frame and state change")
    p.add_argument("--reset", action="store_true", help="clear a latched FAILSAFE/ESTOP before arming")
    p.add_argument("--baud", type=positive_int, default=115200, help="line rate")
    p.set_defaults(func=_drive)


def main(argv: list[str] | None = None) -> int:
    """``python -m hardware COMMAND ...``: the same subcommands without the rest of ``atls``.

    Same contract as :func:`atls_gym.cli.main` (one-line errors, exit status 2); it only skips importing the
    other packages' subcommands, which takes seconds on a loaded machine.
    """
    parser = ArgumentParser(prog="python -m hardware", description="ATLS hardware link commands")
    register(parser.add_subparsers(dest="command", metavar="COMMAND", required=True))
    return run(parser, argv)


def _mabx_sim(args: argparse.Namespace) -> int:
    from .calibration import load_calibration
    from .mabx_sim import MabxConfig, MabxCore, serve_pty

    check_output_file(args.log, "--log")
    cal = load_calibration(args.calibration)
    config = MabxConfig(command_timeout_s=args.command_timeout_ms / 1000.0,
                        command_lost_s=args.command_lost_ms / 1000.0,
                        link_timeout_s=args.link_timeout_ms / 1000.0, max_latency_ms=args.max_latency_ms)
    import time

    core = MabxCore(cal, config, now=time.monotonic())
    if args.log:
        try:
            out = open(args.log, "w", encoding="utf-8")
        except OSError as exc:
            raise ValueError(f"cannot create event log {args.log!r}: {exc}") from exc
        with out:
            return serve_pty(core, out)
    return serve_pty(core, sys.stdout)


def _replay(args: argparse.Namespace) -> int:
    from atls_gym.record import read_episode

    from .calibration import load_calibration
    from .replay import check_replayable, plan, replay

    ep = read_episode(args.file)          # the whole file is validated before any port is touched
    check_replayable(ep, args.file)
    cal = load_calibration(args.calibration)
    if args.dry_run:
        for row in plan(ep, cal):
            print(json.dumps(row))
        return 0
    if not args.port:
        raise ValueError("--port is required (or use --dry-run)")
    check_output_file(args.log, "--log")
    return _with_link(args, cal, lambda link: _print_summary(replay(ep, link, allow_reset=args.reset).summary()))


def _print_summary(summary: dict[str, Any]) -> int:
    print(json.dumps(summary), flush=True)
    return 0


def _with_link(args: argparse.Namespace, cal: Any, body: Any) -> int:
    """Open the port, the MCAP log and the link; e-stop on signals; always close cleanly."""
    from .link import Link
    from .mcap_log import McapLog
    from .transport import SerialTransport, TransportError

    try:
        transport = SerialTransport(args.port, baudrate=args.baud)
    except TransportError as exc:
        raise ValueError(str(exc)) from None
    log = McapLog(args.log) if args.log else None
    link = Link(transport, cal, log=log)
    restore = link.install_signal_handlers()
    try:
        return int(body(link))
    except BaseException as exc:
        if not link.estopped and not isinstance(exc, SystemExit):
            # Anything unexpected: leave the boat in neutral before reporting.
            try:
                link.send_neutral()
            except Exception:
                link.estop(reason=3)
        raise
    finally:
        restore()
        link.close()
        if log is not None:
            log.close()


def _drive(args: argparse.Namespace) -> int:
    from .calibration import load_calibration
    from .drive import check_args, run_drive

    check_args(args)                      # before any port is opened
    cal = load_calibration(args.calibration)
    return _with_link(args, cal, lambda link: run_drive(args, link))
