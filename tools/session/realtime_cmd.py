"""``broach bench --realtime``: its options, and the session's table.

The session itself (the recorder, the emulator and firmware processes, the teardown, the
summary) is :mod:`rig.session`'s; this is the command line around it.
"""

from __future__ import annotations

import argparse
import signal
from dataclasses import replace
from datetime import datetime
from pathlib import Path
from types import FrameType
from typing import Any

from rich.console import Console
from rich.table import Table

from controller_fw.errors import FirmwareError
from rig.cpu_plan import describe_plan
from rig.session import (
    SessionError,
    SessionOptions,
    SessionOutputError,
    StopRequestedError,
    choose_bus,
    run_session,
)
from tools.args import (
    LOG_FORMATS,
    CommandError,
    config_from_args,
    feedback_loss_cycles,
    firmware_cpu,
    machine_from_args,
    max_overruns,
    rpdo_deadline_ms,
    sync_loss_factor,
)


def add_realtime_arguments(parser: argparse.ArgumentParser) -> None:
    """``--realtime`` and its bus and dashboard options, for ``broach bench``."""
    group = parser.add_argument_group("real time (--realtime)")
    group.add_argument("--realtime", action="store_true",
                       help="run emulator and firmware as separate processes at the SYNC rate "
                       "against the wall clock (--duration is then wall time)")
    group.add_argument("--interface", default=None,
                       help="python-can interface (default: socketcan on vcan0 if present, "
                       "else unixcan)")
    group.add_argument("--channel", default=None,
                       help="channel (default: vcan0, or a fresh unixcan channel)")
    group.add_argument("--dashboard", action="store_true",
                       help="also show the dashboard on the session's bus")
    group.add_argument("--poll-idle-cpus", action="store_true",
                       help="keep every CPU from halting when idle (an idle-priority spinner "
                       "each, as the kernel's idle=poll): for a virtual machine, whose halted "
                       "vCPUs take tens of µs to wake; costs the CPUs' idle time; with "
                       "--firmware-cpu only that CPU)")
    group.add_argument("--firmware-cpu", type=firmware_cpu, default=None,
                       metavar="N", help="give the firmware CPU N to itself: the emulator, the "
                       "recorder and the dashboard run on the other CPUs")
    group.add_argument("--sync-loss-factor", type=sync_loss_factor, default=20.0, metavar="F",
                       help="drives: SYNC missing for F periods is SYNC loss (default 20, "
                       "for hosts that are not real-time; the drives' own is 3)")
    group.add_argument("--max-overruns", type=max_overruns, default=20, metavar="N",
                       help="firmware: N missed deadlines in a row fault it (default 20)")
    group.add_argument("--rpdo-deadline-ms", type=rpdo_deadline_ms, default=20, metavar="MS",
                       help="drives: no RPDO for MS ms is an RPDO timeout (default 20, as "
                       "--max-overruns; the firmware's own is 10)")
    group.add_argument("--feedback-loss-cycles", type=feedback_loss_cycles,
                       default=20, metavar="N",
                       help="firmware: N cycles without a drive's cyclic TPDO stop the machine "
                       "(default 20; its own is 10)")


def run_from_args(args: argparse.Namespace, console: Console) -> int:
    """``broach bench --realtime``: run a session, print its table; 1 on a fault."""
    if args.cycles < 0:
        console.print(f"[red]--cycles must be >= 0, got {args.cycles}")
        return 2
    formats = LOG_FORMATS[args.log_format]
    out_dir = args.out or Path("runs") / f"bench-rt-{datetime.now():%Y%m%d-%H%M%S}"
    interface, channel = choose_bus(args.interface, args.channel)
    try:
        machine = machine_from_args(args)
        firmware = replace(config_from_args(args), cycles=args.cycles)
        if getattr(args, "controller", None) is not None:  # as in lockstep: the option wins
            firmware = replace(firmware, controller=replace(firmware.controller,
                                                            type=args.controller))
    except (ValueError, FirmwareError) as exc:  # DescriptionError, ConfigError: named
        console.print(f"[red]{exc}")
        return 2
    options = SessionOptions(
        out_dir=out_dir, interface=interface, channel=channel, machine=machine,
        firmware=firmware, seed=args.seed, material_factor=args.material_factor,
        duration_s=args.duration, dashboard=args.dashboard, log_formats=formats,
        sync_loss_factor=args.sync_loss_factor, max_overruns=args.max_overruns,
        rpdo_deadline_ms=args.rpdo_deadline_ms, feedback_loss_cycles=args.feedback_loss_cycles,
        poll_idle_cpus=args.poll_idle_cpus, firmware_cpu=args.firmware_cpu,
    )
    interrupted = False

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal interrupted
        if not interrupted:  # the first signal ends the wait; teardown is not interrupted
            interrupted = True
            raise StopRequestedError

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        console.print(f"real-time bench on {interface}:{channel}, run folder {out_dir}")
        summary = run_session(options)
    except SessionOutputError as exc:  # an output error, as in lockstep
        raise CommandError(str(exc)) from exc
    except SessionError as exc:
        console.print(f"[red]{exc}")
        return 1
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print_summary(console, summary, out_dir)
    if summary.get("stopped_by") == "duration reached" and args.duration is not None:
        console.print(f"stopped at {args.duration:g} s (--duration)")
    if summary.get("output_error"):  # the log stopped short: an output error, as in lockstep
        raise CommandError(f"{summary['output_error']}; the figures are in "
                           f"{out_dir / 'summary.json'}")
    if interrupted:
        return 130
    return 1 if summary["faults"] else 0


def print_summary(console: Console, summary: dict[str, Any], out_dir: Path) -> None:
    """The session's table."""
    table = Table(title=f"Real-time bench on {summary['interface']}:{summary['channel']}")
    table.add_column("figure")
    table.add_column("value", justify="right")
    timing = summary.get("timing") or {}
    system = summary["system"]
    rows = [
        ("machine cycles completed", f"{summary['machine_cycles_completed']} of "
                                     f"{summary['cycles_requested'] or 'endless'}"),
        ("firmware phase / ended by", f"{summary['phase']} / {summary['stopped_by']}"),
        ("cut speed (log, plateau)", f"{summary['cut_speed_mean_mm_s']:.2f} mm/s"),
        ("return speed (log, plateau)", f"{summary['return_speed_mean_mm_s']:.2f} mm/s"),
    ]
    if timing:
        rows += [
            ("SYNC jitter p50 / p99 / p99.9 / max",
             f"{timing['sync_jitter_p50_us']} / {timing['sync_jitter_p99_us']} / "
             f"{timing['sync_jitter_p999_us']} / {timing['sync_jitter_max_us']} µs"),
            ("missed deadlines", f"{timing['overruns']} of {timing['deadlines']} "
                                 f"({100 * timing['missed_deadline_rate']:.3f} %)"),
            ("cycles with a late or missing TPDO", str(timing["missed_tpdo_cycles"])),
        ]
    stalls = summary.get("host_stalls") or {}
    rows.append(("longest stall: firmware / emulator", " / ".join(
        "-" if ms is None else f"{ms:.1f}" for ms in (
            stalls.get("firmware_longest_missed_ms"), stalls.get("emulator_longest_gap_ms"))
    ) + " ms"))
    for part in ("firmware", "emulator"):
        grant = system[f"{part}_scheduling"]
        if grant:
            text = f"SCHED_FIFO {grant['sched_fifo_priority']}" if grant[
                "sched_fifo_priority"] is not None else "SCHED_OTHER"
            rows.append((f"{part} scheduling", "; ".join([text, *grant["notes"]])))
    rows.append(("CPUs", describe_plan(system.get("cpu_plan"))))
    qlen = system["unix_max_dgram_qlen"]
    if qlen:
        rows.append(("unix datagram queue", qlen["note"]))
    rows.append(("CAN log", f"{summary['log'].get('frames', 0)} frames"))
    rows.append(("faults", ", ".join(summary["faults"]) or "none"))
    for name, value in rows:
        table.add_row(name, value)
    console.print(table)
    console.print(f"run folder: {out_dir}")
