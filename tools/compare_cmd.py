"""``broach compare``: the same machine cycle under each controller, side by side."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from tools.args import UsageError
from tools.bench import CONTROLLERS, BenchOptions, run_bench
from tools.bench_cmd import add_run_options, options_from_args

ROWS = (
    ("tracking error in the cut, peak", "tracking_error_peak_mm", "mm", 4),
    ("tracking error in the cut, RMS", "tracking_error_rms_mm", "mm", 4),
    ("overshoot at the top", "overshoot_top_mm", "mm", 4),
    ("overshoot at the bottom", "overshoot_bottom_mm", "mm", 4),
    ("settling at the top (±10 µm)", "settling_top_s", "s", 3),
    ("settling at the bottom (±10 µm)", "settling_bottom_s", "s", 3),
    ("peak motor torque", "motor_torque_peak_nm", "N·m", 1),
    ("energy per cycle (motoring)", "energy_per_cycle_kj", "kJ", 1),
    ("cut speed mean", "cut_speed_mean_mm_s", "mm/s", 2),
    ("return speed mean", "return_speed_mean_mm_s", "mm/s", 2),
    ("peak cutting force", "cutting_force_peak_kn", "kN", 1),
)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``compare`` to the ``broach`` subcommands."""
    parser = sub.add_parser(
        "compare", help="run the same machine cycle with each controller and compare them",
        description="Run the machine cycle in lockstep once per controller (same seed, same "
        "workpiece) and print tracking error, overshoot, settling, torque and energy.",
    )
    add_run_options(parser)
    parser.add_argument("--controllers", default=",".join(CONTROLLERS),
                        help=f"comma-separated controllers (default {','.join(CONTROLLERS)})")
    parser.set_defaults(handler=run)


def compare(options: BenchOptions, controllers: list[str]) -> dict[str, dict[str, Any]]:
    """Summary of one run per controller, keyed by controller name."""
    results: dict[str, dict[str, Any]] = {}
    for name in controllers:
        out = None if options.out_dir is None else options.out_dir / name
        results[name] = run_bench(replace(options, controller=name, out_dir=out)).summary
    return results


def run(args: argparse.Namespace, console: Console) -> int:
    """Run every controller and print the table; 1 if any run had a fault."""
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown or not controllers:
        raise UsageError(f"--controllers: unknown controller(s) {', '.join(unknown) or '(none)'}"
                         f"; choose from {', '.join(CONTROLLERS)}")
    options = options_from_args(args)
    results = compare(options, controllers)
    table = Table(title=f"Controllers on the same machine cycle, seed {options.seed}")
    table.add_column("figure")
    for name in controllers:
        table.add_column(name, justify="right")
    for label, key, unit, digits in ROWS:
        table.add_row(f"{label}, {unit}", *(f"{results[c][key]:.{digits}f}" for c in controllers))
    table.add_row("faults", *(", ".join(results[c]["faults"]) or "none" for c in controllers))
    console.print(table)
    if options.out_dir is not None:
        Path(options.out_dir).mkdir(parents=True, exist_ok=True)
        (options.out_dir / "compare.json").write_text(json.dumps(results, indent=2) + "\n")
        console.print(f"results: {options.out_dir / 'compare.json'}")
    return 1 if any(results[c]["faults"] for c in controllers) else 0
