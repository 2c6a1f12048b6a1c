"""The ``broach`` command: one subcommand per module in :data:`COMMAND_MODULES`.

Each module has ``register(subparsers)``, which adds its parser and sets ``handler`` to a
function ``(args, console) -> exit code``. A handler returns its code or raises
:class:`~tools.args.CommandError` / :class:`~tools.args.UsageError` (exit 2, named), lets
a :class:`~rig.errors.RigError` through (exit 2, named, as a CommandError) or raises
KeyboardInterrupt (exit 130); :mod:`tools.args` lists the codes.

Standard output that is not a terminal (a log, a pipe, CI) gets a console wide enough that
no table is cut; a terminal gets its own width.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import threading
from collections.abc import Sequence
from contextlib import AbstractContextManager, nullcontext
from typing import Final

from rich.console import Console

from rig.errors import RigError
from tools.args import (
    EXIT_INTERRUPTED,
    EXIT_USAGE,
    CommandError,
    UsageError,
    sigterm_as_interrupt,
)

COMMAND_MODULES = (
    "tools.bench_cmd",
    "tools.compare_cmd",
    "tools.session.emulate_cmd",
    "tools.control_cmd",
    "tools.dashboard.command",
    "tools.bus.replay",
    "tools.bus.decode",
    "tools.plot",
    "tools.bus.busload_cmd",
    "tools.tune_cmd",
    "tools.study_cmd",
    "tools.report_cmd",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``broach`` and its subcommands."""
    parser = argparse.ArgumentParser(
        prog="broach",
        description="Servo broaching machine: emulated CANopen drives, firmware and bench.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    for command_parser in sub.choices.values():
        command_parser.set_defaults(command_parser=command_parser)
    return parser


LOG_WIDTH_COLUMNS: Final = 400
"""Console width when standard output is not a terminal: wider than any table printed."""


SCREEN_COMMANDS: Final = frozenset({"dashboard"})
"""Commands that draw a screen of the terminal's size rather than print lines and tables."""


def output_console(command: str = "") -> Console:
    """The console of a command: the terminal's width, or :data:`LOG_WIDTH_COLUMNS` wide
    when standard output is not a terminal (rich would cut tables to 80 columns)."""
    console = Console()
    if console.is_terminal or command in SCREEN_COMMANDS:
        return console
    return Console(width=LOG_WIDTH_COLUMNS)


def _sigterm_as_interrupt() -> AbstractContextManager[None]:
    """SIGTERM stops a command as Ctrl-C does (exit 130), where Python delivers signals."""
    if threading.current_thread() is threading.main_thread():
        return sigterm_as_interrupt()
    return nullcontext()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``broach``; returns the exit code (see :mod:`tools.args`)."""
    args, unknown = build_parser().parse_known_args(argv)
    command_parser: argparse.ArgumentParser = args.command_parser
    if unknown:  # named by the command's own parser, under its usage line
        command_parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    try:
        with _sigterm_as_interrupt():
            code: int = args.handler(args, output_console(args.command))
    except UsageError as exc:
        command_parser.print_usage(sys.stderr)
        print(f"{command_parser.prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (CommandError, RigError) as exc:  # a run's output stopped, a file unreadable
        print(f"{command_parser.prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{command_parser.prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return code


if __name__ == "__main__":
    sys.exit(main())
