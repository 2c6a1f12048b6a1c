"""The controller study: tune every controller alike, judge each on machines it never saw.

Every controller gets the same budget, the same seed and the same tuning scenarios. Then the
defaults and the tuned parameters of each are run on a held-out set (another random stream,
wider ranges, the full stroke) and compared on its median and worst case.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from controller_fw.control import CONTROLLER_NAMES, ControllerParams
from tools.bench import BenchResult
from tools.tuning.cache import EvaluationCache, task_key
from tools.tuning.engines import Engine
from tools.tuning.objective import (
    RunMetrics,
    RunTask,
    Weights,
    evaluate_run,
    failed_metrics,
    run_task,
)
from tools.tuning.scenarios import FULL_STROKE_MM, Scenario, holdout_scenarios, tuning_scenarios
from tools.tuning.session import progress_bar, tune_in_folder
from tools.tuning.space import GAIN_FACTOR, RATE_FACTOR
from tools.tuning.tuner import TuneResult, TuneSettings

VARIANTS = ("default", "tuned")
HOLDOUT_CACHE_NAME = "holdout-cache.jsonl"
ERROR_FIGURES = ("tracking_error_peak_mm", "tracking_error_rms_mm")


@dataclass(frozen=True)
class StudySettings:
    """What the study runs.

    Attributes:
        budget: objective evaluations per controller.
        tuning_count: tuning scenarios (the nominal machine and draws).
        tuning_stroke_mm: stroke of the tuning runs.
        holdout_count: held-out draws.
        holdout_stroke_mm: stroke of the held-out runs.
        seed: seed of the draws and of the optimiser.
        polish: local method after differential evolution.
        gain_range: search range factor of the gains, every controller alike.
        rate_range: search range factor of ASMPID's adaptation rates.
        controllers: the controllers compared, ASMPID first.
    """

    budget: int = 60
    tuning_count: int = 3
    tuning_stroke_mm: float = 400.0
    holdout_count: int = 10
    holdout_stroke_mm: float = FULL_STROKE_MM
    seed: int = 1
    polish: str = "Nelder-Mead"
    gain_range: float = GAIN_FACTOR
    rate_range: float = RATE_FACTOR
    controllers: tuple[str, ...] = CONTROLLER_NAMES

    def command(self) -> str:
        """The ``broach study`` options that give these settings (engine options aside)."""
        return (f"broach study --budget {self.budget} --scenarios {self.tuning_count} "
                f"--stroke-mm {self.tuning_stroke_mm:g} --holdout {self.holdout_count} "
                f"--holdout-stroke-mm {self.holdout_stroke_mm:g} --seed {self.seed} "
                f"--polish {self.polish} --gain-range {self.gain_range:g} "
                f"--rate-range {self.rate_range:g}")


@dataclass(frozen=True)
class Row:
    """The held-out figures of one controller with one parameter set.

    Attributes:
        controller: the controller.
        variant: ``"default"`` or ``"tuned"`` parameters.
        values: ``<figure>_median`` and ``<figure>_worst`` over the draws.
        fault_runs: draws with a fault.
        limit_runs: draws without a fault whose torque command reached the limit.
        infeasible_runs: draws the objective would call infeasible (fault, limit, NaN).
        runs: draws.
    """

    controller: str
    variant: str
    values: dict[str, float]
    fault_runs: int
    limit_runs: int
    infeasible_runs: int
    runs: int


@dataclass
class StudyResult:
    """Everything the study measured."""

    settings: StudySettings
    tuning: dict[str, TuneResult]
    holdout: tuple[Scenario, ...]
    runs: dict[tuple[str, str], list[RunMetrics]]
    rows: list[Row]
    statement: str
    files: dict[str, Path] = field(default_factory=dict)


def _stat(values: Sequence[float], kind: str) -> float:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return math.nan
    return float(np.median(finite)) if kind == "median" else float(max(finite))


def summarise(controller: str, variant: str, runs: Sequence[RunMetrics]) -> Row:
    """Median and worst case of the held-out figures of one parameter set."""
    columns = {
        "tracking_error_peak_mm": [m.tracking_error_peak_mm for m in runs],
        "tracking_error_rms_mm": [m.tracking_error_rms_mm for m in runs],
        "overshoot_mm": [m.overshoot_mm for m in runs],
        "torque_rms_nm": [m.torque_rms_nm for m in runs],
        "energy_per_cycle_kj": [m.energy_per_cycle_kj for m in runs],
    }
    values = {f"{name}_{kind}": _stat(v, kind)
              for name, v in columns.items() for kind in ("median", "worst")}
    faults = sum(1 for m in runs if m.faults)
    limits = sum(1 for m in runs if not m.faults and m.saturated_cycles > 0)
    infeasible = sum(1 for m in runs if not m.feasible)
    return Row(controller, variant, values, faults, limits, infeasible, len(runs))


def verdict(mine: Row, other: Row) -> tuple[str, int]:
    """``beat``, ``lost to`` or ``mixed`` against ``other``, and the error figures won.

    The order is the objective's: fewer infeasible draws (fault or torque limit) first; at
    equal counts, ``beat`` needs all four error figures (median and worst-case peak and RMS)
    lower and ``lost to`` all four higher.
    """
    keys = [f"{f}_{k}" for f in ERROR_FIGURES for k in ("median", "worst")]
    wins = sum(1 for k in keys if mine.values[k] < other.values[k])
    if mine.infeasible_runs != other.infeasible_runs:
        return ("beat" if mine.infeasible_runs < other.infeasible_runs else "lost to"), wins
    if wins == len(keys):
        return "beat", wins
    losses = sum(1 for k in keys if mine.values[k] > other.values[k])
    return ("lost to" if losses == len(keys) else "mixed"), wins


def compare(rows: Sequence[Row], challenger: str = "asmpid") -> str:
    """A plain statement of how the tuned challenger did against each tuned baseline."""
    tuned = {r.controller: r for r in rows if r.variant == "tuned"}
    if challenger not in tuned or len(tuned) < 2:
        return "No comparison: the study needs the challenger and at least one baseline."
    mine = tuned[challenger]
    details, beaten = [], []
    baselines = [n for n in tuned if n != challenger]
    for name in baselines:
        other = tuned[name]
        outcome, wins = verdict(mine, other)
        if outcome == "beat":
            beaten.append(name)
        worst, worst_other = (mine.values["tracking_error_peak_mm_worst"],
                              other.values["tracking_error_peak_mm_worst"])
        details.append(
            f"against {name}: {mine.infeasible_runs} vs {other.infeasible_runs} draws "
            f"infeasible (fault or torque limit), lower on {wins} of 4 error figures "
            f"(worst-case peak {worst * 1e3:.1f} µm vs {worst_other * 1e3:.1f} µm): "
            f"{outcome}")
    who = challenger.upper()
    if len(beaten) == len(baselines):
        overall = f"Tuned {who} beat every tuned baseline on the held-out set"
    elif beaten:
        rest = ", ".join(n for n in baselines if n not in beaten)
        overall = f"Tuned {who} beat {', '.join(beaten)} but not {rest} on the held-out set"
    else:
        overall = f"Tuned {who} did not beat the tuned baselines on the held-out set"
    return f"{overall}, as measured on {mine.runs} draws ({'; '.join(details)})."


def _holdout_runs(tasks: dict[tuple[str, str], list[RunTask]], engine: Engine,
                  cache: EvaluationCache, console: Console | None
                  ) -> dict[tuple[str, str], list[RunMetrics]]:
    flat = [task for group in tasks.values() for task in group]
    missing = {task_key(t): t for t in flat if cache.get(task_key(t)) is None}
    with progress_bar(console, "held-out runs", len(flat)) as update:
        done = len(flat) - len(missing)
        for key, metrics in zip(missing, engine.map(evaluate_run, list(missing.values())),
                                strict=True):
            cache.put(key, metrics)
            done += 1
            if update is not None:
                update(done, math.inf)
        if update is not None:
            update(len(flat), math.inf)
    return {group: [cache.get(task_key(t)) or failed_metrics("lost") for t in ts]
            for group, ts in tasks.items()}


def run_study(settings: StudySettings, out_dir: Path, engine: Engine, resume: bool = False,
              console: Console | None = None) -> StudyResult:
    """Tune each controller, run defaults and tuned parameters on the held-out set."""
    from tools.tuning.study_plots import plot_distributions, plot_worst_traces

    scenarios = tuning_scenarios(settings.tuning_count, settings.seed, settings.tuning_stroke_mm)
    tuning: dict[str, TuneResult] = {}
    for name in settings.controllers:
        tune_settings = TuneSettings(name, budget=settings.budget, seed=settings.seed,
                                     polish=settings.polish, gain_range=settings.gain_range,
                                     rate_range=settings.rate_range)
        tuning[name], _ = tune_in_folder(tune_settings, scenarios, out_dir / f"tune-{name}",
                                         engine, resume=resume, console=console)
    holdout = holdout_scenarios(settings.holdout_count, settings.seed,
                                settings.holdout_stroke_mm)
    params: dict[tuple[str, str], ControllerParams] = {}
    for name, result in tuning.items():
        params[(name, "default")] = result.start_params
        params[(name, "tuned")] = result.best_params
    tasks = {group: [RunTask(group[0], p, s) for s in holdout] for group, p in params.items()}
    cache = EvaluationCache(out_dir / HOLDOUT_CACHE_NAME, resume=resume)
    try:
        runs = _holdout_runs(tasks, engine, cache, console)
    finally:
        cache.close()
    rows = [summarise(c, v, runs[(c, v)]) for c in settings.controllers for v in VARIANTS]
    statement = compare(rows)
    study = StudyResult(settings, tuning, holdout, runs, rows, statement)
    worst = {name: worst_case(tasks[(name, "tuned")], runs[(name, "tuned")])
             for name in settings.controllers}
    study.files["distributions"] = plot_distributions(out_dir / "study-errors.png", study)
    study.files["worst_traces"] = plot_worst_traces(out_dir / "study-worst-trace.png", worst)
    write_study(out_dir, study)
    return study


def worst_case(tasks: Sequence[RunTask], runs: Sequence[RunMetrics]
               ) -> tuple[Scenario, BenchResult, RunMetrics]:
    """The worst held-out draw (infeasible first, then by peak error), rerun with its trace."""

    def badness(m: RunMetrics) -> tuple[bool, float]:
        peak = m.tracking_error_peak_mm
        return (not m.feasible, peak if math.isfinite(peak) else math.inf)

    index = max(range(len(runs)), key=lambda k: badness(runs[k]))
    return tasks[index].scenario, run_task(tasks[index]), runs[index]


ROW_FIGURES = (
    ("peak error median, µm", "tracking_error_peak_mm_median", 1e3, 1),
    ("peak error worst, µm", "tracking_error_peak_mm_worst", 1e3, 1),
    ("RMS error median, µm", "tracking_error_rms_mm_median", 1e3, 2),
    ("RMS error worst, µm", "tracking_error_rms_mm_worst", 1e3, 2),
    ("overshoot median, µm", "overshoot_mm_median", 1e3, 1),
    ("overshoot worst, µm", "overshoot_mm_worst", 1e3, 1),
    ("torque RMS median, N·m", "torque_rms_nm_median", 1.0, 1),
    ("energy/cycle median, kJ", "energy_per_cycle_kj_median", 1.0, 1),
)


def table_rows(result: StudyResult) -> list[list[str]]:
    """The study table as text cells: controller, parameters, figures, faults, objective."""
    out = []
    for row in result.rows:
        tuning = result.tuning[row.controller]
        objective = tuning.best_cost if row.variant == "tuned" else tuning.start_cost
        cells = [row.controller, row.variant]
        cells += [f"{row.values[key] * scale:.{digits}f}" for _, key, scale, digits
                  in ROW_FIGURES]
        cells += [f"{row.fault_runs}/{row.runs}", f"{row.limit_runs}/{row.runs}",
                  f"{objective:.4f}"]
        out.append(cells)
    return out


TABLE_HEADER = ["controller", "parameters", *(label for label, *_ in ROW_FIGURES),
                "faults", "torque limit", "tuning objective"]


def study_record(result: StudyResult) -> dict[str, Any]:
    """The study as plain values."""
    s = result.settings
    return {
        "command": s.command(),
        "settings": {"budget": s.budget, "tuning_count": s.tuning_count,
                     "tuning_stroke_mm": s.tuning_stroke_mm,
                     "holdout_count": s.holdout_count, "holdout_stroke_mm": s.holdout_stroke_mm,
                     "seed": s.seed, "polish": s.polish, "gain_range": s.gain_range,
                     "rate_range": s.rate_range, "controllers": list(s.controllers)},
        "weights": Weights().__dict__,
        "tuning": {name: {"objective_start": t.start_cost, "objective_tuned": t.best_cost,
                          "evaluations": t.evaluations,
                          "tuned": {d: getattr(t.best_params, d) for d in t.space.names}}
                   for name, t in result.tuning.items()},
        "holdout": [sc.describe() for sc in result.holdout],
        "rows": [{"controller": r.controller, "variant": r.variant, **r.values,
                  "fault_runs": r.fault_runs, "limit_runs": r.limit_runs,
                  "infeasible_runs": r.infeasible_runs, "runs": r.runs} for r in result.rows],
        "runs": {f"{c}/{v}": [m.to_json() for m in ms] for (c, v), ms in result.runs.items()},
        "statement": result.statement,
    }


def write_study(out_dir: Path, result: StudyResult) -> None:
    """Write ``study.json`` and ``study.md``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out_dir / "study.json", out_dir / "study.md"
    json_path.write_text(json.dumps(study_record(result), indent=2) + "\n", encoding="utf-8")
    s = result.settings
    lines = [
        "# Controller study", "",
        f"Each controller tuned with {s.budget} evaluations on {s.tuning_count} scenario(s) "
        f"({s.tuning_stroke_mm:g} mm stroke, seed {s.seed}); judged on {s.holdout_count} "
        f"held-out draws ({s.holdout_stroke_mm:g} mm stroke, wider ranges).", "",
        f"    {s.command()}", "",
        "| " + " | ".join(TABLE_HEADER) + " |",
        "|---|---|" + "---:|" * (len(TABLE_HEADER) - 2),
    ]
    lines += ["| " + " | ".join(cells) + " |" for cells in table_rows(result)]
    lines += ["", result.statement, "",
              "![error distributions](study-errors.png)", "",
              "![worst case](study-worst-trace.png)"]
    md_path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    result.files |= {"json": json_path, "markdown": md_path}
