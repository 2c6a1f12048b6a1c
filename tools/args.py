"""Argument types shared by the ``broach`` subcommands: each names what was wrong.

Exit codes, the same in every command (:func:`tools.cli.main` applies them):

- :data:`EXIT_OK` (0): done, or stopped as asked (``--duration``; Ctrl-C for the commands that
  run until stopped: ``emulate``, ``dashboard``);
- :data:`EXIT_FAULT` (1): the run had a fault, or a check failed (``report``);
- :data:`EXIT_USAGE` (2): a bad option, file or key, or a bus that cannot be opened; the message
  is ``broach <command>: error: ...`` on standard error (with the usage line for options);
- :data:`EXIT_INTERRUPTED` (130): interrupted by Ctrl-C or SIGTERM before the end.

Errors the handlers raise instead of returning a code::

    CommandError        exit 2, "broach <command>: error: <message>"
     +-- UsageError     the same, after the command's usage line
"""

from __future__ import annotations

import argparse
import math
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Final

from controller_fw.config import FirmwareConfig
from controller_fw.config_file import load_config
from dbc import MachineDescription, load_machine
from dbc.machine_file import variant
from tools.errors import ToolError

LOG_FORMATS: Final = {"log": (".log",), "blf": (".blf",), "asc": (".asc",),
                      "both": (".log", ".blf"), "all": (".log", ".blf", ".asc")}
"""``--log-format`` choices: the CAN log files they write (candump, Vector BLF, Vector ASC)."""

EXIT_OK: Final = 0
EXIT_FAULT: Final = 1
EXIT_USAGE: Final = 2
EXIT_INTERRUPTED: Final = 130


class CommandError(ToolError):
    """The command cannot run as asked (a file, a key, a bus): it exits 2 naming why."""


class UsageError(CommandError):
    """An option value the command refuses: it exits 2 naming it, after its usage line."""


def positive_float(name: str, high: float | None = None) -> Callable[[str], float]:
    """A parser of a finite number > 0 (and <= ``high``), named ``name`` in errors."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(value) or value <= 0 or (high is not None and value > high):
            bound = f" and at most {high:g}" if high is not None else ""
            raise argparse.ArgumentTypeError(f"{name} must be > 0{bound}, got {text}")
        return value

    parse.__name__ = name
    return parse


def number_in_range(name: str, low: float, high: float) -> Callable[[str], float]:
    """A parser of a finite number in ``low..high``, named ``name`` in errors."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (math.isfinite(value) and low <= value <= high):
            raise argparse.ArgumentTypeError(f"{name} must be {low:g}..{high:g}, got {text}")
        return value

    parse.__name__ = name
    return parse


def int_in_range(name: str, low: int, high: int) -> Callable[[str], int]:
    """A parser of a whole number in ``low..high`` (decimal), named ``name`` in errors."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name} must be a whole number, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{name} must be {low}..{high}, got {text}")
        return value

    parse.__name__ = name
    return parse


def positive_int(name: str, high: int) -> Callable[[str], int]:
    """A parser of a whole number in ``1..high``, named ``name`` in errors."""
    return int_in_range(name, 1, high)


def rpdo_deadline_ms(text: str) -> int:
    """An RPDO deadline (event timer 0x1400:5): whole milliseconds, 1..65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"rpdo-deadline-ms must be a whole number of ms, got {text!r}") from None
    if not 1 <= value <= 0xFFFF:
        raise argparse.ArgumentTypeError(f"rpdo-deadline-ms must be 1..65535, got {text}")
    return value


sync_loss_factor = number_in_range("sync-loss-factor", 1.5, 1000.0)
"""``--sync-loss-factor``: the drives' SYNC-loss detection in cycle periods."""

max_overruns = positive_int("max-overruns", 1_000_000)
"""``--max-overruns``: missed deadlines in a row that fault the firmware."""

feedback_loss_cycles = positive_int("feedback-loss-cycles", 1_000_000)
"""``--feedback-loss-cycles``: cycles without a drive's cyclic TPDO that stop the machine."""

firmware_cpu = int_in_range("firmware-cpu", 0, 4095)
"""``--firmware-cpu``: the CPU a real-time session gives its firmware (Linux numbers CPUs
0..4095 by default)."""

LOOP_WAIT_MAX_US: Final = 10_000
"""The longest wait in a control cycle: the longest SYNC period (``bus.sync_period_us``)."""

spin_us = int_in_range("spin-us", 0, LOOP_WAIT_MAX_US)
"""``--spin-us``: busy-wait before each deadline, µs."""

tpdo_wait_us = int_in_range("tpdo-wait-us", 0, LOOP_WAIT_MAX_US)
"""``--tpdo-wait-us``: the latest cycle() after SYNC when TPDOs are missing, µs."""

tpdo_spin_us = int_in_range("tpdo-spin-us", 0, LOOP_WAIT_MAX_US)
"""``--tpdo-spin-us``: poll for the TPDOs without sleeping this long after SYNC, µs."""


def seed(text: str) -> int:
    """A seed: an integer in 0..2**63-1 (decimal or 0x hex)."""
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed must be an integer, got {text!r}") from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"seed must be in 0..2**63-1, got {text}")
    return value


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block SIGTERM raises KeyboardInterrupt, so a command stops as on Ctrl-C."""

    def interrupt(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


STROKE_MAX_MM = 5000.0
SPEED_MAX_MM_S = 1000.0


def add_machine_options(parser: argparse.ArgumentParser, variants: bool = True) -> None:
    """``--machine`` (and with ``variants`` the stroke options that vary it)."""
    parser.add_argument("--machine", type=Path, default=None, metavar="FILE",
                        help="machine description, TOML (default: the paper's machine, "
                        "dbc/machine.toml)")
    if not variants:
        return
    parser.add_argument("--stroke-only", action="store_true",
                        help="the cutting axis's stroke alone (no other axis, no clamp)")
    parser.add_argument("--stroke-mm", type=positive_float("stroke-mm", STROKE_MAX_MM),
                        default=None, help="the cutting stroke, mm (default: the machine's)")
    parser.add_argument("--cut-speed", type=positive_float("cut-speed", SPEED_MAX_MM_S),
                        default=None, metavar="MM_S",
                        help="cutting speed, mm/s (default: the machine's)")
    parser.add_argument("--return-speed", type=positive_float("return-speed", SPEED_MAX_MM_S),
                        default=None, metavar="MM_S",
                        help="return speed, mm/s (default: the machine's)")


def metres(value_mm: float | None) -> float | None:
    """An optional length in mm as metres (None stays None: keep the machine's)."""
    return None if value_mm is None else value_mm / 1e3


def machine_from_args(args: argparse.Namespace) -> MachineDescription:
    """The machine the options describe: ``--machine`` and its variants.

    Raises:
        DescriptionError: the file is unreadable or wrong, or a variant is impossible.
    """
    machine = load_machine(args.machine)
    if not hasattr(args, "stroke_only"):
        return machine
    return variant(machine, stroke_only=args.stroke_only, stroke_m=metres(args.stroke_mm),
                   cut_speed_m_s=metres(args.cut_speed),
                   return_speed_m_s=metres(args.return_speed))


def add_config_option(parser: argparse.ArgumentParser) -> None:
    """``--config``: the firmware configuration file."""
    parser.add_argument("--config", type=Path, default=None, metavar="FILE",
                        help="firmware configuration, TOML (default: the built-in one)")


def config_from_args(args: argparse.Namespace) -> FirmwareConfig:
    """The firmware configuration of ``--config`` (or the defaults).

    Raises:
        ConfigError: the file is unreadable or wrong.
    """
    if args.config is None:
        return FirmwareConfig()
    return load_config(args.config)
