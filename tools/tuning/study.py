"""The controller study: tune every controller alike, judge each on machines it never saw.

Every controller gets the same budget, the same seed and the same tuning scenarios. Then the
defaults and the tuned parameters of each are run on a held-out set (another random stream,
wider ranges, the full stroke) and compared on its median and worst case.

The study is pre-registered: before it runs any scenario it writes ``study.json`` with its
verdict rule (:data:`VERDICT_RULE`), the master seed, every scenario's seed and draw, the
scenario ranges and the budget; the results are added to the same file at the end, and a
resumed study must have the same registration. The verdict compares bootstrap intervals over
the held-out draws (:func:`verdict`): a law is named better only when its intervals and the
other's do not overlap; otherwise the two are "not distinguishable".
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
import numpy.typing as npt
from rich.console import Console

from controller_fw.control import (
    COMPARED_NAMES,
    CONTROLLER_NAMES,
    ControllerParams,
    default_params,
)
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
from tools.tuning.scenarios import (
    FULL_STROKE_MM,
    HOLDOUT_RANGES,
    TUNING_RANGES,
    Scenario,
    holdout_scenarios,
    tuning_scenarios,
)
from tools.tuning.session import ResumeError, progress_bar, tune_in_folder
from tools.tuning.space import GAIN_FACTOR, RATE_FACTOR
from tools.tuning.tuner import TuneResult, TuneSettings

VARIANTS = ("default", "tuned")
HOLDOUT_CACHE_NAME = "holdout-cache.jsonl"
STUDY_NAME = "study.json"
ERROR_FIGURES = ("tracking_error_peak_mm", "tracking_error_rms_mm")
VERDICT_FIGURES = tuple(f"{f}_{k}" for f in ERROR_FIGURES for k in ("median", "worst"))
"""The four figures the verdict compares: median and worst case of the peak and the RMS
tracking error in the cut over the held-out draws."""
BOOTSTRAP_STREAM = 2
"""Random stream of the bootstrap resamples (the scenarios use streams 0 and 1)."""
DEFAULT_BUDGET = 60
UNTUNED = {"asmpid-paper": "asmpid"}
"""Controllers the study does not tune (no parameter space: the paper's plain law has no
boundary layer to search around), each with the controller whose runs execute it (the same
law: ``asmpid`` with the plain law's parameters). Both their rows hold their defaults."""
"""Objective evaluations per controller of ``broach study`` (see docs/asmpid-paper.md)."""

VERDICT_RULE = (
    "Each controller's tuned parameters are judged on the held-out draws on four figures: "
    "median and worst case over the draws of the peak and of the RMS tracking error in the "
    "cut. A draw that is infeasible (a fault, the torque command at its limit, or a figure "
    "not finite) counts as +infinity in every figure. Each figure gets a {confidence:g} % "
    "percentile bootstrap interval from {resamples} resamples of the draws (the same "
    "resampled draws for every controller, random stream {stream} of the master seed; the "
    "lower bound rounded down and the upper bound up to a resampled value). Against each "
    "baseline: the challenger is 'better' when on at least one figure its interval lies "
    "wholly below the baseline's and on no figure wholly above it; 'worse' in the mirror "
    "case; 'mixed' when both happen; 'not distinguishable' when every figure's two "
    "intervals overlap (touching counts as overlapping). Nothing else (defaults, objective, "
    "overshoot, torque, energy) enters the verdict."
)
"""The verdict rule, written into ``study.json`` before any run (with its parameters)."""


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
        controllers: the controllers compared, the challenger (ASMPID) first.
        confidence: the bootstrap intervals' coverage, %.
        resamples: bootstrap resamples of the held-out draws.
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

    def rule(self) -> str:
        """The verdict rule with these settings' parameters."""
        return VERDICT_RULE.format(confidence=self.confidence, resamples=self.resamples,
                                   stream=BOOTSTRAP_STREAM)

    def command(self) -> str:
        """The ``broach study`` options that give these settings (engine options aside)."""
        return (f"broach study --budget {self.budget} --scenarios {self.tuning_count} "
                f"--stroke-mm {self.tuning_stroke_mm:g} --holdout {self.holdout_count} "
                f"--holdout-stroke-mm {self.holdout_stroke_mm:g} --seed {self.seed} "
                f"--polish {self.polish} --gain-range {self.gain_range:g} "
                f"--rate-range {self.rate_range:g}"
                + (f" --confidence {self.confidence:g}" if self.confidence != 95.0 else "")
                + (f" --resamples {self.resamples}" if self.resamples != 2000 else "")
                + (f" --controllers {','.join(self.controllers)}"
                   if self.controllers != COMPARED_NAMES else ""))


@dataclass(frozen=True)
class Interval:
    """A figure over the held-out draws and its bootstrap interval (+inf: infeasible).

    Attributes:
        estimate: the figure over the draws themselves.
        low: the interval's lower bound.
        high: the interval's upper bound.
    """

    estimate: float
    low: float
    high: float

    def below(self, other: Interval) -> bool:
        """This interval lies wholly below ``other`` (touching is not below)."""
        return self.high < other.low

    def to_json(self) -> list[float | None]:
        """``[estimate, low, high]``, +inf written as None (JSON has no infinity)."""
        return [v if math.isfinite(v) else None for v in (self.estimate, self.low, self.high)]


@dataclass(frozen=True)
class Row:
    """The held-out figures of one controller with one parameter set.

    Attributes:
        controller: the controller.
        variant: ``"default"`` or ``"tuned"`` parameters.
        values: ``<figure>_median`` and ``<figure>_worst`` over the draws' finite figures.
        fault_runs: draws with a fault.
        limit_runs: draws without a fault whose torque command reached the limit.
        infeasible_runs: draws the objective would call infeasible (fault, limit, NaN).
        runs: draws.
        intervals: the verdict's figures (:data:`VERDICT_FIGURES`) with their bootstrap
            intervals, infeasible draws counted as +inf (empty: not computed).
    """

    controller: str
    variant: str
    values: dict[str, float]
    fault_runs: int
    limit_runs: int
    infeasible_runs: int
    runs: int
    intervals: dict[str, Interval] = field(default_factory=dict)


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
    outcomes: dict[str, str] = field(default_factory=dict)
    """The verdict against each baseline (``better``, ``worse``, ``mixed``,
    ``not distinguishable``)."""
    registration: dict[str, Any] = field(default_factory=dict)
    """What ``study.json`` registered before the runs."""


def _stat(values: Sequence[float], kind: str) -> float:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return math.nan
    return float(np.median(finite)) if kind == "median" else float(max(finite))


Resamples = npt.NDArray[np.int64]
"""Bootstrap resamples: one row of draw indices per resample."""


def resample_indices(draws: int, resamples: int, seed: int) -> Resamples:
    """``resamples`` rows of ``draws`` indices drawn with replacement, from the master seed's
    bootstrap stream (:data:`BOOTSTRAP_STREAM`): the same rows for every controller."""
    rng = np.random.default_rng([seed, BOOTSTRAP_STREAM])
    indices: Resamples = rng.integers(0, draws, size=(resamples, draws), dtype=np.int64)
    return indices


def _verdict_values(runs: Sequence[RunMetrics], figure: str) -> npt.NDArray[np.float64]:
    values = [getattr(m, figure) if m.feasible else math.inf for m in runs]
    return np.array([v if math.isfinite(v) else math.inf for v in values], dtype=float)


def intervals(runs: Sequence[RunMetrics], resamples: Resamples, confidence: float = 95.0
              ) -> dict[str, Interval]:
    """The verdict's figures over ``runs`` and their percentile bootstrap intervals.

    Infeasible draws count as +inf; the bounds are resampled values (lower bound rounded
    down, upper bound up), never interpolated, so +inf stays +inf.
    """
    if not runs:
        return {}
    if resamples.shape[1] != len(runs):
        raise ValueError(f"resamples of {resamples.shape[1]} draws for {len(runs)} runs")
    tail = (100.0 - confidence) / 2.0
    out = {}
    for figure in ERROR_FIGURES:
        values = _verdict_values(runs, figure)
        sample = values[resamples]
        for kind, stat in (("median", np.median), ("worst", np.max)):
            with np.errstate(invalid="ignore"):
                estimate = float(stat(values))
                spread = stat(sample, axis=1)
            spread = np.where(np.isnan(spread), math.inf, spread)  # (inf + inf) / 2
            out[f"{figure}_{kind}"] = Interval(
                math.inf if math.isnan(estimate) else estimate,
                float(np.percentile(spread, tail, method="lower")),
                float(np.percentile(spread, 100.0 - tail, method="higher")))
    return out


def summarise(controller: str, variant: str, runs: Sequence[RunMetrics],
              resamples: Resamples | None = None, confidence: float = 95.0) -> Row:
    """Median and worst case of the held-out figures of one parameter set, and the verdict
    figures' bootstrap intervals when ``resamples`` are given."""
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
    spread = {} if resamples is None else intervals(runs, resamples, confidence)
    return Row(controller, variant, values, faults, limits, infeasible, len(runs), spread)


OUTCOMES = ("better", "worse", "mixed", "not distinguishable")


def verdict(mine: Row, other: Row) -> tuple[str, list[str], list[str]]:
    """The pre-registered verdict of ``mine`` against ``other`` (:data:`VERDICT_RULE`).

    Returns:
        the outcome (one of :data:`OUTCOMES`), the figures on which ``mine``'s interval lies
        wholly below ``other``'s, and those on which it lies wholly above.

    Raises:
        ValueError: a row has no intervals.
    """
    if not (mine.intervals and other.intervals):
        raise ValueError("the verdict needs the bootstrap intervals of both rows")
    lower = [k for k in VERDICT_FIGURES if mine.intervals[k].below(other.intervals[k])]
    higher = [k for k in VERDICT_FIGURES if other.intervals[k].below(mine.intervals[k])]
    if lower and higher:
        return "mixed", lower, higher
    if lower:
        return "better", lower, higher
    if higher:
        return "worse", lower, higher
    return "not distinguishable", lower, higher


FIGURE_WORDS = {
    "tracking_error_peak_mm_median": "median peak",
    "tracking_error_peak_mm_worst": "worst-case peak",
    "tracking_error_rms_mm_median": "median RMS",
    "tracking_error_rms_mm_worst": "worst-case RMS",
}


def _um(value: float) -> str:
    return f"{value * 1e3:.1f}" if math.isfinite(value) else "∞"


def interval_text(interval: Interval) -> str:
    """``12.3 [11.0, 14.1]`` in µm (∞ for an infeasible bound)."""
    return f"{_um(interval.estimate)} [{_um(interval.low)}, {_um(interval.high)}]"


def outcomes(rows: Sequence[Row], challenger: str = "asmpid") -> dict[str, str]:
    """The verdict of the tuned challenger against each tuned baseline, by baseline."""
    tuned = {r.controller: r for r in rows if r.variant == "tuned"}
    if challenger not in tuned:
        return {}
    return {name: verdict(tuned[challenger], other)[0]
            for name, other in tuned.items() if name != challenger}


def compare(rows: Sequence[Row], challenger: str = "asmpid", confidence: float = 95.0) -> str:
    """A plain statement of the pre-registered verdict of the tuned challenger against each
    tuned baseline, with the intervals it rests on."""
    tuned = {r.controller: r for r in rows if r.variant == "tuned"}
    if challenger not in tuned or len(tuned) < 2:
        return "No comparison: the study needs the challenger and at least one baseline."
    mine = tuned[challenger]
    who = challenger.upper()
    details, verdicts = [], {}
    for name, other in tuned.items():
        if name == challenger:
            continue
        outcome, lower, higher = verdict(mine, other)
        verdicts[name] = outcome
        key = "tracking_error_peak_mm_worst"
        if outcome == "not distinguishable":
            why = "every interval overlaps"
        else:
            parts = []
            if lower:
                parts.append(f"{who} lower on {', '.join(FIGURE_WORDS[k] for k in lower)}")
            if higher:
                parts.append(f"{name} lower on {', '.join(FIGURE_WORDS[k] for k in higher)}")
            why = "; ".join(parts)
        details.append(
            f"against {name}: {outcome} ({why}; worst-case peak {who} "
            f"{interval_text(mine.intervals[key])} µm vs {interval_text(other.intervals[key])}"
            f" µm; {mine.infeasible_runs} vs {other.infeasible_runs} draws infeasible)")
    names = list(verdicts)
    subject = f"{who} (not tuned: no parameter space)" if challenger in UNTUNED else (
        f"Tuned {who}")
    if all(v == "not distinguishable" for v in verdicts.values()):
        overall = f"{subject} is not distinguishable from the tuned baselines"
    elif all(v == "better" for v in verdicts.values()):
        overall = f"{subject} is better than every tuned baseline"
    elif all(v == "worse" for v in verdicts.values()):
        overall = ("Every tuned baseline is better than "
                   + (subject if challenger in UNTUNED else f"tuned {who}"))
    else:
        words = {"better": "better than", "worse": "worse than", "mixed": "mixed against",
                 "not distinguishable": "not distinguishable from"}
        overall = f"{subject}: " + ", ".join(f"{words[verdicts[n]]} {n}" for n in names)
    return (f"{overall} on the held-out set ({confidence:g} % bootstrap intervals over "
            f"{mine.runs} draws; {'; '.join(details)}).")


def registration(settings: StudySettings, tuning: Sequence[Scenario],
                 holdout: Sequence[Scenario]) -> dict[str, Any]:
    """What the study commits to before it runs: rule, seeds, ranges, budget, scenarios."""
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
        "settings": {"budget": s.budget, "tuning_count": s.tuning_count,
                     "tuning_stroke_mm": s.tuning_stroke_mm,
                     "holdout_count": s.holdout_count, "holdout_stroke_mm": s.holdout_stroke_mm,
                     "seed": s.seed, "polish": s.polish, "gain_range": s.gain_range,
                     "rate_range": s.rate_range, "controllers": list(s.controllers),
                     "confidence": s.confidence, "resamples": s.resamples},
        "weights": Weights().__dict__,
        "scenario_ranges": {"tuning": asdict(TUNING_RANGES), "holdout": asdict(HOLDOUT_RANGES)},
        "scenario_seeds": {"tuning": [sc.seed for sc in tuning],
                           "holdout": [sc.seed for sc in holdout]},
        "tuning_scenarios": [sc.describe() for sc in tuning],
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
    """Register the study in ``study.json``, tune each controller, run the defaults and the
    tuned parameters on the held-out set, judge them by the registered rule."""
    from tools.tuning.study_plots import plot_distributions, plot_worst_traces

    scenarios = tuning_scenarios(settings.tuning_count, settings.seed, settings.tuning_stroke_mm)
    holdout = holdout_scenarios(settings.holdout_count, settings.seed,
                                settings.holdout_stroke_mm)
    head = register_study(out_dir, registration(settings, scenarios, holdout), resume)
    if console is not None:
        console.print(f"registered before any run: {out_dir / STUDY_NAME} (verdict rule, "
                      f"master seed {settings.seed}, scenario seeds and ranges, budget "
                      f"{settings.budget})")
    tuning: dict[str, TuneResult] = {}
    for name in settings.controllers:
        if name in UNTUNED:
            continue
        tune_settings = TuneSettings(name, budget=settings.budget, seed=settings.seed,
                                     polish=settings.polish, gain_range=settings.gain_range,
                                     rate_range=settings.rate_range)
        tuning[name], _ = tune_in_folder(tune_settings, scenarios, out_dir / f"tune-{name}",
                                         engine, resume=resume, console=console)
    params: dict[tuple[str, str], ControllerParams] = {}
    for name in settings.controllers:
        if name in UNTUNED:
            params[(name, "default")] = params[(name, "tuned")] = default_params(name)
        else:
            params[(name, "default")] = tuning[name].start_params
            params[(name, "tuned")] = tuning[name].best_params
    tasks = {group: [RunTask(UNTUNED.get(group[0], group[0]), p, s) for s in holdout]
             for group, p in params.items()}
    cache = EvaluationCache(out_dir / HOLDOUT_CACHE_NAME, resume=resume)
    try:
        runs = _holdout_runs(tasks, engine, cache, console)
    finally:
        cache.close()
    resamples = resample_indices(len(holdout), settings.resamples, settings.seed)
    rows = [summarise(c, v, runs[(c, v)], resamples, settings.confidence)
            for c in settings.controllers for v in VARIANTS]
    challenger = settings.controllers[0]
    statement = compare(rows, challenger, settings.confidence)
    study = StudyResult(settings, tuning, holdout, runs, rows, statement,
                        outcomes=outcomes(rows, challenger), registration=head)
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


def _cell(row: Row, key: str, scale: float, digits: int) -> str:
    """A figure's cell: the verdict's estimate and interval where it has one."""
    interval = row.intervals.get(key)
    if interval is None:
        return f"{row.values[key] * scale:.{digits}f}"

    def text(value: float) -> str:
        return f"{value * scale:.{digits}f}" if math.isfinite(value) else "∞"

    return f"{text(interval.estimate)} [{text(interval.low)}, {text(interval.high)}]"


def table_rows(result: StudyResult) -> list[list[str]]:
    """The study table as text cells: controller, parameters, figures (the verdict's with
    their bootstrap intervals), faults, objective."""
    out = []
    for row in result.rows:
        tuning = result.tuning.get(row.controller)
        if tuning is None:
            objective, variant = "— (not tuned)", f"{row.variant} (= default)"
        else:
            cost = tuning.best_cost if row.variant == "tuned" else tuning.start_cost
            objective, variant = f"{cost:.4f}", row.variant
        cells = [row.controller, variant if row.variant == "tuned" else row.variant]
        cells += [_cell(row, key, scale, digits) for _, key, scale, digits in ROW_FIGURES]
        cells += [f"{row.fault_runs}/{row.runs}", f"{row.limit_runs}/{row.runs}", objective]
        out.append(cells)
    return out


TABLE_HEADER = ["controller", "parameters", *(label for label, *_ in ROW_FIGURES),
                "faults", "torque limit", "tuning objective"]


def study_record(result: StudyResult) -> dict[str, Any]:
    """The study as plain values: its registration, unchanged, then what it measured."""
    s = result.settings
    head = result.registration or {"registered_utc": None,
                                   "registration": registration(s, (), result.holdout)}
    return {
        "status": "complete",
        "registered_utc": head.get("registered_utc"),
        "registration": head["registration"],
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
                  "intervals": {k: i.to_json() for k, i in r.intervals.items()},
                  "fault_runs": r.fault_runs, "limit_runs": r.limit_runs,
                  "infeasible_runs": r.infeasible_runs, "runs": r.runs} for r in result.rows],
        "runs": {f"{c}/{v}": [m.to_json() for m in ms] for (c, v), ms in result.runs.items()},
        "outcomes": result.outcomes,
        "statement": result.statement,
    }


def write_study(out_dir: Path, result: StudyResult) -> None:
    """Write ``study.json`` and ``study.md``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out_dir / STUDY_NAME, out_dir / "study.md"
    _write_json(json_path, study_record(result))
    s = result.settings
    lines = [
        "# Controller study", "",
        f"Each controller tuned with {s.budget} evaluations on {s.tuning_count} scenario(s) "
        f"({s.tuning_stroke_mm:g} mm stroke, master seed {s.seed}); judged on "
        f"{s.holdout_count} held-out draws ({s.holdout_stroke_mm:g} mm stroke, wider ranges). "
        f"Error figures: estimate [{s.confidence:g} % bootstrap interval], µm.", "",
        f"    {s.command()}", "",
        f"Verdict rule (registered in study.json before the runs): {s.rule()}", "",
        "| " + " | ".join(TABLE_HEADER) + " |",
        "|---|---|" + "---:|" * (len(TABLE_HEADER) - 2),
    ]
    lines += ["| " + " | ".join(cells) + " |" for cells in table_rows(result)]
    lines += ["", result.statement, "",
              "![error distributions](study-errors.png)", "",
              "![worst case](study-worst-trace.png)"]
    md_path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    result.files |= {"json": json_path, "markdown": md_path}
