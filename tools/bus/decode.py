"""``broach decode``: the signals of a CAN log, decoded through the DBC, as CSV.

Two layouts (``--format``):

- ``wide`` (default): one row per frame. Columns ``time_s, id, frame, dlc, data, note``, then
  one column ``FRAME.Signal`` for every signal of the DBC in DBC order; a row fills the columns of
  its own frame and leaves the others empty. With ``--si`` every signal that has an SI scaling
  gets a second column ``FRAME.Signal[unit]`` (m, m/s, N*m, N).
- ``long``: one row per decoded signal: ``time_s, id, frame, signal, value, unit, choice``
  (``choice``: the DBC's name of the value, e.g. ``operational`` or ``csp``, where it has one);
  with ``--si`` the SI value follows as a row of its own (signal ``Signal[unit]``).

``id`` is hexadecimal, ``data`` the raw bytes in hex; bit fields (statusword, controlword,
digital inputs and outputs, error register: unit ``bitfield`` in the DBC) are hexadecimal too,
``0x0637``. ``-o -`` (or no ``-o``) writes to standard output. Frames the DBC does not know
have an empty ``frame``; error frames are ``error frame``; a frame shorter than its DBC length is
not decoded and says so in ``note``. Values are the DBC's physical values (drive units: inc,
inc/s, per-mille).

The SI scaling of the drive signals is each axis's factor group in the machine description
(``--machine``; a ``--dbc`` file alone has none).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Final

import can
from rich.console import Console

from dbc import CodecError, Contract, ContractError, Number, contract_for, load_contract
from dbc.objects import OBJECTS
from rig.errors import RigError
from rig.log_io import read_log
from tools.args import add_machine_options
from tools.errors import ToolError

_CONTROLLER_SI: Final[dict[tuple[str, str], tuple[float, str]]] = {
    ("CTRL_STATUS", "TrackingError"): (1e-3, "m"),
    ("CTRL_STATUS", "CuttingForceEstimate"): (1e3, "N"),
}
_QUANTITY_BY_SIGNAL: Final = {obj.signal: obj.quantity for obj in OBJECTS if obj.quantity}


def si_factor(contract: Contract, frame: str, signal: str) -> tuple[float, str] | None:
    """Factor from the DBC's physical value to SI, and the SI unit; None if it has none.

    Drive signals scale through their axis's factor group in the contract's machine
    description; a contract read from a DBC file alone has no SI scaling for them.
    """
    controller = _CONTROLLER_SI.get((frame, signal))
    if controller is not None:
        return controller
    node_id = _node_of(frame)
    machine = contract.machine
    axis = machine.axis_of_node(node_id) if machine is not None and node_id is not None else None
    quantity = _QUANTITY_BY_SIGNAL.get(signal)
    if axis is None or quantity is None:
        return None
    scaling = axis.scaling
    if quantity == "position":
        return scaling.metres_per_increment, "m"
    if quantity == "velocity":
        return scaling.metres_per_increment, "m/s"
    return scaling.rated_torque_nm / 1000.0, "N*m"


def _node_of(frame: str) -> int | None:
    head, _, node = frame.rpartition("_N")
    return int(node) if head and node.isdigit() else None


@dataclass(frozen=True)
class DecodedFrame:
    """One frame of a log with its signals.

    Attributes:
        time_s: Timestamp as the log has it, s.
        frame_id: Arbitration ID.
        frame: DBC frame name, ``""`` if unknown, ``"error frame"`` for error frames.
        dlc: Data length code.
        data: Raw data bytes.
        signals: Signal name and physical value, in the codec's order; empty if not decoded.
        note: Why the frame was not decoded, if it was not.
    """

    time_s: float
    frame_id: int
    frame: str
    dlc: int
    data: bytes
    signals: tuple[tuple[str, Number], ...]
    note: str = ""


def decode_frames(frames: Iterable[can.Message], contract: Contract) -> Iterator[DecodedFrame]:
    """Decode frames through the contract's codecs."""
    for msg in frames:
        data = bytes(msg.data)
        if msg.is_error_frame:
            yield DecodedFrame(msg.timestamp, msg.arbitration_id, "error frame", msg.dlc, data, ())
            continue
        codec = None if msg.is_extended_id else contract.codec_for_id(msg.arbitration_id)
        if codec is None:
            yield DecodedFrame(msg.timestamp, msg.arbitration_id, "", msg.dlc, data, (),
                               "extended ID" if msg.is_extended_id else "not in the DBC")
            continue
        if msg.is_remote_frame:
            yield DecodedFrame(msg.timestamp, msg.arbitration_id, codec.name, msg.dlc, data, (),
                               "remote frame")
            continue
        try:
            values = codec.decode(data)
        except CodecError:
            yield DecodedFrame(msg.timestamp, msg.arbitration_id, codec.name, msg.dlc, data, (),
                               f"short: {len(data)} of {codec.length} bytes")
            continue
        note = f"long: {len(data)} of {codec.length} bytes" if len(data) > codec.length else ""
        yield DecodedFrame(msg.timestamp, msg.arbitration_id, codec.name, msg.dlc, data,
                           tuple(zip(codec.signal_names, values, strict=True)), note)


def _text(value: Number) -> str:
    return repr(value) if isinstance(value, float) else str(value)


BITFIELD_UNIT: Final = "bitfield"


@dataclass(frozen=True)
class SignalText:
    """How one signal is written: its unit, hex digits for a bit field, its choice names."""

    unit: str
    hex_digits: int | None
    choices: dict[int, str]

    def value(self, value: Number) -> str:
        """The value as CSV text: ``0x`` and fixed-width hex for a bit field."""
        if self.hex_digits is not None and isinstance(value, int):
            return f"0x{value:0{self.hex_digits}X}"
        return _text(value)

    def choice(self, value: Number) -> str:
        """The DBC's name of the value, ``""`` if it has none."""
        return self.choices.get(value, "") if isinstance(value, int) else ""


def signal_texts(contract: Contract) -> dict[tuple[str, str], SignalText]:
    """How every signal of the contract is written, by (frame, signal)."""
    texts: dict[tuple[str, str], SignalText] = {}
    for codec in contract.codecs:
        message = contract.db.get_message_by_name(codec.name)
        by_name = {signal.name: signal for signal in message.signals}
        for name in codec.signal_names:
            signal = by_name[name]
            unit = signal.unit or ""
            texts[(codec.name, name)] = SignalText(
                unit, -(-signal.length // 4) if unit == BITFIELD_UNIT else None,
                {int(raw): str(label) for raw, label in (signal.choices or {}).items()})
    return texts


def wide_columns(contract: Contract, si: bool) -> list[str]:
    """The header of the wide layout."""
    columns = ["time_s", "id", "frame", "dlc", "data", "note"]
    for codec in contract.codecs:
        for name in codec.signal_names:
            columns.append(f"{codec.name}.{name}")
            factor = si_factor(contract, codec.name, name) if si else None
            if factor is not None:
                columns.append(f"{codec.name}.{name}[{factor[1]}]")
    return columns


def write_csv(frames: Iterable[DecodedFrame], out: IO[str], contract: Contract,
              layout: str = "wide", si: bool = False) -> int:
    """Write decoded frames as CSV in the ``wide`` or ``long`` layout; return the frame count."""
    writer = csv.writer(out, lineterminator="\n")
    texts = signal_texts(contract)
    count = 0
    if layout == "wide":
        columns = wide_columns(contract, si)
        position = {name: i for i, name in enumerate(columns)}
        writer.writerow(columns)
        for frame in frames:
            row = [repr(frame.time_s), f"{frame.frame_id:03X}", frame.frame, str(frame.dlc),
                   frame.data.hex().upper(), frame.note] + [""] * (len(columns) - 6)
            for name, value in frame.signals:
                row[position[f"{frame.frame}.{name}"]] = texts[(frame.frame, name)].value(value)
                factor = si_factor(contract, frame.frame, name) if si else None
                if factor is not None:
                    row[position[f"{frame.frame}.{name}[{factor[1]}]"]] = repr(value * factor[0])
            writer.writerow(row)
            count += 1
        return count
    writer.writerow(LONG_COLUMNS)
    for frame in frames:
        head = [repr(frame.time_s), f"{frame.frame_id:03X}", frame.frame]
        if not frame.signals:
            writer.writerow([*head, "", frame.data.hex().upper(), frame.note or "raw", ""])
        for name, value in frame.signals:
            text = texts[(frame.frame, name)]
            writer.writerow([*head, name, text.value(value), text.unit, text.choice(value)])
            factor = si_factor(contract, frame.frame, name) if si else None
            if factor is not None:
                writer.writerow([*head, f"{name}[{factor[1]}]", repr(value * factor[0]),
                                 factor[1], ""])
        count += 1
    return count


STDOUT_NAME: Final = "-"
LONG_COLUMNS: Final = ("time_s", "id", "frame", "signal", "value", "unit", "choice")


def contract_of(dbc: Path | None, machine: Path | None) -> Contract:
    """The contract of ``--dbc`` (a DBC file) or else of ``--machine`` (default: the paper's).

    Raises:
        ContractError: the file cannot be read (DescriptionError for a description).
    """
    if dbc is not None:
        return load_contract(dbc)
    from dbc import load_machine

    return contract_for(load_machine(machine))


def decode_log(log: Path, out: IO[str], dbc: Path | None = None, layout: str = "wide",
               si: bool = False, machine: Path | None = None) -> int:
    """Decode a log file into CSV; return the number of frames.

    Raises:
        LogError: The log cannot be read.
        ContractError: The DBC or the machine description cannot be read.
    """
    contract = contract_of(dbc, machine)
    return write_csv(decode_frames(read_log(log), contract), out, contract, layout, si)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``decode`` to the ``broach`` subcommands."""
    parser = sub.add_parser(
        "decode", help="decode a CAN log through the DBC into CSV",
        description="Decode every frame of a CAN log (any python-can format: .log, .blf, .asc, "
        ".csv, .trc, .db, .mf4, or gzipped) through the DBC into CSV. Wide layout: one row per "
        "frame, one column FRAME.Signal per DBC signal. Long layout: one row per signal.",
    )
    parser.add_argument("log", type=Path, help="the CAN log to decode")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help="CSV file to write; - or none: standard output")
    parser.add_argument("--format", choices=("wide", "long"), default="wide",
                        help="wide: one row per frame (default); long: one row per signal")
    parser.add_argument("--si", action="store_true",
                        help="also give positions, velocities, torques and forces in SI units")
    parser.add_argument("--dbc", type=Path, default=None,
                        help="DBC file (default: the machine description's; no SI scaling)")
    add_machine_options(parser, variants=False)
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace, console: Console) -> int:
    """Decode the log; 2 if the log or the DBC cannot be read or the CSV cannot be written."""
    to_stdout = args.output is None or str(args.output) == STDOUT_NAME
    try:
        contract = contract_of(args.dbc, args.machine)
        frames = decode_frames(read_log(args.log), contract)
        if to_stdout:
            count = write_csv(frames, sys.stdout, contract, args.format, args.si)
            sys.stdout.flush()
        else:
            with args.output.open("w", newline="") as out:
                count = write_csv(frames, out, contract, args.format, args.si)
    except (ToolError, RigError, ContractError) as exc:
        print(f"broach decode: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader of standard output (head, less) has had enough
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:
        where = "standard output" if to_stdout else str(args.output)
        print(f"broach decode: error: cannot write {where}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    if not to_stdout:
        console.print(f"{count} frames decoded into {args.output}")
    return 0
