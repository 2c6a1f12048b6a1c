"""``broach study``: tune every controller alike, then compare them on held-out draws."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console
from rich.table import Table

from controller_fw.control import COMPARED_NAMES, CONTROLLER_NAMES
from tools.args import (
    STROKE_MAX_MM,
    CommandError,
    UsageError,
    number_in_range,
    positive_float,
    sigterm_as_interrupt,
)
from tools.tune_cmd import (
    INTERRUPTED,
    add_sweep_options,
    engine_from_args,
    integer,
    out_dir_from_args,
)
from tools.tuning.engines import EngineError
from tools.tuning.scenarios import FULL_STROKE_MM
from tools.tuning.session import ResumeError
from tools.tuning.space import SpaceError
from tools.tuning.study import (
    DEFAULT_BUDGET,
    DEFAULT_REPEATS,
    TABLE_HEADER,
    StudyResult,
    StudySettings,
    run_study,
    table_legend,
    table_rows,
)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``study`` to the ``broach`` subcommands."""
    parser = sub.add_parser(
        "study", help="tune every controller alike and compare them on held-out draws",
        description="Tune ASMPID, PID and the cascade with the same budget, --repeats times "
        "each (repeat k of every controller on the same tuning scenarios with the same "
        "seed, both drawn from the master seed), then run the defaults and every repeat's "
        "tuned parameters on a held-out set (other seeds, wider ranges, full stroke); print "
        "and write the table with two-level bootstrap intervals (repeats, then draws), PNG "
        "plots and the verdict. The verdict rule, the seeds, the repeats, the scenario "
        "ranges and the budget are written into study.json before any run; a law is named "
        "better only when its intervals and the other's do not overlap.",
    )
    add_sweep_options(parser, budget=DEFAULT_BUDGET)
    parser.add_argument("--repeats", type=integer("repeats"), default=DEFAULT_REPEATS,
                        metavar="N", help="tunings per controller, each with its own seed and "
                        f"tuning scenarios (default {DEFAULT_REPEATS}; --budget is per "
                        "repeat)")
    parser.add_argument("--holdout", type=integer("holdout"), default=10, metavar="N",
                        help="held-out draws (default 10)")
    parser.add_argument("--holdout-stroke-mm", type=positive_float("holdout-stroke-mm",
                                                                   STROKE_MAX_MM),
                        default=FULL_STROKE_MM, help="stroke of the held-out runs, mm "
                        f"(default {FULL_STROKE_MM:g})")
    parser.add_argument("--confidence", type=number_in_range("confidence", 50.0, 99.9),
                        default=95.0, metavar="PCT",
                        help="coverage of the bootstrap intervals, %% (default 95)")
    parser.add_argument("--resamples", type=integer("resamples", 100), default=2000,
                        metavar="N", help="bootstrap resamples of the repeats and draws "
                        "(default 2000)")
    parser.add_argument("--controllers", default=",".join(COMPARED_NAMES), metavar="LIST",
                        help="comma-separated controllers, the challenger first (default "
                        f"{','.join(COMPARED_NAMES)}; one of {', '.join(CONTROLLER_NAMES)}; "
                        "asmpid-paper, the paper's plain law, is run as given, not tuned)")
    parser.add_argument("--out", type=Path, default=None,
                        help="folder of the study (default runs/study-<date>-<time>)")
    parser.set_defaults(handler=run)


def _controllers(text: str) -> tuple[str, ...]:
    names = tuple(c.strip() for c in text.split(",") if c.strip())
    unknown = [c for c in names if c not in CONTROLLER_NAMES]
    if unknown:
        raise ValueError(f"--controllers: unknown controller(s) {', '.join(unknown)}; "
                         f"choose from {', '.join(CONTROLLER_NAMES)}")
    if len(names) < 2 or len(set(names)) != len(names):
        raise ValueError(f"--controllers: two or more controllers, each once, got {text!r}")
    return names


def print_study(console: Console, result: StudyResult) -> None:
    """The study table, the statement and the files."""
    s = result.settings
    table = Table(title=f"Held-out set: {s.holdout_count} draws, {s.holdout_stroke_mm:g} mm "
                  f"stroke (tuned {s.repeats} time(s): {s.budget} evaluations on "
                  f"{s.tuning_count} scenario(s) of {s.tuning_stroke_mm:g} mm each time; "
                  f"master seed {s.seed}). {table_legend(s)}")
    for index, header in enumerate(TABLE_HEADER):
        table.add_column(header, justify="left" if index < 2 else "right")
    for cells in table_rows(result):
        table.add_row(*cells)
    console.print(table)
    console.print(result.statement)
    labels = {"tuning": "Throughput of the tuning sweeps",
              "held_out": "Throughput of the held-out runs", "total": "Throughput in all"}
    for part, label in labels.items():
        if part in result.throughput:
            console.print(result.throughput[part].text(label))
    for name, path in result.files.items():
        console.print(f"{name}: {path}")


def run(args: argparse.Namespace, console: Console) -> int:
    """Run the study; 2 for bad options, 130 when interrupted."""
    try:
        out_dir = out_dir_from_args(args, "study")
        settings = StudySettings(budget=args.budget, tuning_count=args.scenarios,
                                 tuning_stroke_mm=args.stroke_mm, holdout_count=args.holdout,
                                 holdout_stroke_mm=args.holdout_stroke_mm, seed=args.seed,
                                 polish=args.polish, gain_range=args.gain_range,
                                 rate_range=args.rate_range, confidence=args.confidence,
                                 resamples=args.resamples, repeats=args.repeats,
                                 controllers=_controllers(args.controllers))
        engine = engine_from_args(args)
    except (ResumeError, EngineError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    try:
        with sigterm_as_interrupt():
            result = run_study(settings, out_dir, engine, resume=args.resume, console=console)
    except (ResumeError, SpaceError) as exc:
        raise CommandError(str(exc)) from exc
    except KeyboardInterrupt:
        console.print(f"[yellow]interrupted: finished runs are kept in {out_dir}; continue "
                      f"with the same options plus --resume --out {out_dir}[/yellow]")
        return INTERRUPTED
    finally:
        engine.close()
    print_study(console, result)
    return 0
