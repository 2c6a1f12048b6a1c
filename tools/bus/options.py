"""CAN buses from command-line options: python-can's own options, and the run's start time.

Buses are opened with python-can's own command-line options (:func:`can.cli.add_bus_arguments`):
``--interface``, ``--channel``, ``--bitrate``, ``--bus-kwargs``; what is not given comes from
``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE`` or python-can's configuration file, as for
every python-can program. Reading and writing logs and run folders is :mod:`rig.log_io`'s.
"""

from __future__ import annotations

import argparse
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import can
from can.cli import add_bus_arguments, create_bus_from_namespace

from rig.host_state import session_queue_depth
from rig.log_io import whole_ms
from tools.errors import ToolError

DEFAULT_BITRATE_BIT_S = 1_000_000  # the contract's bitrate (DBC comment, DESIGN §4)


class BusOpenError(ToolError):
    """The bus the options describe cannot be opened."""


def add_bus_options(parser: argparse.ArgumentParser) -> None:
    """Add python-can's bus options (``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``...)."""
    add_bus_arguments(parser)


def describe_bus(args: argparse.Namespace) -> str:
    """``interface:channel`` of the options, as given or as python-can's configuration has it."""
    config = bus_config(args)
    return f"{config.get('interface', '?')}:{config.get('channel', '?')}"


def bus_config(args: argparse.Namespace) -> dict[str, Any]:
    """The bus configuration python-can resolves from the options, environment and config file."""
    given = {key: getattr(args, key) for key in ("interface", "channel", "bitrate")
             if getattr(args, key, None) is not None}
    try:
        return dict(can.util.load_config(config=given))
    except (can.CanError, ValueError, NotImplementedError):
        return given


def bitrate_bit_s(args: argparse.Namespace) -> int:
    """The bitrate of the options or configuration; the contract's 1 Mbit/s when none is set."""
    value = bus_config(args).get("bitrate")
    try:
        return int(value) if value else DEFAULT_BITRATE_BIT_S
    except (TypeError, ValueError):
        return DEFAULT_BITRATE_BIT_S


def open_bus(args: argparse.Namespace, **kwargs: Any) -> can.BusABC:
    """Open the bus the options describe.

    Raises:
        BusOpenError: It cannot be opened; the message names the interface, channel and cause.
    """
    if not bus_config(args).get("interface"):
        raise BusOpenError("no CAN interface given: pass -i/--interface and -c/--channel, or set "
                           "CAN_INTERFACE and CAN_CHANNEL (or python-can's configuration file)")
    try:
        bus: can.BusABC = create_bus_from_namespace(args, **kwargs)
    except argparse.ArgumentError as exc:
        cause = exc.__cause__ or exc
        raise BusOpenError(f"cannot open the CAN bus {describe_bus(args)}: {cause}") from cause
    except Exception as exc:  # interfaces raise their own error types
        raise BusOpenError(f"cannot open the CAN bus {describe_bus(args)}: {exc}") from exc
    return bus


def open_session_bus(args: argparse.Namespace, command: str) -> can.BusABC:
    """Open the bus of ``broach <command>``, a process that takes part in a 1 kHz session:
    :func:`open_bus` inside :func:`rig.host_state.session_queue_depth` (on ``unixcan`` its
    socket gets the receive queue a session needs).

    Raises:
        BusOpenError: as :func:`open_bus`.
    """
    with session_queue_depth(bus_config(args).get("interface"), f"broach {command}"):
        return open_bus(args)


def start_time_arg(text: str) -> datetime:
    """An ISO 8601 time (``2026-01-01T08:00:00+01:00``; without an offset: UTC), to whole ms.

    Raises:
        argparse.ArgumentTypeError: not an ISO 8601 time.
    """
    try:
        when = datetime.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not an ISO 8601 time: {text!r} (e.g. 2026-01-01T08:00:00Z)") from None
    return whole_ms(when if when.tzinfo is not None else when.replace(tzinfo=UTC))


def out_dir_arg(text: str) -> Path:
    """``--out``: a run folder; the empty string is refused (it would mean the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("out must name a run folder, got ''")
    return Path(text)
