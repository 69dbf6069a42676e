"""The ``atls`` command line: one console script, a subcommand per pipeline stage.

Each package contributes its subcommands through a ``register(subparsers)`` function that it
registers under the entry-point group :data:`COMMAND_GROUP` (``atls.commands`` in ``pyproject.toml``); a
registration whose module is not installed is skipped. A subcommand that needs an extra is registered
all the same (its help names the extra) and fails with :class:`~atls_gym.extras.MissingExtra` when run
without it.

One error convention for every subcommand: a bad argument or option is one line on stderr,
``atls COMMAND: error: MESSAGE``, exit status 2, before any work starts and without leaving files behind.
Argparse's own errors (:class:`ArgumentParser`), the ``ValueError``/``OSError`` a command raises while it
checks its input, and a missing extra all take that form. ``--help`` shows every option's default.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points
from typing import Any, Callable, Sequence

from .extras import MissingExtra

__all__ = ["main", "build_parser", "run", "COMMAND_GROUP", "ArgumentParser", "HelpFormatter",
           "positive_int", "non_negative_int", "positive_float"]

COMMAND_GROUP = "atls.commands"
"""The entry-point group of the ``register(subparsers)`` functions that add the subcommands."""


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Adds ``(default: X)`` to each option's help, unless the help already says its default or there is
    none to say (``None``, a flag's ``False``)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        nothing = action.default is None or action.default is False or action.default == argparse.SUPPRESS \
            or (isinstance(action.default, list) and not action.default)
        if "default" in text or not action.option_strings or nothing:
            return text
        return text + " (default: %(default)s)"


class RawDescriptionHelpFormatter(argparse.RawDescriptionHelpFormatter, HelpFormatter):
    """:class:`HelpFormatter` that keeps a description's line breaks."""


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` with the one-line error (no usage block) and :class:`HelpFormatter`.

    Sub-parsers made with ``add_subparsers().add_parser`` are of this class too.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _number(kind: type, test: Callable[[Any], bool], what: str) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        if not test(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
        return value

    parse.__name__ = what   # argparse names the type in "invalid ... value" messages
    return parse


positive_int = _number(int, lambda v: v >= 1, "a positive integer")
"""An argparse ``type``: an integer >= 1."""
non_negative_int = _number(int, lambda v: v >= 0, "an integer >= 0")
"""An argparse ``type``: an integer >= 0 (seeds, counts that may be zero)."""
positive_float = _number(float, lambda v: v > 0 and v != float("inf"), "a positive number")
"""An argparse ``type``: a finite number > 0."""


def build_parser() -> argparse.ArgumentParser:
    """The ``atls`` parser with every registered subcommand (entry-point group :data:`COMMAND_GROUP`)."""
    parser = ArgumentParser(prog="atls", description="ATLS-Gym: automated trailer loading for boats")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for point in entry_points(group=COMMAND_GROUP):
        module = point.value.partition(":")[0]
        try:
            register = point.load()
        except ModuleNotFoundError as exc:   # that part is not installed; a broken one still fails loudly
            if exc.name is None or not module.startswith(exc.name):
                raise
            continue
        register(sub)
    return parser


def run(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen command (its ``func``) with the error convention of this module;
    returns the exit status (also for ``--help``, 0, and argparse's own errors, 2)."""
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:   # --help, or an error argparse has printed
        return exc.code if isinstance(exc.code, int) else 2
    name = f"atls {args.command}"
    if getattr(args, "sysid_command", None):
        name += f" {args.sysid_command}"
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError, MissingExtra) as exc:  # bad input, an unwritable path, a missing extra
        message = " ".join(str(exc).split()) or type(exc).__name__   # one line
        print(f"{name}: error: {message}", file=sys.stderr)
        return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``atls`` console script; returns the process exit status."""
    return run(build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
