"""``broach emulate``: the machine's emulated drives in real time on a CAN bus until stopped.

One drive per axis of the machine description (the paper's: node 1 main, with a workpiece to
cut, and node 2 lift), booting as a real drive ships (factory PDO mappings, no SYNC watchdog),
answers any CANopen master on the bus (``broach control``, a real controller, canopen's
tools); SIGINT or SIGTERM stops them cleanly. ``--summary`` writes the drives' states, EMCYs
and service figures as JSON. ``--fault-plan FILE`` injects the faults of a TOML plan
(:mod:`drive_emulator.fault_plan`) into the drives they name, timed from the start.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import threading
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Final

import can
from rich.console import Console
from rich.table import Table

from dbc import DescriptionError
from drive_emulator.attach import (
    MAX_SYNC_SPIN_NS,
    SYNC_SPIN_NS,
    EmulatorConfig,
    attach,
    default_drives,
)
from drive_emulator.errors import FaultConfigError
from drive_emulator.fault_plan import FaultPlan
from rig.log_io import OutputError, check_output_file, write_json_atomic
from rig.procs import die_with_parent
from tools.args import (
    CommandError,
    UsageError,
    add_machine_options,
    int_in_range,
    machine_from_args,
    positive_float,
    seed,
    sync_loss_factor,
)
from tools.bus.options import (
    BusOpenError,
    add_bus_options,
    describe_bus,
    open_session_bus,
)
from transports.clock import RealtimeGrant

STOP_SIGNALS: Final = {signal.SIGINT, signal.SIGTERM}
DEFAULT_PRIORITY: Final = 70


def default_parameter_dir() -> Path:
    """Where ``broach emulate`` keeps stored parameters by default: the user's state
    directory (``$XDG_STATE_HOME/broach/drives``, else ``~/.local/state/broach/drives``)."""
    state = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(state) / "broach" / "drives"


def add_realtime_options(parser: argparse.ArgumentParser, default_priority: int) -> None:
    """``--priority``, ``--no-rt``, ``--cpu`` and the session plumbing options."""
    group = parser.add_argument_group("real time")
    group.add_argument("--priority", type=int, default=default_priority,
                       help=f"SCHED_FIFO priority to ask for (default {default_priority})")
    group.add_argument("--no-rt", action="store_true",
                       help="stay SCHED_OTHER (do not ask for SCHED_FIFO)")
    group.add_argument("--cpu", type=int, action="append", default=None, metavar="N",
                       help="pin the real-time thread to CPU N (repeatable)")
    group.add_argument("--summary", type=Path, default=None, help="write a JSON summary here")
    group.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    group.add_argument("--parent-pid", type=int, default=None, help=argparse.SUPPRESS)


def check_summary_option(args: argparse.Namespace) -> None:
    """Refuse a ``--summary`` that cannot be written now, not after the session.

    Raises:
        UsageError: the file cannot be written; the message names the option and the cause.
    """
    if args.summary is not None:
        try:
            check_output_file(args.summary)
        except OutputError as exc:
            raise UsageError(f"--summary: {exc}") from exc


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``emulate`` to the ``broach`` subcommands."""
    parser = sub.add_parser(
        "emulate", help="run the machine's emulated drives in real time on a CAN bus",
        description="Run one emulated drive per axis of the machine description (default: "
        "main, node 1, and lift, node 2) against the wall clock on a CAN bus (vcan0, can0, "
        "unixcan...) until SIGINT or SIGTERM.",
    )
    add_bus_options(parser)
    add_machine_options(parser)
    parser.add_argument("--seed", type=seed, default=1,
                        help="seed of the workpiece's per-tooth scatter (default 1)")
    parser.add_argument("--material-factor", type=positive_float("material-factor", 3.0),
                        default=1.0, help="workpiece material factor Kw (default 1.0)")
    parser.add_argument("--sync-loss-factor", type=sync_loss_factor,
                        default=None, metavar="F",
                        help="SYNC missing for F cycle periods (0x1006) is SYNC loss "
                        "(default: the drives' own, 3)")
    parser.add_argument("--service-period-us", type=int, default=200,
                        help="service the drives at least this often, µs (default 200)")
    parser.add_argument("--sync-spin-us", type=int_in_range("sync-spin-us", 0,
                                                            MAX_SYNC_SPIN_NS // 1000),
                        default=SYNC_SPIN_NS // 1000, metavar="US",
                        help="poll the bus without sleeping from this long before to this long "
                        "after each expected SYNC, to read it within µs of its arrival "
                        f"(0: always sleep; default {SYNC_SPIN_NS // 1000})")
    parser.add_argument("--parameter-dir", type=Path, default=None, metavar="DIR",
                        help="where the drives keep the parameters a master stores (0x1010), "
                        "one node-<id>.json each; they survive a restart (default: "
                        f"{default_parameter_dir()})")
    parser.add_argument("--fault-plan", type=Path, default=None, metavar="FILE",
                        help="inject the faults of this TOML plan into the drives "
                        "(drive_emulator.fault_plan; times from when the drives start)")
    add_realtime_options(parser, DEFAULT_PRIORITY)
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace, console: Console) -> int:
    """Emulate until stopped (0, also when stopped by Ctrl-C or SIGTERM); 1 if the emulator
    failed.

    Raises:
        UsageError: a bad option, description or fault plan.
        CommandError: the bus cannot be opened.
    """
    if args.parent_pid is not None:
        die_with_parent(args.parent_pid)
    if not 10 <= args.service_period_us <= 1000:
        raise UsageError(f"--service-period-us must be 10..1000, got {args.service_period_us}")
    try:
        drives = default_drives(args.seed, args.material_factor, machine_from_args(args))
        fault_plan = None if args.fault_plan is None else FaultPlan.load(args.fault_plan)
    except (DescriptionError, FaultConfigError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    parameter_dir = args.parameter_dir or default_parameter_dir()
    try:
        parameter_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError as exc:
        raise UsageError(f"--parameter-dir {parameter_dir}: {exc.strerror or exc}") from exc
    drives = tuple(replace(cfg, parameter_file=parameter_dir / f"node-{cfg.node_id}.json")
                   for cfg in drives)
    if args.sync_loss_factor is not None:
        drives = tuple(replace(cfg, sync_loss_factor=args.sync_loss_factor) for cfg in drives)
    config = EmulatorConfig(
        drives=drives,
        service_period_ns=args.service_period_us * 1000,
        priority=None if args.no_rt else args.priority,
        cpus=tuple(args.cpu) if args.cpu else None, manage_gc=True,
        cpu_latency_us=None if args.no_rt else 0, lock_memory=not args.no_rt,
        fault_plan=fault_plan, sync_spin_ns=args.sync_spin_us * 1000,
    )
    check_summary_option(args)
    try:
        bus = open_session_bus(args, "emulate")
    except BusOpenError as exc:
        raise CommandError(str(exc)) from exc
    where = describe_bus(args)
    # The main thread blocks in sigwait: it never wakes to take the GIL from the service
    # thread (on a loaded machine a waking SCHED_OTHER thread can hold that one up for ms).
    previous_mask = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        emulator = attach(bus, config)
        main_thread = threading.main_thread().ident
        assert main_thread is not None
        emulator.on_failure = partial(signal.pthread_kill, main_thread, signal.SIGTERM)
        try:
            emulator.start()
        except FaultConfigError as exc:  # a fault the machine's drives cannot take
            raise UsageError(f"--fault-plan {args.fault_plan}: {exc}") from exc
        try:
            nodes = ", ".join(f"node {cfg.node_id}" for cfg in config.drives)
            console.print(f"emulating {nodes} on {where} (pid {os.getpid()}); stored "
                          f"parameters in {parameter_dir}; Ctrl-C or SIGTERM stops")
            if fault_plan is not None:
                console.print(f"injecting {len(fault_plan.faults)} fault(s) of "
                              f"{args.fault_plan}")
            if args.ready_file is not None:
                args.ready_file.write_text(f"{os.getpid()}\n")
            signal.sigwait(STOP_SIGNALS)
        finally:
            emulator.stop()
        summary = emulator.summary()
        summary["bus_stats"] = bus_stats(bus)
    finally:
        bus.shutdown()
        while signal.sigtimedwait(STOP_SIGNALS, 0) is not None:
            pass  # a second stop signal must not kill the process once the mask is lifted
        signal.pthread_sigmask(signal.SIG_SETMASK, previous_mask)
    summary["bus"] = where
    unwritten: OutputError | None = None
    if args.summary is not None:
        try:
            write_json_atomic(args.summary, summary)
        except OutputError as exc:
            unwritten = exc
    _print(console, summary, emulator.grant)
    if unwritten is not None:
        raise CommandError(f"--summary: {unwritten}")
    return 1 if summary["error"] else 0


def bus_stats(bus: can.BusABC) -> dict[str, int] | None:
    """The bus's own counters (``unixcan`` has them: frames sent, dropped, gaps), if any."""
    stats = getattr(bus, "stats", None)
    if stats is None or not dataclasses.is_dataclass(stats) or isinstance(stats, type):
        return None
    return {field.name: getattr(stats, field.name) for field in dataclasses.fields(stats)}


def _print(console: Console, summary: dict[str, object], grant: RealtimeGrant | None) -> None:
    table = Table(title="emulated drives")
    for column in ("node", "NMT", "power state", "SYNCs", "EMCY"):
        table.add_column(column)
    drives = summary["drives"]
    assert isinstance(drives, list)
    for drive in drives:
        emcy = ", ".join(f"0x{e['code']:04X} {e['meaning']}" for e in drive["emcy"]) or "none"
        table.add_row(str(drive["node_id"]), drive["nmt_state"], drive["power_state"],
                      str(drive["sync_count"]), emcy)
    console.print(table)
    console.print(f"services {summary['services']}, longest gap "
                  f"{summary['max_service_gap_us']} µs; "
                  f"{grant.describe() if grant is not None else 'not started'}")
