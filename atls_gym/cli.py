"""The ``atls`` command line: one console script, a subcommand per pipeline stage.

Each package contributes its subcommands through a ``register(subparsers)`` function in the modules
listed in :data:`SUBCOMMAND_MODULES`; a module that is not installed (an optional part) is skipped.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from typing import Sequence

__all__ = ["main", "build_parser", "SUBCOMMAND_MODULES"]

SUBCOMMAND_MODULES = (
    "atls_gym.demo",          # demo
    "atls_gym.evaluation.cli",  # evaluate, reproduce
    "atls_gym.sysid.cli",     # sysid
    "rl_agents.cli",          # train, tune
    "hardware.cli",           # replay, mabx-sim, drive
)


def _available(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:  # the parent package is absent
        return False


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="atls", description="ATLS-Gym: automated trailer loading for boats")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in SUBCOMMAND_MODULES:
        if _available(module):
            importlib.import_module(module).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``atls`` console script; returns the process exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as exc:  # bad user input or an unwritable path: a message, no traceback
        print(f"atls {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
