"""CAN logs and buses for the tools: read any python-can log, open a bus from CLI options.

Logs are read with :func:`can.LogReader` (``.asc``, ``.blf``, ``.csv``, ``.db``, ``.log``,
``.mf4``, ``.trc``, and any of them gzipped), buses are opened with python-can's own command-line
options (:func:`can.cli.add_bus_arguments`): ``--interface``, ``--channel``, ``--bitrate``,
``--bus-kwargs``; what is not given comes from ``CAN_INTERFACE``, ``CAN_CHANNEL``,
``CAN_BITRATE`` or python-can's configuration file, as for every python-can program.

Logs of a run in virtual time (the lockstep bench) are written with :func:`dated_writer`: the
frames keep their times relative to the start of the run, and the log carries the date of
that start (candump: absolute timestamps; Vector ASC: the ``date`` and trigger-block header;
BLF: the start and stop time of the file header), so Vector tools do not show 1970. The same
run with the same start time gives the same bytes.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import can
from can.cli import add_bus_arguments, create_bus_from_namespace
from can.io.asc import ASCWriter
from can.io.blf import BLFWriter
from can.io.canutils import CanutilsLogWriter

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


def whole_ms(when: datetime) -> datetime:
    """``when`` cut to whole milliseconds (the resolution of a BLF or ASC header's date)."""
    return when.replace(microsecond=when.microsecond // 1000 * 1000)


def wall_start_time() -> datetime:
    """Now, in the local time zone, to whole milliseconds: the start of a run not given one."""
    return whole_ms(datetime.now().astimezone())


class _DatedCandump(CanutilsLogWriter):
    """candump ``-l`` format with absolute timestamps: the run's start plus each frame's time."""

    def __init__(self, path: Path, start_s: float) -> None:
        super().__init__(path)
        self.start_s = start_s

    def on_message_received(self, msg: can.Message) -> None:
        relative_s = msg.timestamp
        msg.timestamp = self.start_s + relative_s  # restored: other listeners get it unchanged
        try:
            super().on_message_received(msg)
        finally:
            msg.timestamp = relative_s


class _DatedAsc(ASCWriter):
    """Vector ASC whose ``date`` and trigger-block header say the run's start (milliseconds
    in three digits, as CANoe reads them: ``08:15:30.050``, not ``08:15:30.50``)."""

    def __init__(self, path: Path, start: datetime) -> None:
        self.start = start  # read by the header written in ASCWriter.__init__
        super().__init__(path)

    def _format_header_datetime(self, dt: datetime) -> str:
        start = self.start
        return start.strftime(f"%a %b %d %H:%M:%S.{start.microsecond // 1000:03d} %Y")


class _DatedBlf(BLFWriter):
    """Vector BLF: object times relative to the run's start, the header dated with it."""

    def __init__(self, path: Path, start_s: float) -> None:
        super().__init__(path)
        self.start_s = start_s
        self.start_timestamp = 0.0  # objects count from the run's start, time 0

    def stop(self) -> None:
        if self.start_timestamp is not None:
            self.start_timestamp += self.start_s
            self.stop_timestamp = self.start_s + (self.stop_timestamp or 0.0)
        super().stop()


def dated_writer(path: Path, start: datetime) -> can.Listener:
    """A writer of a log whose frames' timestamps count seconds from ``start`` (an aware
    datetime): ``.log`` (candump), ``.asc`` or ``.blf`` dated with it; any other suffix as
    :class:`can.Logger` writes it (undated)."""
    suffix = Path(path).suffix.lower()
    start_s = start.timestamp()
    if suffix == ".log":
        return _DatedCandump(path, start_s)
    if suffix == ".asc":
        return _DatedAsc(path, start)
    if suffix == ".blf":
        return _DatedBlf(path, start_s)
    logger: can.Listener = can.Logger(path)
    return logger
