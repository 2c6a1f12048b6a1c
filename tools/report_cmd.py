"""``broach report RUN_DIR``: the virtual-prototype report of a bench run folder."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rich.console import Console
from rich.table import Table

from rig.summary import SummaryError, load_summary
from rig.trace import TraceError, load_columns
from tools.args import CommandError, UsageError, positive_float
from tools.ram_stress import PULL_OFFSET_M, WALL_M, RamSection, paper_ram_section
from tools.tuning.report import (
    RAM_YIELD_MPA,
    SAFETY_FACTOR,
    PrototypeReport,
    markdown,
    prototype_report,
    to_json,
)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``report`` to the ``broach`` subcommands."""
    parser = sub.add_parser(
        "report", help="virtual-prototype report of a run: stress, energy, power, RMS torque",
        description="Check a bench run folder (summary.json, trace.npz) against the "
        "machine: the ram's stress computed from the peak screw force on a section model of "
        "the ram body (axial + bending of the pull offset, a nominal stress set beside the "
        "paper's FEA figure of Table 3), peak screw force, energy per cycle, peak power per "
        "axis, RMS torque against each motor's continuous rating; pass/fail per item. Writes "
        "prototype-report.md/.json into the folder; exits 1 if an item fails.",
    )
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="run folder to check")
    parser.add_argument("--yield-mpa", type=positive_float("yield-mpa"), default=RAM_YIELD_MPA,
                        help=f"yield strength of the ram, MPa (default {RAM_YIELD_MPA:g}, "
                        "SS400 plate 16-40 mm)")
    parser.add_argument("--safety-factor", type=positive_float("safety-factor"),
                        default=SAFETY_FACTOR,
                        help=f"safety factor on yield (default {SAFETY_FACTOR:g})")
    parser.add_argument("--ram-wall-mm", type=positive_float("ram-wall-mm"),
                        default=WALL_M * 1e3,
                        help="plate thickness of the ram body's box section, mm (default "
                        f"{WALL_M * 1e3:g}, an estimate)")
    parser.add_argument("--pull-offset-mm", type=positive_float("pull-offset-mm"),
                        default=PULL_OFFSET_M * 1e3,
                        help="screw axis to broach axis, mm (default "
                        f"{PULL_OFFSET_M * 1e3:g}, an estimate)")
    parser.set_defaults(handler=run)


def print_report(console: Console, report: PrototypeReport) -> None:
    """The items as a table and the overall verdict."""
    table = Table(title=f"Virtual-prototype report: {report.source}")
    for column in ("item", "value", "limit", "unit", "result"):
        table.add_column(column, justify="right" if column in ("value", "limit") else "left")
    verdicts = {True: "[green]pass[/green]", False: "[red]FAIL[/red]", None: "n/a"}
    missing = {item.name for item in report.unevidenced()}
    for item in report.items:
        result = "[red]no evidence[/red]" if item.name in missing else verdicts[item.passed]
        table.add_row(item.name, "—" if item.value is None else f"{item.value:.2f}",
                      "—" if item.limit is None else f"{item.limit:.2f}", item.unit, result)
    console.print(table)
    for item in report.items:
        console.print(f"[dim]{item.name}: {item.basis}[/dim]")
    if report.incomplete:
        console.print(f"[yellow]{report.incomplete}; the per-cycle items are not "
                      "applicable[/yellow]")
    console.print(f"overall: {report.overall}")


def load_report(run_dir: Path, yield_mpa: float, safety_factor: float,
                section: RamSection | None = None) -> PrototypeReport:
    """The report of a run folder: its ``summary.json`` and ``trace.npz`` checked;
    ``section``: the ram body's section model (default: the paper machine's).

    Raises:
        CommandError: the folder is not a run, or a file of it is malformed (named).
    """
    summary_path, trace_path = run_dir / "summary.json", run_dir / "trace.npz"
    for path in (summary_path, trace_path):
        if not path.exists():
            raise CommandError(f"{run_dir}: no {path.name} (not a run folder?)")
    try:
        summary = load_summary(summary_path)
        columns = load_columns(trace_path)
    except (SummaryError, TraceError) as exc:
        raise CommandError(str(exc)) from exc
    except OSError as exc:
        raise CommandError(f"cannot read {exc.filename or run_dir}: {exc.strerror or exc}") from exc
    try:
        return prototype_report(summary, columns, str(run_dir), yield_mpa=yield_mpa,
                                safety_factor=safety_factor, section=section)
    except (TypeError, ValueError, KeyError) as exc:  # a figure of the wrong kind
        raise CommandError(f"{summary_path}: malformed: {exc!r}") from exc


def run(args: argparse.Namespace, console: Console) -> int:
    """Write and print the report; 1 if an item fails or has no evidence, 2 if the folder is
    not a run."""
    try:
        section = paper_ram_section(args.ram_wall_mm / 1e3, args.pull_offset_mm / 1e3)
    except ValueError as exc:  # a wall too thick for the box
        raise UsageError(f"--ram-wall-mm: {exc}") from exc
    report = load_report(args.run_dir, args.yield_mpa, args.safety_factor, section)
    try:
        (args.run_dir / "prototype-report.md").write_text(markdown(report), encoding="utf-8")
        (args.run_dir / "prototype-report.json").write_text(
            json.dumps(to_json(report), indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise CommandError(f"cannot write the report into {args.run_dir}: "
                           f"{exc.strerror or exc}") from exc
    print_report(console, report)
    return 0 if report.passed else 1
