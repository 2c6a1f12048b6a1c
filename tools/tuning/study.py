"""The controller study: tune every controller alike, judge each on machines it never saw.

Every controller gets the same budget and is tuned the same number of times (the repeats):
repeat k of every controller runs on the same tuning scenarios with the same seed. Then the
defaults and every repeat's tuned parameters are run on a held-out set (another random
stream, wider ranges, the full stroke) and compared on its median and worst case.

A finite budget finds different parameters for different seeds and tuning scenarios, so
one tuning is one draw of what tuning gives. The repeats sample that spread: each has its
own seed (:func:`repeat_seeds`, random stream :data:`REPEAT_STREAM` of the master seed),
which draws its tuning scenarios and seeds its optimiser, as a master seed would for a
single tuning.

The study is pre-registered: before it runs any scenario it writes ``study.json`` with its
verdict rule (:data:`VERDICT_RULE`), the master seed, the repeats and their seeds, every
scenario's seed and draw, the scenario ranges and the budget; the results are added to the
same file at the end, and a resumed study must have the same registration. The verdict
(:mod:`tools.tuning.verdict`) compares two-level bootstrap intervals (the repeats resampled,
then the held-out draws), so each interval covers the spread of the tuning as well as that of
the draws: a law is named better only when its intervals and the other's do not overlap;
otherwise the two are "not distinguishable".
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from controller_fw.control import (
    COMPARED_NAMES,
    CONTROLLER_NAMES,
    ControllerParams,
    default_params,
)
from rig.lockstep import BenchResult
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
from tools.tuning.scenarios import (
    FULL_STROKE_MM,
    HOLDOUT_RANGES,
    TUNING_RANGES,
    Scenario,
    holdout_scenarios,
    tuning_scenarios,
)
from tools.tuning.session import SWEEP_NAME, ResumeError, progress_bar, tune_in_folder
from tools.tuning.space import GAIN_FACTOR, RATE_FACTOR
from tools.tuning.throughput import Throughput, ThroughputMeter, combined, markdown_lines
from tools.tuning.tuner import TuneResult, TuneSettings
from tools.tuning.verdict import (
    BOOTSTRAP_STREAM,
    UNTUNED,
    VERDICT_FIGURES,
    Row,
    compare,
    outcomes,
    resample_indices,
    summarise,
)

VARIANTS = ("default", "tuned")
HOLDOUT_CACHE_NAME = "holdout-cache.jsonl"
STUDY_NAME = "study.json"
REPEAT_STREAM = 3
"""Random stream of the tuning repeats' seeds."""
DEFAULT_BUDGET = 10
"""Objective evaluations per controller and repeat of ``broach study``: with the default
repeats a controller gets 60 evaluations in all, what its one tuning had before the repeats,
spent on sampling the tuning's spread instead of on a longer single search."""
DEFAULT_REPEATS = 6
"""Tunings per controller of ``broach study``: the fewest whose lowest and highest figures
cover the median of the tuning's outcomes with 95 % probability whatever their distribution
(1 − 2^(1−R) ≥ 0.95), so that the median's interval can hold its coverage (with three, a
tuning that lands in one of two modes half the time gives all three in one mode for one
master seed in four); each repeat adds a tuning of every controller to the run time."""

VERDICT_RULE = (
    "Each controller is tuned {repeats} time(s) with the same budget; repeat k has its own "
    "seed, the k-th integer drawn from random stream {repeat_stream} of the master seed, "
    "which draws that repeat's tuning scenarios (as a master seed does) and seeds its "
    "optimiser, and repeat k of every controller uses the same tuning scenarios. Every "
    "repeat's tuned parameters are judged on the held-out draws on four figures: median and "
    "worst case over the draws of the peak and of the RMS tracking error in the cut. A "
    "controller's figure is the median over its repeats of the per-repeat figure (a "
    "controller that is not tuned has one parameter set, its only repeat). A draw that is "
    "infeasible (a fault, the torque command at its limit, or a figure not finite) counts "
    "as +infinity in every figure. Each figure gets a {confidence:g} % percentile two-level "
    "bootstrap interval from {resamples} resamples: each resample draws the repeats with "
    "replacement, then the held-out draws with replacement, and takes the median over the "
    "resampled repeats of each one's figure on the resampled draws, so the interval covers "
    "the spread of the tuning (seed and tuning scenarios) and that of the draws (the same "
    "resampled repeats and draws for every controller, random stream {stream} of the master "
    "seed; the lower bound rounded down and the upper bound up to a resampled value). "
    "Against each baseline: the challenger is 'better' when on at least one figure its "
    "interval lies wholly below the baseline's and on no figure wholly above it; 'worse' in "
    "the mirror case; 'mixed' when both happen; 'not distinguishable' when every figure's "
    "two intervals overlap (touching counts as overlapping). Nothing else (defaults, "
    "objective, overshoot, torque, energy) enters the verdict."
)
"""The verdict rule, written into ``study.json`` before any run (with its parameters)."""


@dataclass(frozen=True)
class StudySettings:
    """What the study runs.

    Attributes:
        budget: objective evaluations per controller and repeat.
        tuning_count: tuning scenarios of each repeat (the nominal machine and draws).
        tuning_stroke_mm: stroke of the tuning runs.
        holdout_count: held-out draws.
        holdout_stroke_mm: stroke of the held-out runs.
        seed: the master seed: held-out draws, repeats' seeds, bootstrap.
        polish: local method after differential evolution.
        gain_range: search range factor of the gains, every controller alike.
        rate_range: search range factor of ASMPID's adaptation rates.
        controllers: the controllers compared, the challenger (ASMPID) first.
        confidence: the bootstrap intervals' coverage, %.
        resamples: bootstrap resamples.
        repeats: tunings per controller, each with its own seed and tuning scenarios.
    """

    budget: int = DEFAULT_BUDGET
    tuning_count: int = 3
    tuning_stroke_mm: float = 400.0
    holdout_count: int = 10
    holdout_stroke_mm: float = FULL_STROKE_MM
    seed: int = 1
    polish: str = "Nelder-Mead"
    gain_range: float = GAIN_FACTOR
    rate_range: float = RATE_FACTOR
    controllers: tuple[str, ...] = COMPARED_NAMES
    confidence: float = 95.0
    resamples: int = 2000
    repeats: int = DEFAULT_REPEATS

    def __post_init__(self) -> None:
        unknown = [c for c in self.controllers if c not in CONTROLLER_NAMES]
        if unknown or len(set(self.controllers)) != len(self.controllers) or len(
                self.controllers) < 2:
            raise ValueError(f"controllers must be two or more of {', '.join(CONTROLLER_NAMES)}"
                             f", each once, got {', '.join(self.controllers) or '(none)'}")
        if not 0.0 < self.confidence < 100.0:
            raise ValueError(f"confidence must be in (0, 100) %, got {self.confidence}")
        if self.resamples < 100:
            raise ValueError(f"resamples must be >= 100, got {self.resamples}")
        if self.repeats < 1:
            raise ValueError(f"repeats must be >= 1, got {self.repeats}")

    def rule(self) -> str:
        """The verdict rule with these settings' parameters."""
        return VERDICT_RULE.format(confidence=self.confidence, resamples=self.resamples,
                                   stream=BOOTSTRAP_STREAM, repeats=self.repeats,
                                   repeat_stream=REPEAT_STREAM)

    def command(self) -> str:
        """The ``broach study`` options that give these settings (engine options aside)."""
        return (f"broach study --budget {self.budget} --scenarios {self.tuning_count} "
                f"--stroke-mm {self.tuning_stroke_mm:g} --holdout {self.holdout_count} "
                f"--holdout-stroke-mm {self.holdout_stroke_mm:g} --seed {self.seed} "
                f"--polish {self.polish} --gain-range {self.gain_range:g} "
                f"--rate-range {self.rate_range:g} --repeats {self.repeats}"
                + (f" --confidence {self.confidence:g}" if self.confidence != 95.0 else "")
                + (f" --resamples {self.resamples}" if self.resamples != 2000 else "")
                + (f" --controllers {','.join(self.controllers)}"
                   if self.controllers != COMPARED_NAMES else ""))

    def as_dict(self) -> dict[str, Any]:
        """The settings as plain values."""
        return {"budget": self.budget, "tuning_count": self.tuning_count,
                "tuning_stroke_mm": self.tuning_stroke_mm, "holdout_count": self.holdout_count,
                "holdout_stroke_mm": self.holdout_stroke_mm, "seed": self.seed,
                "polish": self.polish, "gain_range": self.gain_range,
                "rate_range": self.rate_range, "controllers": list(self.controllers),
                "confidence": self.confidence, "resamples": self.resamples,
                "repeats": self.repeats}


def repeat_seeds(seed: int, repeats: int) -> tuple[int, ...]:
    """The seeds of the tuning repeats: integers in 1..2**31-1 drawn one by one from random
    stream :data:`REPEAT_STREAM` of the master seed (more repeats keep the first ones)."""
    rng = np.random.default_rng([seed, REPEAT_STREAM])
    return tuple(int(rng.integers(1, 2**31)) for _ in range(repeats))


def repeat_scenarios(settings: StudySettings) -> tuple[tuple[Scenario, ...], ...]:
    """Each repeat's tuning scenarios, drawn from its seed as from a master seed."""
    return tuple(tuning_scenarios(settings.tuning_count, s, settings.tuning_stroke_mm)
                 for s in repeat_seeds(settings.seed, settings.repeats))


RepeatRuns = list[list[RunMetrics]]
"""Held-out runs of one row: one list of draws per repeat (one repeat for the defaults)."""


@dataclass
class StudyResult:
    """Everything the study measured."""

    settings: StudySettings
    tuning: dict[str, list[TuneResult]]
    """Each tuned controller's sweeps, one per repeat."""
    holdout: tuple[Scenario, ...]
    runs: dict[tuple[str, str], RepeatRuns]
    rows: list[Row]
    statement: str
    files: dict[str, Path] = field(default_factory=dict)
    outcomes: dict[str, str] = field(default_factory=dict)
    """The verdict against each baseline (``better``, ``worse``, ``mixed``,
    ``not distinguishable``)."""
    registration: dict[str, Any] = field(default_factory=dict)
    """What ``study.json`` registered before the runs."""
    repeat_rows: list[Row] = field(default_factory=list)
    """Each tuned controller's figures per repeat (``repeat k``), without intervals."""
    throughput: dict[str, Throughput] = field(default_factory=dict)
    """Runs per minute (timing, not decided by the seed): ``total``, and its parts
    ``tuning`` (every sweep) and ``held_out``."""




def registration(settings: StudySettings, tuning: Sequence[Sequence[Scenario]],
                 holdout: Sequence[Scenario]) -> dict[str, Any]:
    """What the study commits to before it runs: rule, seeds, ranges, budget, repeats and
    scenarios (``tuning``: each repeat's tuning scenarios)."""
    s = settings
    return {
        "command": s.command(),
        "verdict_rule": s.rule(),
        "verdict_figures": list(VERDICT_FIGURES),
        "challenger": s.controllers[0],
        "baselines": list(s.controllers[1:]),
        "untuned": [c for c in s.controllers if c in UNTUNED],
        "confidence_pct": s.confidence,
        "bootstrap_resamples": s.resamples,
        "bootstrap_stream": BOOTSTRAP_STREAM,
        "master_seed": s.seed,
        "budget": s.budget,
        "repeats": s.repeats,
        "repeat_stream": REPEAT_STREAM,
        "repeat_seeds": list(repeat_seeds(s.seed, s.repeats)),
        "settings": s.as_dict(),
        "weights": Weights().__dict__,
        "scenario_ranges": {"tuning": asdict(TUNING_RANGES), "holdout": asdict(HOLDOUT_RANGES)},
        "scenario_seeds": {"tuning": [[sc.seed for sc in repeat] for repeat in tuning],
                           "holdout": [sc.seed for sc in holdout]},
        "tuning_scenarios": [[sc.describe() for sc in repeat] for repeat in tuning],
        "holdout_scenarios": [sc.describe() for sc in holdout],
    }


def _plain(value: Any) -> Any:
    """``value`` as JSON reads it back (tuples become lists)."""
    return json.loads(json.dumps(value))


def register_study(out_dir: Path, record: Mapping[str, Any], resume: bool = False
                   ) -> dict[str, Any]:
    """Write ``study.json`` with the registration (status ``registered``) before any run.

    Resuming keeps the folder's registration and its time, and refuses a different one.

    Raises:
        ResumeError: ``resume`` and the folder holds no registered study or another one.
    """
    path = out_dir / STUDY_NAME
    record = _plain(_json_safe(record))
    registered = datetime.now(UTC).isoformat(timespec="seconds")
    if resume:
        if not path.exists():
            raise ResumeError(f"{out_dir}: nothing to resume (no {STUDY_NAME})")
        saved = json.loads(path.read_text(encoding="utf-8"))
        before = saved.get("registration", {})
        differ = [k for k in record if before.get(k) != record[k]]
        if differ:
            raise ResumeError(f"{out_dir}: the study registered there differs in "
                              f"{', '.join(differ)}; resume with the options it was "
                              "registered with")
        registered = saved.get("registered_utc", registered)
    out_dir.mkdir(parents=True, exist_ok=True)
    head = {"status": "registered", "registered_utc": registered, "registration": record}
    _write_json(path, head)
    return head


def _json_safe(value: Any) -> Any:
    """``value`` with every float that is not finite as None (JSON has no NaN, no inf)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def _write_json(path: Path, record: Mapping[str, Any]) -> None:
    """Write ``record`` whole or not at all (a temporary file swapped in)."""
    fresh = path.with_name(path.name + ".tmp")
    text = json.dumps(_json_safe(record), indent=2, allow_nan=False)
    fresh.write_text(text + "\n", encoding="utf-8")
    fresh.replace(path)


Tasks = dict[tuple[str, str], list[list[RunTask]]]
"""Held-out runs of each row: one list of draws per repeat."""


def _holdout_runs(tasks: Tasks, engine: Engine, cache: EvaluationCache,
                  console: Console | None
                  ) -> tuple[dict[tuple[str, str], RepeatRuns], Throughput]:
    meter = ThroughputMeter(engine.name, engine.workers)
    flat = [task for group in tasks.values() for repeat in group for task in repeat]
    missing = {task_key(t): t for t in flat if cache.get(task_key(t)) is None}
    meter.cached(len({task_key(t) for t in flat}) - len(missing))  # a shared run once
    meter.batch(len(missing))
    with progress_bar(console, "held-out runs", len(flat)) as update:
        done = len(flat) - len(missing)
        for key, metrics in zip(missing, engine.map(evaluate_run, list(missing.values())),
                                strict=True):
            cache.put(key, metrics)
            meter.executed(metrics)
            done += 1
            if update is not None:
                update(done, math.inf)
        if update is not None:
            update(len(flat), math.inf)
    runs = {group: [[cache.get(task_key(t)) or failed_metrics("lost") for t in repeat]
                    for repeat in ts] for group, ts in tasks.items()}
    return runs, meter.result()


def _tune_repeats(settings: StudySettings, tuning: Sequence[Sequence[Scenario]],
                  out_dir: Path, engine: Engine, resume: bool, console: Console | None
                  ) -> dict[str, list[TuneResult]]:
    """Tune every tuned controller once per repeat, each sweep in
    ``tune-<controller>/repeat-<k>`` (resumable on its own)."""
    seeds = repeat_seeds(settings.seed, settings.repeats)
    results: dict[str, list[TuneResult]] = {}
    for name in settings.controllers:
        if name in UNTUNED:
            continue
        results[name] = []
        for k, (seed, scenarios) in enumerate(zip(seeds, tuning, strict=True), start=1):
            if console is not None:
                console.print(f"{name}, repeat {k} of {settings.repeats} (seed {seed})")
            tune_settings = TuneSettings(name, budget=settings.budget, seed=seed,
                                         polish=settings.polish, gain_range=settings.gain_range,
                                         rate_range=settings.rate_range)
            folder = out_dir / f"tune-{name}" / f"repeat-{k}"
            # A sweep the interrupted study never reached starts afresh.
            result, _ = tune_in_folder(tune_settings, scenarios, folder, engine,
                                       resume=resume and (folder / SWEEP_NAME).exists(),
                                       console=console)
            results[name].append(result)
    return results


def run_study(settings: StudySettings, out_dir: Path, engine: Engine, resume: bool = False,
              console: Console | None = None) -> StudyResult:
    """Register the study in ``study.json``, tune each controller once per repeat, run the
    defaults and every repeat's tuned parameters on the held-out set, judge them by the
    registered rule."""
    from tools.tuning.study_plots import plot_distributions, plot_worst_traces

    tuning_sets = repeat_scenarios(settings)
    holdout = holdout_scenarios(settings.holdout_count, settings.seed,
                                settings.holdout_stroke_mm)
    head = register_study(out_dir, registration(settings, tuning_sets, holdout), resume)
    if console is not None:
        console.print(f"registered before any run: {out_dir / STUDY_NAME} (verdict rule, "
                      f"master seed {settings.seed}, {settings.repeats} tuning repeat(s) and "
                      f"their seeds, scenario seeds and ranges, budget {settings.budget})")
    tuning = _tune_repeats(settings, tuning_sets, out_dir, engine, resume, console)
    params: dict[tuple[str, str], list[ControllerParams]] = {}
    for name in settings.controllers:
        if name in UNTUNED:
            params[(name, "default")] = params[(name, "tuned")] = [default_params(name)]
        else:
            params[(name, "default")] = [tuning[name][0].start_params]
            params[(name, "tuned")] = [t.best_params for t in tuning[name]]
    tasks = {group: [[RunTask(UNTUNED.get(group[0], group[0]), p, s) for s in holdout]
                     for p in ps] for group, ps in params.items()}
    cache = EvaluationCache(out_dir / HOLDOUT_CACHE_NAME, resume=resume)
    try:
        runs, held_out = _holdout_runs(tasks, engine, cache, console)
    finally:
        cache.close()
    tuned = combined((t.throughput for ts in tuning.values() for t in ts
                      if t.throughput is not None), engine.name)
    throughput = {"total": combined((tuned, held_out), engine.name), "tuning": tuned,
                  "held_out": held_out}
    resamples = resample_indices(len(holdout), settings.resamples, settings.seed,
                                 settings.repeats)
    rows = [summarise(c, v, runs[(c, v)], resamples, settings.confidence)
            for c in settings.controllers for v in VARIANTS]
    repeat_rows = [summarise(c, f"repeat {k}", [repeat])
                   for c in settings.controllers if c in tuning and settings.repeats > 1
                   for k, repeat in enumerate(runs[(c, "tuned")], start=1)]
    challenger = settings.controllers[0]
    statement = compare(rows, challenger, settings.confidence)
    study = StudyResult(settings, tuning, holdout, runs, rows, statement,
                        outcomes=outcomes(rows, challenger), registration=head,
                        repeat_rows=repeat_rows, throughput=throughput)
    worst = {}
    for name in settings.controllers:
        repeats = runs[(name, "tuned")]
        flat_tasks = [t for repeat in tasks[(name, "tuned")] for t in repeat]
        flat_runs = [m for repeat in repeats for m in repeat]
        scenario, trace, metrics = worst_case(flat_tasks, flat_runs)
        index = next(i for i, m in enumerate(flat_runs) if m is metrics)
        label = (f"{name} tuned, repeat {index // len(holdout) + 1}" if len(repeats) > 1
                 else f"{name} tuned")
        worst[label] = (scenario, trace, metrics)
    study.files["distributions"] = plot_distributions(
        out_dir / "study-errors.png", settings.controllers, study.runs, len(study.holdout),
        settings.repeats)
    study.files["worst_traces"] = plot_worst_traces(out_dir / "study-worst-trace.png", worst)
    write_study(out_dir, study)
    return study


def worst_case(tasks: Sequence[RunTask], runs: Sequence[RunMetrics]
               ) -> tuple[Scenario, BenchResult, RunMetrics]:
    """The worst held-out run (infeasible first, then by peak error), rerun with its trace."""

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


def _cell(row: Row, key: str, scale: float, digits: int) -> str:
    """A figure's cell: the verdict's estimate and interval where it has one."""

    def text(value: float) -> str:
        return f"{value * scale:.{digits}f}" if math.isfinite(value) else "∞"

    interval = row.intervals.get(key)
    if interval is None:
        return text(row.values[key])
    return f"{text(interval.estimate)} [{text(interval.low)}, {text(interval.high)}]"


def objective_text(costs: Sequence[float]) -> str:
    """``0.5846``, or over several repeats their median and range: ``0.5846 (0.50–0.69)``."""
    if len(costs) == 1 or min(costs) == max(costs):
        return f"{costs[0]:.4f}"
    return f"{float(np.median(costs)):.4f} ({min(costs):.4f}–{max(costs):.4f})"


def _table_row(result: StudyResult, row: Row) -> list[str]:
    tuning = result.tuning.get(row.controller)
    if tuning is None:
        objective = "— (not tuned)"
        variant = "tuned (= default)" if row.variant == "tuned" else row.variant
    elif row.variant == "default":
        objective, variant = objective_text([t.start_cost for t in tuning]), "default"
    elif row.variant == "tuned":
        objective = objective_text([t.best_cost for t in tuning])
        variant = f"tuned, median of {row.repeats}" if row.repeats > 1 else "tuned"
    else:
        k = int(row.variant.removeprefix("repeat "))
        objective, variant = f"{tuning[k - 1].best_cost:.4f}", f"  {row.variant}"
    cells = [row.controller, variant]
    cells += [_cell(row, key, scale, digits) for _, key, scale, digits in ROW_FIGURES]
    cells += [f"{row.fault_runs}/{row.runs}", f"{row.limit_runs}/{row.runs}", objective]
    return cells


def table_rows(result: StudyResult) -> list[list[str]]:
    """The study table as text cells: controller, parameters, figures (the verdict's with
    their bootstrap intervals), faults, objective. Each tuned row (the median over the
    repeats) is followed by its repeats' rows (figures over the draws, no interval); the
    objective of a row over several repeats is their median and range."""
    out = []
    for row in result.rows:
        out.append(_table_row(result, row))
        if row.variant == "tuned":
            out += [_table_row(result, r) for r in result.repeat_rows
                    if r.controller == row.controller]
    return out


TABLE_HEADER = ["controller", "parameters", *(label for label, *_ in ROW_FIGURES),
                "faults", "torque limit", "tuning objective"]


def _row_record(row: Row) -> dict[str, Any]:
    return {"controller": row.controller, "variant": row.variant, **row.values,
            "intervals": {k: i.to_json() for k, i in row.intervals.items()},
            "fault_runs": row.fault_runs, "limit_runs": row.limit_runs,
            "infeasible_runs": row.infeasible_runs, "runs": row.runs,
            "repeats": row.repeats}


def _throughput_record(parts: Mapping[str, Throughput]) -> dict[str, Any] | None:
    """The total throughput with its parts under ``parts`` (None: not measured)."""
    if "total" not in parts:
        return None
    return parts["total"].to_json() | {
        "parts": {name: t.to_json(described=False) for name, t in parts.items()
                  if name != "total"}}


def study_record(result: StudyResult) -> dict[str, Any]:
    """The study as plain values: its registration, unchanged, then what it measured."""
    s = result.settings
    head = result.registration or {"registered_utc": None,
                                   "registration": registration(s, (), result.holdout)}
    seeds = repeat_seeds(s.seed, s.repeats)
    return {
        "status": "complete",
        "registered_utc": head.get("registered_utc"),
        "registration": head["registration"],
        "command": s.command(),
        "settings": s.as_dict(),
        "weights": Weights().__dict__,
        "tuning": {name: [{"repeat": k, "seed": seed, "objective_start": t.start_cost,
                           "objective_tuned": t.best_cost, "evaluations": t.evaluations,
                           "tuned": {d: getattr(t.best_params, d) for d in t.space.names}}
                          for k, (seed, t) in enumerate(zip(seeds, ts, strict=True),
                                                        start=1)]
                   for name, ts in result.tuning.items()},
        "holdout": [sc.describe() for sc in result.holdout],
        "rows": [_row_record(r) for r in result.rows],
        "repeat_rows": [_row_record(r) for r in result.repeat_rows],
        "runs": {f"{c}/{v}": [[m.to_json() for m in repeat] for repeat in ms]
                 for (c, v), ms in result.runs.items()},
        "outcomes": result.outcomes,
        "statement": result.statement,
        "throughput": _throughput_record(result.throughput),
    }


def write_study(out_dir: Path, result: StudyResult) -> None:
    """Write ``study.json`` and ``study.md``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out_dir / STUDY_NAME, out_dir / "study.md"
    _write_json(json_path, study_record(result))
    s = result.settings
    seeds = ", ".join(str(v) for v in repeat_seeds(s.seed, s.repeats))
    lines = [
        "# Controller study", "",
        f"Each controller tuned {s.repeats} time(s) (repeat seeds {seeds}, each with its own "
        f"{s.tuning_count} tuning scenario(s), {s.tuning_stroke_mm:g} mm stroke) with "
        f"{s.budget} evaluations each, master seed {s.seed}; judged on {s.holdout_count} "
        f"held-out draws ({s.holdout_stroke_mm:g} mm stroke, wider ranges). "
        f"{table_legend(s)}", "",
        f"    {s.command()}", "",
        f"Verdict rule (registered in study.json before the runs): {s.rule()}", "",
        "| " + " | ".join(TABLE_HEADER) + " |",
        "|---|---|" + "---:|" * (len(TABLE_HEADER) - 2),
    ]
    lines += ["| " + " | ".join(cells) + " |" for cells in table_rows(result)]
    lines += ["", result.statement, ""]
    total = result.throughput.get("total")
    if total is not None:
        lines += markdown_lines(total, "; the tuning sweeps and the held-out runs, not "
                                "the bootstrap, the plots or the worst cases' reruns for "
                                "their traces")
    lines += ["![error distributions](study-errors.png)", "",
              "![worst case](study-worst-trace.png)"]
    md_path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    result.files |= {"json": json_path, "markdown": md_path}


def table_legend(settings: StudySettings) -> str:
    """What the table's error figures are."""
    s = settings
    if s.repeats == 1:
        return f"Error figures, µm: estimate [{s.confidence:g} % bootstrap interval]."
    return (f"Error figures, µm: default rows over the draws; tuned rows the median over "
            f"the {s.repeats} repeats of each repeat's figure [{s.confidence:g} % two-level "
            f"bootstrap interval over repeats and draws]; repeat rows that repeat's figure "
            f"over the draws; the objective of a row over several repeats is their median "
            f"(range).")
