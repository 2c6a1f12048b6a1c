"""The held-out figures of the controller study, their bootstrap intervals and the verdict.

A row (:class:`Row`) holds one controller's figures over the held-out draws, the median over
its tuning repeats of each repeat's figure. :func:`intervals` gives the four verdict figures
(:data:`VERDICT_FIGURES`) two-level percentile bootstrap intervals (the repeats resampled,
then the draws), and :func:`verdict` applies the pre-registered rule to two rows: a law is
better only where its interval lies wholly below the other's. :func:`compare` words the
outcome against every baseline as one statement, with the intervals it rests on.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from tools.tuning.objective import RunMetrics

ERROR_FIGURES = ("tracking_error_peak_mm", "tracking_error_rms_mm")
VERDICT_FIGURES = tuple(f"{f}_{k}" for f in ERROR_FIGURES for k in ("median", "worst"))
"""The four figures the verdict compares: median and worst case of the peak and the RMS
tracking error in the cut over the held-out draws."""
BOOTSTRAP_STREAM = 2
"""Random stream of the bootstrap resamples (the scenarios use streams 0 and 1)."""

UNTUNED = {"asmpid-paper": "asmpid"}
"""Controllers the study does not tune (no parameter space: the paper's plain law has no
boundary layer to search around), each with the controller whose runs execute it (the same
law: ``asmpid`` with the plain law's parameters). Both their rows hold their defaults."""


@dataclass(frozen=True)
class Interval:
    """A figure and its bootstrap interval (+inf: infeasible).

    Attributes:
        estimate: the figure over the repeats and draws themselves.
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
    """The held-out figures of one controller with one parameter set or one set per repeat.

    Attributes:
        controller: the controller.
        variant: ``"default"``, ``"tuned"`` (every repeat) or ``"repeat k"`` (one).
        values: ``<figure>_median`` and ``<figure>_worst`` over the draws' finite figures,
            each the median over the repeats of the per-repeat figure.
        fault_runs: runs with a fault.
        limit_runs: runs without a fault whose torque command reached the limit.
        infeasible_runs: runs the objective would call infeasible (fault, limit, NaN).
        runs: runs (repeats × draws).
        intervals: the verdict's figures (:data:`VERDICT_FIGURES`) with their bootstrap
            intervals, infeasible draws counted as +inf (empty: not computed).
        repeats: parameter sets (tuning repeats) the row holds.
    """

    controller: str
    variant: str
    values: dict[str, float]
    fault_runs: int
    limit_runs: int
    infeasible_runs: int
    runs: int
    intervals: dict[str, Interval] = field(default_factory=dict)
    repeats: int = 1

    @property
    def draws(self) -> int:
        """Held-out draws behind each repeat."""
        return self.runs // self.repeats


def _stat(values: Sequence[float], kind: str) -> float:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return math.nan
    return float(np.median(finite)) if kind == "median" else float(max(finite))


@dataclass(frozen=True)
class Resamples:
    """Bootstrap resamples: per resample, the repeats it takes and the draws it takes.

    Attributes:
        draws: one row of draw indices per resample, shape (resamples, draws).
        repeats: one row of repeat indices per resample, shape (resamples, repeats).
    """

    draws: npt.NDArray[np.int64]
    repeats: npt.NDArray[np.int64]

    @property
    def count(self) -> int:
        """Resamples."""
        return int(self.draws.shape[0])


def resample_indices(draws: int, resamples: int, seed: int, repeats: int = 1) -> Resamples:
    """``resamples`` rows of ``draws`` draw indices and of ``repeats`` repeat indices, drawn
    with replacement from the master seed's bootstrap stream (:data:`BOOTSTRAP_STREAM`): the
    same rows for every controller. The draw rows come first: they do not depend on
    ``repeats``."""
    rng = np.random.default_rng([seed, BOOTSTRAP_STREAM])
    draw_rows = rng.integers(0, draws, size=(resamples, draws), dtype=np.int64)
    repeat_rows = rng.integers(0, repeats, size=(resamples, repeats), dtype=np.int64)
    return Resamples(draw_rows, repeat_rows)


def _verdict_values(runs: Sequence[RunMetrics], figure: str) -> npt.NDArray[np.float64]:
    values = [getattr(m, figure) if m.feasible else math.inf for m in runs]
    return np.array([v if math.isfinite(v) else math.inf for v in values], dtype=float)


def _no_nan(values: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """NaN (the median of +inf halves: inf - inf) as +inf."""
    out: npt.NDArray[np.float64] = np.where(np.isnan(values), math.inf, values)
    return out


def intervals(runs: Sequence[Sequence[RunMetrics]], resamples: Resamples,
              confidence: float = 95.0) -> dict[str, Interval]:
    """The verdict's figures over ``runs`` (per repeat, the held-out draws) and their
    two-level percentile bootstrap intervals.

    A figure is the median over the repeats of each repeat's figure over the draws (median
    or worst case). Each resample takes its repeats (``resamples.repeats``; a single repeat
    is always taken) and its draws (``resamples.draws``), and gives that median over the
    resampled repeats of each one's figure on the resampled draws. Infeasible draws count as
    +inf; the bounds are resampled values (lower bound rounded down, upper bound up), never
    interpolated, so +inf stays +inf.

    Raises:
        ValueError: the repeats hold different numbers of draws, or the resamples are of
            another number of draws or repeats.
    """
    if not runs or not runs[0]:
        return {}
    draws = len(runs[0])
    if any(len(r) != draws for r in runs):
        raise ValueError(f"every repeat needs the same draws, got {[len(r) for r in runs]}")
    if resamples.draws.shape[1] != draws:
        raise ValueError(f"resamples of {resamples.draws.shape[1]} draws for {draws} runs")
    if len(runs) == 1:
        picks = np.zeros((resamples.count, 1), dtype=np.int64)
    elif resamples.repeats.shape[1] == len(runs):
        picks = resamples.repeats
    else:
        raise ValueError(f"resamples of {resamples.repeats.shape[1]} repeats for "
                         f"{len(runs)} repeats")
    tail = (100.0 - confidence) / 2.0
    rows = np.arange(resamples.count)[:, None]
    out = {}
    for figure in ERROR_FIGURES:
        values = np.stack([_verdict_values(r, figure) for r in runs])  # (repeats, draws)
        sample = values[:, resamples.draws]  # (repeats, resamples, draws)
        for kind, stat in (("median", np.median), ("worst", np.max)):
            with np.errstate(invalid="ignore"):
                estimate = float(np.median(_no_nan(stat(values, axis=1))))
                estimate = math.inf if math.isnan(estimate) else estimate
                per_repeat = _no_nan(stat(sample, axis=2))  # (repeats, resamples)
                spread = _no_nan(np.median(per_repeat.T[rows, picks], axis=1))
            out[f"{figure}_{kind}"] = Interval(
                estimate,
                float(np.percentile(spread, tail, method="lower")),
                float(np.percentile(spread, 100.0 - tail, method="higher")))
    return out


def summarise(controller: str, variant: str, runs: Sequence[Sequence[RunMetrics]],
              resamples: Resamples | None = None, confidence: float = 95.0) -> Row:
    """Median and worst case of the held-out figures of one row (per repeat, the median
    over the repeats), and the verdict figures' bootstrap intervals when ``resamples`` are
    given."""
    flat = [m for repeat in runs for m in repeat]
    columns: dict[str, Callable[[RunMetrics], float]] = {
        "tracking_error_peak_mm": lambda m: m.tracking_error_peak_mm,
        "tracking_error_rms_mm": lambda m: m.tracking_error_rms_mm,
        "overshoot_mm": lambda m: m.overshoot_mm,
        "torque_rms_nm": lambda m: m.torque_rms_nm,
        "energy_per_cycle_kj": lambda m: m.energy_per_cycle_kj,
    }
    values = {}
    for name, figure in columns.items():
        for kind in ("median", "worst"):
            per_repeat = [_stat([figure(m) for m in repeat], kind) for repeat in runs]
            finite = [v for v in per_repeat if math.isfinite(v)]
            values[f"{name}_{kind}"] = float(np.median(finite)) if finite else math.nan
    faults = sum(1 for m in flat if m.faults)
    limits = sum(1 for m in flat if not m.faults and m.saturated_cycles > 0)
    infeasible = sum(1 for m in flat if not m.feasible)
    spread = {} if resamples is None else intervals(runs, resamples, confidence)
    return Row(controller, variant, values, faults, limits, infeasible, len(flat), spread,
               repeats=max(len(runs), 1))


OUTCOMES = ("better", "worse", "mixed", "not distinguishable")


def verdict(mine: Row, other: Row) -> tuple[str, list[str], list[str]]:
    """The pre-registered verdict of ``mine`` against ``other``
    (:data:`~tools.tuning.study.VERDICT_RULE`).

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
OUTCOME_PHRASES = {
    "better": "better than {names}",
    "worse": "worse than {names}",
    "mixed": "better than {names} on some figures and worse on others",
    "not distinguishable": "not distinguishable from {names}",
}
"""How the statement words each outcome against the baselines named."""
OUTCOME_EVERY = {
    "better": "better than every tuned baseline",
    "worse": "worse than every tuned baseline",
    "mixed": "better than every tuned baseline on some figures and worse on others",
    "not distinguishable": "not distinguishable from any tuned baseline",
}
"""How the statement words an outcome shared by every baseline (two or more)."""


def _um(value: float) -> str:
    return f"{value * 1e3:.1f}" if math.isfinite(value) else "∞"


def interval_text(interval: Interval) -> str:
    """``12.3 [11.0, 14.1]`` in µm (∞ for an infeasible bound)."""
    return f"{_um(interval.estimate)} [{_um(interval.low)}, {_um(interval.high)}]"


def join_words(words: Sequence[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``; ``a, and b and c`` when a word holds an "and"."""
    if len(words) < 2:
        return "".join(words)
    last = ", and " if any(" and " in w for w in words) else " and "
    return ", ".join(words[:-1]) + last + words[-1]


def verdict_clause(subject: str, verdicts: Mapping[str, str]) -> str:
    """``<subject> is better than pid and not distinguishable from cascade``: the verdict
    against each baseline (by name, in order), baselines with the same outcome together."""
    if not verdicts:
        raise ValueError("the statement needs at least one baseline")
    kinds = set(verdicts.values())
    if len(verdicts) > 1 and len(kinds) == 1:
        return f"{subject} is {OUTCOME_EVERY[kinds.pop()]}"
    groups: dict[str, list[str]] = {}
    for name, outcome in verdicts.items():
        groups.setdefault(outcome, []).append(name)
    parts = [OUTCOME_PHRASES[o].format(names=join_words(names)) for o, names in groups.items()]
    return f"{subject} is {join_words(parts)}"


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
                parts.append(f"{who} lower on {join_words([FIGURE_WORDS[k] for k in lower])}")
            if higher:
                parts.append(f"{name} lower on "
                             f"{join_words([FIGURE_WORDS[k] for k in higher])}")
            why = "; ".join(parts)
        details.append(
            f"against {name}: {outcome} ({why}; worst-case peak {who} "
            f"{interval_text(mine.intervals[key])} µm vs {interval_text(other.intervals[key])}"
            f" µm; infeasible runs {mine.infeasible_runs} of {mine.runs} vs "
            f"{other.infeasible_runs} of {other.runs})")
    subject = f"{who} (not tuned: no parameter space)" if challenger in UNTUNED else (
        f"Tuned {who}")
    repeats = max(r.repeats for r in tuned.values())
    basis = (f"{confidence:g} % two-level bootstrap intervals over {repeats} tuning repeats "
             f"and {mine.draws} draws" if repeats > 1 else
             f"{confidence:g} % bootstrap intervals over {mine.draws} draws")
    return (f"{verdict_clause(subject, verdicts)} on the held-out set ({basis}; "
            f"{'; '.join(details)}).")
