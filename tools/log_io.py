"""CAN logs and buses for the tools: read any python-can log, open a bus from CLI options.

Logs are read with :func:`can.LogReader` (``.asc``, ``.blf``, ``.csv``, ``.db``, ``.log``,
``.mf4``, ``.trc``, and any of them gzipped), buses are opened with python-can's own command-line
options (:func:`can.cli.add_bus_arguments`): ``--interface``, ``--channel``, ``--bitrate``,
``--bus-kwargs``; what is not given comes from ``CAN_INTERFACE``, ``CAN_CHANNEL``,
``CAN_BITRATE`` or python-can's configuration file, as for every python-can program.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
from can.cli import add_bus_arguments, create_bus_from_namespace

DEFAULT_BITRATE_BIT_S = 1_000_000  # the contract's bitrate (DBC comment, DESIGN §4)


class ToolError(Exception):
    """Root of the errors of the log, replay and dashboard tools; the message names the input."""


class LogError(ToolError):
    """A log file cannot be read."""


class BusOpenError(ToolError):
    """The bus the options describe cannot be opened."""


def readable_suffixes() -> list[str]:
    """The log suffixes python-can reads here (``.gz`` variants of them too)."""
    from can.io.player import MESSAGE_READERS

    return sorted(MESSAGE_READERS)


def read_log(path: Path) -> Iterator[can.Message]:
    """The frames of a log, in file order.

    Raises:
        LogError: The file does not exist, its format is unknown, or it is malformed;
            the message names the file (and the frame, when one is bad).
    """
    path = Path(path)
    if not path.is_file():
        raise LogError(f"no such log file: {path}")
    try:
        reader = can.LogReader(path)
    except ValueError as exc:
        if "unknown log format" in str(exc):
            raise LogError(f"{path}: {exc}; readable formats: "
                           f"{', '.join(readable_suffixes())} (or .gz of them)") from None
        raise LogError(f"{path}: malformed: {exc}") from exc
    except (OSError, ImportError) as exc:
        raise LogError(f"cannot open log {path}: {exc}") from exc
    except Exception as exc:  # readers fail on bad headers with errors of their own
        raise LogError(f"{path}: malformed: {exc!r}") from exc
    return _frames(path, reader)


def _frames(path: Path, reader: Any) -> Iterator[can.Message]:
    index = 0
    try:
        with reader:
            for index, msg in enumerate(reader):  # noqa: B007 - index names the bad frame
                yield msg
    except (ValueError, OSError, EOFError, KeyError, IndexError) as exc:
        raise LogError(f"{path}: malformed after {index} frames: {exc}") from exc
    except Exception as exc:  # readers raise struct/zlib/parse errors of their own
        raise LogError(f"{path}: malformed after {index} frames: {exc!r}") from exc


def load_log(path: Path) -> list[can.Message]:
    """Every frame of a log, in file order.

    Raises:
        LogError: As :func:`read_log`.
    """
    return list(read_log(path))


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


def plain_copy(msg: can.Message) -> can.Message:
    """A copy of a frame without its channel and direction, ready to send on another bus."""
    return can.Message(
        timestamp=msg.timestamp,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame,
        dlc=msg.dlc,
        data=bytes(msg.data),
        is_fd=msg.is_fd,
        bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
        check=False,
    )
