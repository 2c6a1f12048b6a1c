"""``broach busload``: what a frame schedule costs on the bus, nominal and worst case.

The schedule is the DBC's cyclic frames (GenMsgCycleTime > 0) at a SYNC period of
``--period-us``: SYNC every period, SYNC-synchronous PDOs (CANopenTransmissionType 1..240) every
that many SYNCs, the other cyclic frames (heartbeats, controller status) at their DBC cycle time.
``--frame NAME=N`` sends a frame every N SYNCs (adding it if it is an event frame of the DBC);
``NAME=0`` takes it out. Worst-case bits per frame follow DESIGN §4 (bit stuffing included);
above 60 % worst case the tool warns.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from rich.console import Console
from rich.table import Table

from dbc import BusLoad, Contract, ContractError, ScheduledFrame, bus_load
from dbc.busload import MAX_EVERY_N_SYNCS, sync_multiple
from tools.args import add_machine_options, positive_float
from tools.bus.decode import contract_of

LOAD_LIMIT_PCT = 60.0
DEFAULT_PERIOD_US = 1000.0


def frame_override(text: str) -> tuple[str, int]:
    """Parse ``NAME=N`` (N SYNCs between frames, 0 = not sent)."""
    name, sep, every = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"--frame takes NAME=every_n_syncs, got {text!r}")
    try:
        every_n = int(every)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--frame {name}: every_n_syncs must be an integer, got {every!r}") from None
    if not 0 <= every_n <= MAX_EVERY_N_SYNCS:
        raise argparse.ArgumentTypeError(
            f"--frame {name}: every_n_syncs must be 0..{MAX_EVERY_N_SYNCS}, got {every_n}")
    return name, every_n


def schedule(contract: Contract, period_us: float = DEFAULT_PERIOD_US,
             overrides: Sequence[tuple[str, int]] = ()) -> list[ScheduledFrame]:
    """The frames of the schedule, in DBC order.

    Raises:
        ContractError: An override names a frame the DBC does not have, or SYNC.
    """
    period_s = period_us / 1e6
    every: dict[str, int] = {}
    for name, every_n in overrides:
        contract.codec(name)  # raises ContractError naming the frame
        if name == "SYNC":
            raise ContractError("SYNC is the clock of the schedule: set it with --period-us")
        every[name] = every_n
    frames = []
    for codec in contract.codecs:
        name = codec.name
        cycle_ms = contract.cycle_time_ms(name)
        if name in every:
            if every[name] == 0:
                continue
            frame_period_s = every[name] * period_s
        elif cycle_ms <= 0:
            continue
        elif name == "SYNC":
            frame_period_s = period_s
        else:
            multiple = sync_multiple(contract, name)
            frame_period_s = multiple * period_s if multiple else cycle_ms / 1e3
        frames.append(ScheduledFrame(name, codec.frame_id, codec.length, frame_period_s))
    return frames


def load_table(load: BusLoad, period_us: float) -> Table:
    """A rich table of every frame's cost and the totals."""
    table = Table(title=f"Bus load at {load.bitrate_bit_s / 1e6:g} Mbit/s, "
                        f"SYNC period {period_us:g} µs")
    name_width = max((len(row.frame.name) for row in load.rows), default=5)
    table.add_column("frame", no_wrap=True, min_width=name_width)
    for column in ("ID", "DLC", "period ms", "frames/s", "nominal %", "worst %"):
        table.add_column(column, justify="right", no_wrap=True)
    for row in load.rows:
        frame = row.frame
        table.add_row(frame.name, f"0x{frame.frame_id:03X}", str(frame.data_bytes),
                      f"{frame.period_s * 1e3:g}", f"{row.frames_per_s:g}",
                      f"{100.0 * row.nominal_bit_s / load.bitrate_bit_s:.2f}",
                      f"{row.worst_case_pct:.2f}")
    table.add_section()
    table.add_row("total", "", "", "", f"{sum(r.frames_per_s for r in load.rows):g}",
                  f"{load.nominal_pct:.2f}", f"{load.worst_case_pct:.2f}", style="bold")
    return table


def _bitrate(text: str) -> int:
    value = positive_float("bitrate", 8e6)(text)
    if value != int(value):
        raise argparse.ArgumentTypeError(f"bitrate must be a whole number of bit/s, got {text}")
    return int(value)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``busload`` to the ``broach`` subcommands."""
    parser = sub.add_parser(
        "busload", help="nominal and worst-case bus load of a frame schedule",
        description="Print the nominal and worst-case (bit stuffing) bus load per frame and in "
        "total for the DBC's default schedule, or for one given by --period-us and --frame. "
        f"Warns above {LOAD_LIMIT_PCT:g} %% worst case.",
    )
    parser.add_argument("--bitrate", type=_bitrate, default=1_000_000, metavar="BIT_S",
                        help="bus bitrate, bit/s (default 1000000)")
    parser.add_argument("--dbc", type=Path, default=None,
                        help="DBC file (default: the machine description's)")
    add_machine_options(parser, variants=False)
    parser.add_argument("--period-us", type=positive_float("period-us", 1e6),
                        default=None, metavar="P",
                        help="SYNC (communication cycle) period, µs (default: the machine's, "
                        f"or {DEFAULT_PERIOD_US:g} for a DBC file)")
    parser.add_argument("--frame", type=frame_override, action="append", default=[],
                        metavar="NAME=N", help="send frame NAME every N SYNCs (0: not at all); "
                        "repeatable")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace, console: Console) -> int:
    """Print the table; a warning above the limit; 2 for a bad DBC or frame name."""
    try:
        contract = contract_of(args.dbc, args.machine)
        period_us = args.period_us or (contract.machine.bus.sync_period_us
                                       if contract.machine is not None else DEFAULT_PERIOD_US)
        load = bus_load(schedule(contract, period_us, args.frame), args.bitrate)
    except ContractError as exc:
        print(f"broach busload: error: {exc}", file=sys.stderr)
        return 2
    console.print(load_table(load, period_us))
    console.print(f"total: nominal {load.nominal_pct:.2f} %, worst case "
                  f"{load.worst_case_pct:.2f} % of {args.bitrate} bit/s")
    if load.worst_case_pct > 100.0:
        console.print(f"[bold red]WARNING: worst-case load {load.worst_case_pct:.1f} % is more "
                      "than the bus can carry[/]")
    elif load.worst_case_pct > LOAD_LIMIT_PCT:
        console.print(f"[bold red]WARNING: worst-case load {load.worst_case_pct:.1f} % is above "
                      f"the {LOAD_LIMIT_PCT:g} % limit of the design[/]")
    return 0
