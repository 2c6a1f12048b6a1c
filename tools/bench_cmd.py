"""``broach bench``: the stroke in lockstep, its table and its run folder."""

from __future__ import annotations

import argparse
from datetime import datetime
from pathlib import Path

from rich.console import Console
from rich.table import Table

from tools.args import positive_float, seed
from tools.bench import BenchOptions, run_bench

STROKE_MAX_MM = 1235.0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``bench`` to the ``broach`` subcommands."""
    bench = sub.add_parser(
        "bench", help="run the broaching stroke in lockstep and report its figures",
        description="Run the main-axis stroke (cut up through the part, return down) in "
        "lockstep: firmware, emulated drive and plant exchange every frame over a CAN bus.",
    )
    bench.add_argument("--out", type=Path, default=None,
                       help="run folder to write (default: runs/bench-<date>-<time>)")
    bench.add_argument("--seed", type=seed, default=1,
                       help="seed of the workpiece's per-tooth scatter (default 1)")
    bench.add_argument("--stroke-mm", type=positive_float("stroke-mm", STROKE_MAX_MM),
                       default=STROKE_MAX_MM, help="main stroke, mm (default 1235)")
    bench.add_argument("--cut-speed", type=positive_float("cut-speed", 300.0), default=100.0,
                       metavar="MM_S", help="cutting speed, mm/s (default 100)")
    bench.add_argument("--return-speed", type=positive_float("return-speed", 300.0),
                       default=200.0, metavar="MM_S", help="return speed, mm/s (default 200)")
    bench.add_argument("--material-factor", type=positive_float("material-factor", 3.0),
                       default=1.0, help="workpiece material factor Kw (default 1.0)")
    bench.add_argument("--duration", type=positive_float("duration", 3600.0), default=None,
                       metavar="S", help="stop after this much simulated time, s "
                       "(default: the stroke plan plus boot)")
    bench.add_argument("--log-format", choices=("log", "blf", "both"), default="log",
                       help="CAN log format: candump .log, Vector .blf, or both")
    bench.set_defaults(handler=run)


def run(args: argparse.Namespace, console: Console) -> int:
    """Run the bench and print its table; 1 if the run had a fault."""
    out_dir = args.out or Path("runs") / f"bench-{datetime.now():%Y%m%d-%H%M%S}"
    formats = {"log": (".log",), "blf": (".blf",), "both": (".log", ".blf")}[args.log_format]
    options = BenchOptions(
        seed=args.seed, stroke_mm=args.stroke_mm, cut_speed_mm_s=args.cut_speed,
        return_speed_mm_s=args.return_speed, material_factor=args.material_factor,
        duration_s=args.duration, out_dir=out_dir, log_formats=formats,
    )
    result = run_bench(options)
    s = result.summary
    table = Table(title=f"Broaching stroke, lockstep, seed {args.seed}")
    table.add_column("figure")
    table.add_column("value", justify="right")
    rows = [
        ("cut speed mean (cutting plateau)", f"{s['cut_speed_mean_mm_s']:.2f} mm/s"),
        ("cut speed ripple (peak-to-peak)", f"{s['cut_speed_ripple_pct']:.2f} %"),
        ("return speed mean", f"{s['return_speed_mean_mm_s']:.2f} mm/s"),
        ("peak cutting force", f"{s['cutting_force_peak_kn']:.1f} kN"),
        ("tracking error in the cut, peak", f"{s['tracking_error_peak_mm']:.4f} mm"),
        ("tracking error in the cut, RMS", f"{s['tracking_error_rms_mm']:.4f} mm"),
        ("ram deviation in the cut, peak (screw compression)", f"{s['ram_error_peak_mm']:.4f} mm"),
        ("peak motor torque", f"{s['motor_torque_peak_nm']:.1f} N·m"),
        ("peak motor power", f"{s['motor_power_peak_kw']:.2f} kW"),
        ("cycle time (planned)", f"{s['cycle_time_s']:.3f} s ({s['planned_cycle_time_s']:.3f} s)"),
        ("lockstep speed", f"{s['realtime_factor']:.1f} × real time "
                           f"({s['us_per_cycle']:.1f} µs per cycle)"),
        ("faults", ", ".join(s["faults"]) or "none"),
    ]
    for name, value in rows:
        table.add_row(name, value)
    console.print(table)
    console.print(f"run folder: {out_dir}")
    return 1 if s["faults"] else 0
