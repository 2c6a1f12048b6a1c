"""``broach control``: the controller firmware in real time at its SYNC period on a CAN bus.

Brings the drives up and runs ``--cycles`` machine cycles (0: until stopped) with SYNC at
absolute deadlines (:mod:`controller_fw.realtime`). The first SIGINT finishes the running
machine cycle, a second one (or SIGTERM) quick-stops every axis; the loop then keeps SYNC
going until the quick stops have run, and ends. ``--summary`` writes the firmware's figures
and the loop's timing as JSON; CTRL_TIMING carries the timing on the bus every 100 ms.
"""

from __future__ import annotations

import argparse
import signal
from dataclasses import replace
from types import FrameType
from typing import Any, Final

from rich.console import Console
from rich.table import Table

from controller_fw.config import FirmwareConfig, SupervisionConfig
from controller_fw.errors import FirmwareError
from controller_fw.firmware import Firmware
from controller_fw.realtime import RealtimeOptions, RealtimeReport, RealtimeRunner
from controller_fw.status import Phase
from dbc import MachineDescription
from dbc.machine_file import with_rpdo_deadline
from rig.log_io import OutputError, write_json_atomic
from rig.procs import die_with_parent
from tools.args import (
    EXIT_INTERRUPTED,
    CommandError,
    UsageError,
    add_config_option,
    add_machine_options,
    config_from_args,
    feedback_loss_cycles,
    machine_from_args,
    max_overruns,
    positive_float,
    rpdo_deadline_ms,
    spin_us,
    tpdo_spin_us,
    tpdo_wait_us,
)
from tools.bus.options import (
    BusOpenError,
    add_bus_options,
    describe_bus,
    open_session_bus,
)
from tools.session.emulate_cmd import add_realtime_options, bus_stats, check_summary_option

DEFAULT_PRIORITY: Final = 80


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``control`` to the ``broach`` subcommands."""
    parser = sub.add_parser(
        "control", help="run the controller firmware in real time on a CAN bus",
        description="Run the controller firmware at the machine's SYNC period against the wall "
        "clock: bring the drives up and run machine cycles, SYNC at absolute deadlines.",
    )
    add_bus_options(parser)
    add_machine_options(parser)
    add_config_option(parser)
    parser.add_argument("--cycles", type=int, default=None,
                        help="machine cycles to run, 0 = until stopped (default: the config's)")
    parser.add_argument("--verify-pdos", action="store_true",
                        help="do not write the drives' PDO parameters, only read them back and "
                        "refuse a drive whose PDOs differ from the machine description (drives "
                        "configured by their own DCF tool or stored parameters)")
    parser.add_argument("--duration", type=positive_float("duration", 86_400.0), default=None,
                        metavar="S", help="quick-stop and end after S seconds")
    loop = parser.add_argument_group("loop timing")
    loop.add_argument("--spin-us", type=spin_us, default=200,
                      help="busy-wait before each deadline, µs (default 200)")
    default_tpdo_spin_us = RealtimeOptions().tpdo_spin_ns // 1000
    loop.add_argument("--tpdo-spin-us", type=tpdo_spin_us, default=default_tpdo_spin_us,
                      help="poll the bus for the drives' TPDOs without sleeping this long "
                           "after SYNC, then sleep in the receive until they are in or the "
                           f"cut-off, µs (0: sleep; default {default_tpdo_spin_us})")
    loop.add_argument("--tpdo-wait-us", type=tpdo_wait_us, default=None,
                      help="latest cycle() after SYNC when TPDOs are missing, µs (default: the "
                           "machine description's bus.compute_offset_us)")
    loop.add_argument("--max-overruns", type=max_overruns, default=10,
                      help="consecutive missed deadlines that fault the firmware (default 10)")
    loop.add_argument("--rpdo-deadline-ms", type=rpdo_deadline_ms, default=None, metavar="MS",
                      help="the drives' RPDO deadline monitoring (0x1400:5 ...) written at "
                      "boot, ms (default: the machine's)")
    loop.add_argument("--feedback-loss-cycles", type=feedback_loss_cycles, default=None,
                      metavar="N",
                      help="cycles in a row without a drive's cyclic TPDO that stop the machine "
                      f"(default: the config's, {SupervisionConfig().feedback_loss_cycles})")
    loop.add_argument("--run-through-faults", action="store_true",
                      help="with --duration: keep the loop (and its timing figures) going after "
                      "a fault until the duration, the axes quick-stopped")
    add_realtime_options(parser, DEFAULT_PRIORITY)
    parser.set_defaults(handler=run)


def machine_and_config(args: argparse.Namespace) -> tuple[MachineDescription, FirmwareConfig]:
    """The machine and the configuration the options describe (``--machine`` and
    ``--config`` first, then the options that vary them)."""
    machine = machine_from_args(args)
    if args.rpdo_deadline_ms is not None:
        machine = with_rpdo_deadline(machine, args.rpdo_deadline_ms)
    config = config_from_args(args)
    if args.feedback_loss_cycles is not None:
        config = replace(config, supervision=replace(
            config.supervision, feedback_loss_cycles=args.feedback_loss_cycles))
    if args.cycles is not None:
        config = replace(config, cycles=args.cycles)
    return machine, config


def realtime_options(args: argparse.Namespace) -> RealtimeOptions:
    """The loop options the command line describes."""
    return RealtimeOptions(
        spin_ns=args.spin_us * 1000,
        tpdo_spin_ns=args.tpdo_spin_us * 1000,
        tpdo_wait_ns=None if args.tpdo_wait_us is None else args.tpdo_wait_us * 1000,
        max_consecutive_overruns=args.max_overruns,
        priority=None if args.no_rt else args.priority,
        cpus=tuple(args.cpu) if args.cpu else None,
        cpu_latency_us=None if args.no_rt else 0, lock_memory=not args.no_rt,
        max_duration_ns=None if args.duration is None else round(args.duration * 1e9),
        run_through_faults=args.run_through_faults,
    )


def run(args: argparse.Namespace, console: Console) -> int:
    """Run the firmware; 0 when done (or stopped by ``--duration``), 1 on a fault, 130 when
    interrupted.

    Raises:
        UsageError: a bad option, file or key.
        CommandError: the bus cannot be opened.
    """
    if args.parent_pid is not None:
        die_with_parent(args.parent_pid)
    if args.cycles is not None and args.cycles < 0:
        raise UsageError(f"--cycles must be >= 0, got {args.cycles}")
    try:
        machine, config = machine_and_config(args)
        options = realtime_options(args)
    except (FirmwareError, ValueError) as exc:  # a bad file, key or option value
        raise UsageError(str(exc)) from exc
    check_summary_option(args)
    try:
        bus = open_session_bus(args, "control")
    except BusOpenError as exc:
        raise CommandError(str(exc)) from exc
    where = describe_bus(args)
    try:
        runner = RealtimeRunner(bus, machine, config, options, write_pdos=not args.verify_pdos)
        interrupts = 0

        def on_signal(signum: int, frame: FrameType | None) -> None:
            nonlocal interrupts
            interrupts += 1
            first_sigint = signum == signal.SIGINT and interrupts == 1
            runner.request("finish" if first_sigint else "estop")

        previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            console.print(f"controller on {where}: {config.cycles or 'endless'} machine "
                          f"cycle(s); Ctrl-C finishes the cycle, twice quick-stops")
            report = runner.run()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            runner.view.shutdown()
        stats = bus_stats(bus)
    finally:
        bus.shutdown()
    summary = {"bus": where, "bus_stats": stats, "firmware": firmware_summary(runner.firmware),
               "realtime": report.as_dict()}
    unwritten: OutputError | None = None
    if args.summary is not None:
        try:
            write_json_atomic(args.summary, summary)
        except OutputError as exc:
            unwritten = exc
    _print(console, runner.firmware, report)
    if report.stopped_by == "duration reached" and args.duration is not None:
        console.print(f"stopped at {args.duration:g} s (--duration)")
    if unwritten is not None:
        raise CommandError(f"--summary: {unwritten}")
    return exit_code(runner.firmware, report)


def exit_code(firmware: Firmware, report: RealtimeReport) -> int:
    """0 when done (or stopped by ``--duration``), 1 on a fault, 130 when interrupted."""
    phase = firmware.status.phase
    if phase is Phase.FAULT:
        return 1
    if report.stopped_by in ("done", "duration reached", "finish requested"):
        return 0
    return EXIT_INTERRUPTED


def firmware_summary(firmware: Firmware) -> dict[str, Any]:
    """The firmware's own figures: phase, fault, cycles, drives, as JSON-ready values."""
    status, sequencer = firmware.status, firmware.sequencer
    drives = []
    for drive in firmware.drives:
        feedback, scaling = drive.feedback, drive.scaling
        drives.append({
            "node_id": drive.node_id, "axis": drive.axis.name, "nmt_state": drive.nmt_state,
            "feedback_received_cycles": feedback.received_cycles,
            "feedback_missed_cycles": feedback.missed_cycles,
            "emcy": [{"code": code, "error_register": register} for code, register in drive.emcy],
            "emcy_received": drive.emcy_received,
            "mm_per_increment": scaling.metres_per_increment * 1e3,
        })
    return {
        "phase": status.phase.value, "fault": status.fault,
        "fault_monotonic_ns": status.fault_ns, "cycles": status.cycle,
        "sync_overruns": status.sync_overruns, "run_start_monotonic_ns": status.run_start_ns,
        "done_monotonic_ns": status.done_ns, "messages": status.messages,
        "messages_left_out": status.messages_left_out,
        "machine_cycles_completed": sequencer.cycles_completed,
        "planned_cycle_s": sequencer.planned_cycle_s,
        "step_durations_s": [list(step) for step in sequencer.step_durations_s],
        "drives": drives,
    }


def _print(console: Console, firmware: Firmware, report: RealtimeReport) -> None:
    t = report.timing
    table = Table(title="controller, real time")
    table.add_column("figure")
    table.add_column("value", justify="right")
    rows = [
        ("phase", firmware.status.phase.value),
        ("machine cycles completed", str(firmware.sequencer.cycles_completed)),
        ("ended by", report.stopped_by),
        ("SYNC jitter p50 / p99 / p99.9 / max",
         f"{t['sync_jitter_p50_us']} / {t['sync_jitter_p99_us']} / "
         f"{t['sync_jitter_p999_us']} / {t['sync_jitter_max_us']} µs"),
        ("missed deadlines", f"{t['overruns']} of {t['deadlines']} "
                             f"({100 * t['missed_deadline_rate']:.3f} %)"),
        ("cycles with a late or missing TPDO", str(t["missed_tpdo_cycles"])),
        ("compute p50 / max", f"{t['compute_p50_us']} / {t['compute_max_us']} µs"),
        ("telemetry after it p50 / max",
         f"{t['telemetry_p50_us']} / {t['telemetry_max_us']} µs"),
        ("scheduling", report.grant.describe()),
        ("fault", firmware.status.fault or "none"),
    ]
    for name, value in rows:
        table.add_row(name, value)
    console.print(table)
