"""A sweep in a folder: its checkpoint, a progress bar, the tuned file and the report.

The folder holds ``sweep.json`` (what was asked), ``cache.jsonl`` (every finished run: the
checkpoint), ``<controller>.toml`` (the tuned parameters) and ``tune-report.json``/``.md``
(the sweep's results and its throughput). Resuming needs the same sweep: a different one is
refused, naming what differs.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from tools.errors import ToolError
from tools.tuning.cache import EvaluationCache
from tools.tuning.engines import Engine
from tools.tuning.outputs import write_config, write_report
from tools.tuning.scenarios import Scenario
from tools.tuning.tuner import Progress as ProgressCallback
from tools.tuning.tuner import TuneResult, TuneSettings, tune

CACHE_NAME = "cache.jsonl"
SWEEP_NAME = "sweep.json"


class ResumeError(ToolError, ValueError):
    """A sweep cannot be resumed in this folder with these options."""


@dataclass(frozen=True)
class SweepFiles:
    """Where a sweep wrote its results."""

    config: Path
    report_json: Path
    report_md: Path
    cache: Path


def sweep_record(settings: TuneSettings, scenarios: Sequence[Scenario]) -> dict[str, Any]:
    """What identifies a sweep (a resumed one must match it)."""
    return {
        "controller": settings.controller, "budget": settings.budget, "seed": settings.seed,
        "de_share": settings.de_share, "population": settings.population_size(),
        "polish": settings.polish, "base": repr(settings.base),
        "gain_range": settings.gain_range, "rate_range": settings.rate_range,
        "weights": repr(settings.weights), "scenarios": [s.key() for s in scenarios],
    }


def _check_resume(out_dir: Path, record: dict[str, Any]) -> None:
    path = out_dir / SWEEP_NAME
    if not path.exists():
        raise ResumeError(f"{out_dir}: nothing to resume (no {SWEEP_NAME})")
    saved = json.loads(path.read_text(encoding="utf-8"))
    differ = [key for key in record if saved.get(key) != record[key]]
    if differ:
        raise ResumeError(f"{out_dir}: the sweep there differs in {', '.join(differ)}; "
                          f"resume with the options it was started with")


@contextmanager
def progress_bar(console: Console | None, label: str, total: float
                 ) -> Iterator[ProgressCallback | None]:
    """A rich progress bar over evaluations showing the best objective (None: no bar)."""
    if console is None:
        yield None
        return
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("best {task.fields[best]}"), TimeElapsedColumn(),
               TimeRemainingColumn())
    with Progress(*columns, console=console, transient=False) as bar:
        task = bar.add_task(label, total=total, best="—")

        def update(done: float, best: float) -> None:
            bar.update(task, completed=min(done, total),
                       best=f"{best:.4f}" if best < float("inf") else "—")

        yield update


def tune_in_folder(settings: TuneSettings, scenarios: Sequence[Scenario], out_dir: Path,
                   engine: Engine, resume: bool = False, console: Console | None = None
                   ) -> tuple[TuneResult, SweepFiles]:
    """Run (or resume) a sweep with its checkpoint in ``out_dir`` and write its results.

    Raises:
        ResumeError: ``resume`` and the folder holds no sweep or a different one.
        KeyboardInterrupt: interrupted; every finished run is kept in the checkpoint.
    """
    record = sweep_record(settings, scenarios)
    if resume:
        _check_resume(out_dir, record)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / SWEEP_NAME).write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    cache = EvaluationCache(out_dir / CACHE_NAME, resume=resume)
    try:
        label = f"tuning {settings.controller}"
        with progress_bar(console, label, settings.budget) as update:
            result = tune(settings, scenarios, engine, cache, update)
    finally:
        cache.close()
    config = write_config(out_dir / f"{settings.controller}.toml", result)
    report_json, report_md = write_report(out_dir, result, settings)
    return result, SweepFiles(config, report_json, report_md, out_dir / CACHE_NAME)
