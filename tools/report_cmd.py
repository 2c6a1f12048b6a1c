"""``broach report RUN_DIR``: the virtual-prototype report of a bench run folder."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rich.console import Console
from rich.table import Table

from tools.args import CommandError, positive_float
from tools.tuning.report import (
    RAM_YIELD_MPA,
    SAFETY_FACTOR,
    PrototypeReport,
    markdown,
    report_of_run_dir,
    to_json,
)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``report`` to the ``broach`` subcommands."""
    parser = sub.add_parser(
        "report", help="virtual-prototype report of a run: stress, energy, power, RMS torque",
        description="Check a bench run folder (summary.json, trace.npz) against the "
        "machine: ram stress at the FEA hot spot scaled by the peak screw force, peak screw "
        "force, energy per cycle, peak power per axis, RMS torque against each motor's "
        "continuous rating; pass/fail per item. Writes prototype-report.md/.json into the "
        "folder; exits 1 if an item fails.",
    )
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="run folder to check")
    parser.add_argument("--yield-mpa", type=positive_float("yield-mpa"), default=RAM_YIELD_MPA,
                        help=f"yield strength of the ram, MPa (default {RAM_YIELD_MPA:g}, "
                        "SS400 plate 16-40 mm)")
    parser.add_argument("--safety-factor", type=positive_float("safety-factor"),
                        default=SAFETY_FACTOR,
                        help=f"safety factor on yield (default {SAFETY_FACTOR:g})")
    parser.set_defaults(handler=run)


def print_report(console: Console, report: PrototypeReport) -> None:
    """The items as a table and the overall verdict."""
    table = Table(title=f"Virtual-prototype report: {report.source}")
    for column in ("item", "value", "limit", "unit", "result"):
        table.add_column(column, justify="right" if column in ("value", "limit") else "left")
    verdicts = {True: "[green]pass[/green]", False: "[red]FAIL[/red]", None: "n/a"}
    for item in report.items:
        table.add_row(item.name, "—" if item.value is None else f"{item.value:.2f}",
                      "—" if item.limit is None else f"{item.limit:.2f}", item.unit,
                      verdicts[item.passed])
    console.print(table)
    for item in report.items:
        console.print(f"[dim]{item.name}: {item.basis}[/dim]")
    if report.incomplete:
        console.print(f"[yellow]{report.incomplete}; the per-cycle items are not "
                      "applicable[/yellow]")
    console.print(f"overall: {'pass' if report.passed else 'FAIL'}")


def run(args: argparse.Namespace, console: Console) -> int:
    """Write and print the report; 1 if an item fails, 2 if the folder is not a run."""
    try:
        report = report_of_run_dir(args.run_dir, yield_mpa=args.yield_mpa,
                                   safety_factor=args.safety_factor)
    except (FileNotFoundError, ValueError, KeyError) as exc:
        raise CommandError(str(exc)) from exc
    (args.run_dir / "prototype-report.md").write_text(markdown(report), encoding="utf-8")
    (args.run_dir / "prototype-report.json").write_text(
        json.dumps(to_json(report), indent=2) + "\n", encoding="utf-8")
    print_report(console, report)
    return 0 if report.passed else 1
