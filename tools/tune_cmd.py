"""``broach tune``: optimise one controller's parameters on a scenario set, in parallel."""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from datetime import datetime
from pathlib import Path

from rich.console import Console
from rich.table import Table

from rig.lockstep import CONTROLLERS
from tools.args import (
    EXIT_INTERRUPTED,
    STROKE_MAX_MM,
    CommandError,
    UsageError,
    positive_float,
    seed,
    sigterm_as_interrupt,
)
from tools.tuning.engines import ENGINE_NAMES, Engine, EngineError, make_engine
from tools.tuning.scenarios import tuning_scenarios
from tools.tuning.session import ResumeError, SweepFiles, tune_in_folder
from tools.tuning.space import GAIN_FACTOR, RATE_FACTOR, SpaceError
from tools.tuning.tuner import POLISH_METHODS, TuneResult, TuneSettings

INTERRUPTED = EXIT_INTERRUPTED
DEFAULT_TUNING_STROKE_MM = 400.0


def integer(name: str, low: int = 1) -> Callable[[str], int]:
    """A parser of an integer >= ``low``, named ``name`` in errors."""

    def parse(text: str) -> int:
        try:
            value = int(text, 0)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{name} must be >= {low}, got {text}")
        return value

    parse.__name__ = name
    return parse


def add_sweep_options(parser: argparse.ArgumentParser, budget: int) -> None:
    """Options every sweep takes (``tune``, ``study``)."""
    parser.add_argument("--budget", type=integer("budget", 5), default=budget, metavar="N",
                        help=f"objective evaluations per controller (default {budget})")
    parser.add_argument("--scenarios", type=integer("scenarios"), default=3, metavar="N",
                        help="tuning scenarios: the nominal machine plus N-1 draws (default 3)")
    parser.add_argument("--stroke-mm", type=positive_float("stroke-mm", STROKE_MAX_MM),
                        default=DEFAULT_TUNING_STROKE_MM,
                        help=f"stroke of the tuning runs, mm (default "
                        f"{DEFAULT_TUNING_STROKE_MM:g}; the first tooth cuts at 150 mm)")
    parser.add_argument("--seed", type=seed, default=1,
                        help="seed of the scenario draws and of the optimiser (default 1)")
    parser.add_argument("--gain-range", type=positive_float("gain-range"), default=GAIN_FACTOR,
                        metavar="F", help=f"gains are searched from default/F to default·F "
                        f"(default {GAIN_FACTOR:g}, every controller alike)")
    parser.add_argument("--rate-range", type=positive_float("rate-range"), default=RATE_FACTOR,
                        metavar="F", help=f"ASMPID's adaptation rates likewise (default "
                        f"{RATE_FACTOR:g})")
    parser.add_argument("--polish", choices=POLISH_METHODS, default="Nelder-Mead",
                        help="local method after differential evolution (default Nelder-Mead)")
    parser.add_argument("--workers", type=integer("workers"), default=os.cpu_count() or 1,
                        metavar="K", help="parallel runs (default: the cores of this machine)")
    parser.add_argument("--engine", choices=ENGINE_NAMES, default="local",
                        help="local process pool or a Dask cluster (default local)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="Dask scheduler address (tcp://host:8786); default: a local "
                        "cluster of --workers processes")
    parser.add_argument("--resume", action="store_true",
                        help="continue the sweep in --out: runs already done are not re-run")


def engine_from_args(args: argparse.Namespace) -> Engine:
    """The engine the options ask for."""
    if args.scheduler is not None and args.engine != "dask":
        raise EngineError("--scheduler needs --engine dask")
    return make_engine(args.engine, args.workers, args.scheduler)


def out_dir_from_args(args: argparse.Namespace, name: str) -> Path:
    """``--out`` or a dated folder under ``runs/``; --resume needs an explicit --out."""
    if args.out is not None:
        return Path(args.out)
    if args.resume:
        raise ResumeError("--resume needs --out DIR (the folder of the sweep to continue)")
    return Path("runs") / f"{name}-{datetime.now():%Y%m%d-%H%M%S}"


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``tune`` to the ``broach`` subcommands."""
    parser = sub.add_parser(
        "tune", help="optimise a controller's parameters by simulation",
        description="Tune one controller on lockstep runs of a scenario set (nominal machine "
        "plus mass, friction, stiffness, material and scatter draws): differential evolution "
        "then a local polish, runs in parallel, checkpointed; writes the tuned parameters as "
        "a configuration file and a report. Ctrl-C keeps the checkpoint; --resume continues.",
    )
    parser.add_argument("--controller", choices=CONTROLLERS, default="asmpid",
                        help="controller to tune (default asmpid)")
    add_sweep_options(parser, budget=60)
    parser.add_argument("--out", type=Path, default=None,
                        help="folder of the sweep (default runs/tune-<controller>-<date>-<time>)")
    parser.set_defaults(handler=run)


def print_result(console: Console, result: TuneResult, files: SweepFiles | None) -> None:
    """The tuned fields, the objective before and after, and the files written."""
    table = Table(title=f"{result.controller}: objective {result.start_cost:.4f} → "
                  f"{result.best_cost:.4f} ({result.improvement:.1%} lower)")
    for column in ("parameter", "start", "tuned", "range"):
        table.add_column(column, justify="left" if column == "parameter" else "right")
    for d in result.space.dimensions:
        table.add_row(d.field, f"{getattr(result.start_params, d.field):.4g}",
                      f"{getattr(result.best_params, d.field):.4g}",
                      f"{d.low:.3g}…{d.high:.3g}")
    console.print(table)
    console.print(f"{result.evaluations} evaluations: {result.runs_executed} runs executed, "
                  f"{result.runs_cached} from the checkpoint")
    if result.throughput is not None:
        console.print(result.throughput.text())
    if files is not None:
        console.print(f"tuned configuration: {files.config}\nreport: {files.report_md}")


def run(args: argparse.Namespace, console: Console) -> int:
    """Tune, print the result; 2 for bad options, 130 when interrupted."""
    try:
        out_dir = out_dir_from_args(args, f"tune-{args.controller}")
        settings = TuneSettings(args.controller, budget=args.budget, seed=args.seed,
                                polish=args.polish, gain_range=args.gain_range,
                                rate_range=args.rate_range)
        scenarios = tuning_scenarios(args.scenarios, args.seed, args.stroke_mm)
        engine = engine_from_args(args)
    except (ResumeError, EngineError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    try:
        with sigterm_as_interrupt():
            result, files = tune_in_folder(settings, scenarios, out_dir, engine,
                                           resume=args.resume, console=console)
    except (ResumeError, SpaceError) as exc:
        raise CommandError(str(exc)) from exc
    except KeyboardInterrupt:
        console.print(f"[yellow]interrupted: finished runs are kept in {out_dir}; continue "
                      f"with the same options plus --resume --out {out_dir}[/yellow]")
        return INTERRUPTED
    finally:
        engine.close()
    print_result(console, result, files)
    return 0
