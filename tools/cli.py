"""The ``broach`` command: one subcommand per module in :data:`COMMAND_MODULES`.

Each module has ``register(subparsers)``, which adds its parser and sets ``handler`` to a
function ``(args, console) -> exit code``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from rich.console import Console

COMMAND_MODULES = (
    "tools.bench_cmd",
    "tools.compare_cmd",
    "tools.emulate_cmd",
    "tools.control_cmd",
    "tools.dashboard",
    "tools.replay",
    "tools.decode",
    "tools.plot",
    "tools.busload_cmd",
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
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``broach``; returns the exit code."""
    args = build_parser().parse_args(argv)
    code: int = args.handler(args, Console())
    return code


if __name__ == "__main__":
    sys.exit(main())
