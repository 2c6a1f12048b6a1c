"""``broach bench``: the machine cycle in lockstep, its table and its run folder."""

from __future__ import annotations

import argparse
import math
import sys
from datetime import datetime
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from controller_fw.errors import FirmwareError
from dbc import load_machine
from rig.lockstep import CONTROLLERS, BenchOptions, run_bench
from rig.log_io import OutputError, prepare_run_dir, wall_start_time
from rig.session import choose_bus
from tools.args import (
    LOG_FORMATS,
    CommandError,
    UsageError,
    add_config_option,
    add_machine_options,
    config_from_args,
    machine_from_args,
    positive_float,
    seed,
    sigterm_as_interrupt,
)
from tools.bus.options import BusOpenError, open_bus, out_dir_arg, start_time_arg
from tools.progress import bench_progress
from tools.session.realtime_cmd import add_realtime_arguments, run_from_args

LOCKSTEP_ONLY = {"--plot": "plot", "--start-time": "start_time"}
"""Options of a lockstep run that a real-time session cannot honour (option: attribute)."""
LOCKSTEP_ONLY_WHY = {
    "--plot": "draws from a lockstep run's trace.npz, which a real-time session does not "
              "write (decode its can.log with `broach decode`)",
    "--start-time": "dates a lockstep run's logs; a real-time session's logs carry the wall "
                    "clock",
}
REALTIME_ONLY = {"--dashboard": "dashboard", "--poll-idle-cpus": "poll_idle_cpus",
                 "--firmware-cpu": "firmware_cpu"}
"""Options of a real-time session that a lockstep run has nothing to apply to (option:
attribute; each unset unless given)."""


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """Options every lockstep run takes (``bench``, ``compare``)."""
    parser.add_argument("--out", type=out_dir_arg, default=None,
                        help="run folder to write, new or empty (default: "
                        "runs/<command>-<date>-<time>); a folder that holds a run is refused")
    parser.add_argument("--force", action="store_true",
                        help="write into --out even if it already holds a run (its files are "
                        "overwritten)")
    parser.add_argument("--seed", type=seed, default=1,
                        help="seed of the workpiece's per-tooth scatter (default 1)")
    parser.add_argument("--cycles", type=int, default=1, metavar="N",
                        help="machine cycles to run (default 1)")
    add_machine_options(parser)
    add_config_option(parser)
    parser.add_argument("--material-factor", type=positive_float("material-factor", 3.0),
                        default=1.0, help="workpiece material factor Kw (default 1.0)")
    parser.add_argument("--duration", type=positive_float("duration", 36000.0), default=None,
                        metavar="S", help="stop after this much simulated time, s "
                        "(default: the planned cycles plus boot)")
    parser.add_argument("--log-format", choices=tuple(LOG_FORMATS), default="log",
                        help="CAN log format: candump .log, Vector .blf or .asc, both .log "
                        "and .blf, or all three")
    parser.add_argument("--start-time", type=start_time_arg, default=None, metavar="ISO8601",
                        help="date of the logs' time 0, e.g. 2026-01-01T08:00:00Z (default: "
                        "the wall clock at start); the same seed and start time give "
                        "byte-identical logs")


def options_from_args(args: argparse.Namespace) -> BenchOptions:
    """The run these command-line options describe.

    Raises:
        UsageError: an option, file or key is bad (the message names it).
    """
    if args.cycles < 1:
        raise UsageError(f"--cycles must be >= 1, got {args.cycles}")
    out_dir = args.out or new_run_dir(f"{args.command}-{datetime.now():%Y%m%d-%H%M%S}")
    formats = LOG_FORMATS[args.log_format]
    try:
        options = BenchOptions(
            seed=args.seed, machine=load_machine(args.machine), firmware=config_from_args(args),
            stroke_mm=args.stroke_mm, cut_speed_mm_s=args.cut_speed,
            return_speed_mm_s=args.return_speed, material_factor=args.material_factor,
            duration_s=args.duration, out_dir=out_dir, log_formats=formats,
            controller=getattr(args, "controller", None), cycles=args.cycles,
            machine_cycle=not args.stroke_only,
            start_time=args.start_time or wall_start_time(),
        )
        options.machine_description()  # a variant the machine cannot run is a usage error
    except (ValueError, FirmwareError) as exc:  # DescriptionError or ConfigError, named
        raise UsageError(str(exc)) from exc
    try:
        prepare_run_dir(out_dir, force=getattr(args, "force", False))
    except OutputError as exc:
        raise CommandError(f"--out: {exc}") from exc
    return options


def new_run_dir(name: str, parent: Path = Path("runs")) -> Path:
    """``parent/name``, or ``parent/name-2``, ``-3``... if a run already has that name."""
    path, number = parent / name, 1
    while path.exists():
        number += 1
        path = parent / f"{name}-{number}"
    return path


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``bench`` to the ``broach`` subcommands."""
    bench = sub.add_parser(
        "bench", help="run the machine cycle in lockstep and report its figures",
        description="Run the broaching machine cycle in lockstep (home, clamp, lift down, "
        "cut up through the part, retrieve, return, unclamp, lift up): firmware, emulated "
        "drives and plants exchange every frame over a CAN bus.",
    )
    add_run_options(bench)
    bench.add_argument("--controller", choices=CONTROLLERS, default=None,
                       help="the cutting axis's position controller (default: the "
                       "configuration's, asmpid)")
    bench.add_argument("--plot", action="store_true",
                       help="at the end of a lockstep run, write the figures of `broach plot` "
                       "into the run folder")
    add_realtime_arguments(bench)
    bench.set_defaults(handler=run)


def _seconds(value: float | None) -> str:
    """A settling time, or why there is none."""
    if value is None or math.isnan(value):
        return "not settled"
    return f"{value:.3f} s"


def _rows(s: dict[str, Any]) -> list[tuple[str, str]]:
    rows = [
        ("cut speed mean (cutting plateau)", f"{s['cut_speed_mean_mm_s']:.2f} mm/s"),
        ("cut speed ripple p-p, true ram (axial mode incl., no sensor sees it)",
         f"{s.get('cut_speed_ripple_ram_pct', s['cut_speed_ripple_pct']):.2f} %"),
        ("cut speed ripple p-p, motor encoder",
         f"{s.get('cut_speed_ripple_encoder_pct', math.nan):.2f} %"),
        ("cut speed ripple p-p, true ram 20 ms averaged (the paper's step)",
         f"{s.get('cut_speed_ripple_20ms_pct', math.nan):.2f} %"),
        ("return speed mean", f"{s['return_speed_mean_mm_s']:.2f} mm/s"),
        ("peak cutting force", f"{s['cutting_force_peak_kn']:.1f} kN"),
        ("tracking error in the cut, peak", f"{s['tracking_error_peak_mm']:.4f} mm"),
        ("tracking error in the cut, RMS", f"{s['tracking_error_rms_mm']:.4f} mm"),
        ("ram deviation in the cut, peak (screw compression)", f"{s['ram_error_peak_mm']:.4f} mm"),
        ("overshoot at the top / bottom (to the next move)",
         f"{s.get('overshoot_top_mm', math.nan) * 1e3:.1f} / "
         f"{s.get('overshoot_bottom_mm', math.nan) * 1e3:.1f} µm"),
        ("settling at the top / bottom (±10 µm, to the next move)",
         f"{_seconds(s.get('settling_top_s'))} / {_seconds(s.get('settling_bottom_s'))}"),
        ("peak motor torque", f"{s['motor_torque_peak_nm']:.1f} N·m"),
        ("peak motor power", f"{s['motor_power_peak_kw']:.2f} kW"),
    ]
    for key in s:
        if key.endswith("_speed_peak_mm_s"):
            axis = key.removesuffix("_speed_peak_mm_s")
            rows += [
                (f"{axis} peak speed", f"{s[key]:.1f} mm/s"),
                (f"{axis} tracking error, peak", f"{s[f'{axis}_tracking_error_peak_mm']:.3f} mm"),
            ]
    rows += [
        ("cycles completed", f"{s['cycles_completed']}"),
        ("cycle time (planned)", f"{s['cycle_time_s']:.3f} s ({s['planned_cycle_time_s']:.3f} s)"
         if s["cycles_completed"] else f"not complete ({s['planned_cycle_time_s']:.3f} s)"),
        ("energy per cycle (motoring)", f"{s['energy_per_cycle_kj']:.1f} kJ"),
        ("lockstep speed", f"{s['realtime_factor']:.1f} × real time "
                           f"({s['us_per_cycle']:.1f} µs per cycle)"),
        ("faults", ", ".join(s["faults"]) or "none"),
    ]
    return rows


def run(args: argparse.Namespace, console: Console) -> int:
    """Run the bench and print its table; 1 if the run had a fault, 0 if it ended or was
    stopped by ``--duration``."""
    if args.realtime:
        if args.cycles < 0:
            raise UsageError(f"--cycles must be >= 0, got {args.cycles}")
        for option, given in LOCKSTEP_ONLY.items():
            if getattr(args, given):
                raise UsageError(f"{option} {LOCKSTEP_ONLY_WHY[option]}; leave it out with "
                                 "--realtime")
        try:
            machine_from_args(args)
            config_from_args(args)
        except (ValueError, FirmwareError) as exc:  # DescriptionError or ConfigError, named
            raise UsageError(str(exc)) from exc
        if args.out is not None:
            try:
                prepare_run_dir(args.out, force=args.force, create=False)
            except OutputError as exc:
                raise CommandError(f"--out: {exc}") from exc
        args.interface, args.channel = choose_bus(args.interface, args.channel)
        try:  # the session's processes open it too: refuse here, named, before starting them
            open_bus(args).shutdown()
        except BusOpenError as exc:
            raise CommandError(str(exc)) from exc
        console.print(f"to watch it: broach dashboard -i {args.interface} -c {args.channel}")
        return run_from_args(args, console)
    for option, given in REALTIME_ONLY.items():
        value = getattr(args, given, None)
        if value is not None and value is not False:  # CPU 0 is given too
            raise UsageError(f"{option} sets up the processes of a real-time session; a "
                             "lockstep run has none: add --realtime, or leave it out")
    options = options_from_args(args)
    try:
        with sigterm_as_interrupt(), bench_progress(console) as progress:
            result = run_bench(options, None if progress is None else progress.on_cycles)
    except KeyboardInterrupt:
        console.print(f"interrupted; what ran is in {options.out_dir}")
        return 130
    s = result.summary
    what = "stroke" if args.stroke_only else "machine cycle"
    table = Table(title=f"{s['machine']}: {what}, lockstep, {s['controller']}, "
                        f"seed {args.seed}, SYNC {s['sync_period_us']} µs")
    table.add_column("figure")
    table.add_column("value", justify="right")
    for name, value in _rows(s):
        table.add_row(name, "— (not reached)" if value.startswith("nan") else value)
    console.print(table)
    if s.get("stopped_at_s") is not None:
        console.print(f"stopped at {s['stopped_at_s']:g} s (--duration)")
    console.print(f"run folder: {options.out_dir}")
    if getattr(args, "plot", False) and options.out_dir is not None:
        _plot(options.out_dir, console)
    return 1 if s["faults"] else 0


def _plot(run_dir: Path, console: Console) -> None:
    """The figures of ``broach plot`` into the run folder; a failure is said, not raised."""
    from tools.plot import PlotError, plot_run  # matplotlib only for the runs that plot

    try:
        paths = plot_run(run_dir)
    except PlotError as exc:
        print(f"broach bench: error: --plot: {exc}", file=sys.stderr)
        return
    console.print(f"figures: {', '.join(path.name for path in paths) or 'none (empty trace)'}")
