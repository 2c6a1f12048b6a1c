"""The controller study: its registration, its statistics, its verdict and a tiny run."""

from __future__ import annotations

import json
import math
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from itertools import product
from pathlib import Path
from typing import TypeVar, cast

import numpy as np
import pytest

from controller_fw.control import AsmpidParams
from tools.cli import main
from tools.tuning.engines import SerialEngine
from tools.tuning.objective import RunMetrics, RunTask
from tools.tuning.scenarios import HOLDOUT_RANGES, holdout_scenarios
from tools.tuning.session import ResumeError
from tools.tuning.study import (
    REPEAT_STREAM,
    StudySettings,
    register_study,
    registration,
    repeat_scenarios,
    repeat_seeds,
    run_study,
    table_rows,
)
from tools.tuning.verdict import (
    OUTCOMES,
    VERDICT_FIGURES,
    Interval,
    Resamples,
    Row,
    compare,
    intervals,
    outcomes,
    resample_indices,
    summarise,
    verdict,
)

T = TypeVar("T")
R = TypeVar("R")
STROKE_MM = 200.0
BASE = RunMetrics(0.01, 0.004, 0.002, 0.0, 30.0, 90.0, 40.0, 0, 1.0)


def _row(name: str, peak_um: float, rms_um: float, spread: float = 0.1,
         infeasible: int = 0) -> Row:
    """A tuned row whose four verdict figures have intervals ±spread around them."""
    centre = {"tracking_error_peak_mm_median": peak_um / 2e3,
              "tracking_error_peak_mm_worst": peak_um / 1e3,
              "tracking_error_rms_mm_median": rms_um / 2e3,
              "tracking_error_rms_mm_worst": rms_um / 1e3}
    spans = {k: Interval(v, v * (1 - spread), v * (1 + spread)) for k, v in centre.items()}
    return Row(name, "tuned", centre, fault_runs=infeasible, limit_runs=0,
               infeasible_runs=infeasible, runs=10, intervals=spans)


def _runs(peaks_um: Sequence[float]) -> list[RunMetrics]:
    return [replace(BASE, tracking_error_peak_mm=p / 1e3, tracking_error_rms_mm=p / 3e3)
            for p in peaks_um]


# ---------------------------------------------------------------------- the verdict
def test_overlapping_intervals_are_not_distinguishable_whatever_the_estimates() -> None:
    mine, other = _row("asmpid", 10, 4, spread=0.2), _row("pid", 11, 4.4, spread=0.2)
    assert mine.values["tracking_error_peak_mm_worst"] < other.values[
        "tracking_error_peak_mm_worst"]  # lower on every estimate, yet the intervals overlap
    assert verdict(mine, other) == ("not distinguishable", [], [])
    text = compare([mine, other])
    assert text.startswith("Tuned ASMPID is not distinguishable from pid on the held-out set")
    assert "against pid: not distinguishable (every interval overlaps" in text


def test_the_better_law_is_named_only_where_the_intervals_are_disjoint() -> None:
    rows = [_row("asmpid", 10, 4), _row("pid", 20, 8), _row("cascade", 10.5, 4.2)]
    assert outcomes(rows) == {"pid": "better", "cascade": "not distinguishable"}
    outcome, lower, higher = verdict(rows[0], rows[1])
    assert (outcome, lower, higher) == ("better", list(VERDICT_FIGURES), [])
    assert compare(rows).startswith("Tuned ASMPID is better than pid and not distinguishable "
                                    "from cascade on the held-out set")
    split = [_row("asmpid", 10, 4), _row("pid", 5, 2), _row("cascade", 20, 8)]
    assert compare(split).startswith("Tuned ASMPID is worse than pid and better than cascade "
                                     "on the held-out set")
    worse = [_row("asmpid", 20, 8), _row("pid", 10, 4), _row("cascade", 9, 3)]
    assert outcomes(worse) == {"pid": "worse", "cascade": "worse"}
    assert compare(worse).startswith("Tuned ASMPID is worse than every tuned baseline")
    best = [_row("asmpid", 5, 2), _row("pid", 10, 4), _row("cascade", 9, 4)]
    assert compare(best).startswith("Tuned ASMPID is better than every tuned baseline")


def test_touching_intervals_overlap_and_opposite_wins_are_mixed() -> None:
    mine, other = _row("asmpid", 10, 4, spread=0.0), _row("pid", 10, 4, spread=0.0)
    assert verdict(mine, other)[0] == "not distinguishable"  # equal points touch
    low_peak = replace(mine, intervals={**mine.intervals,
                                        "tracking_error_peak_mm_worst": Interval(5e-3, 4e-3,
                                                                                 6e-3)})
    assert verdict(low_peak, other)[0] == "better"
    mixed = replace(low_peak, intervals={**low_peak.intervals,
                                         "tracking_error_rms_mm_median": Interval(9e-3, 9e-3,
                                                                                  9e-3)})
    outcome, lower, higher = verdict(mixed, other)
    assert (outcome, lower, higher) == ("mixed", ["tracking_error_peak_mm_worst"],
                                        ["tracking_error_rms_mm_median"])


BASELINE_FOR = {"better": (20.0, 8.0), "worse": (5.0, 2.0), "mixed": (20.0, 2.0),
                "not distinguishable": (10.5, 4.2)}
"""A baseline's peak and RMS (µm) that gives each outcome against ASMPID at 10 and 4 µm."""
CLAUSES = {
    ("better", "better"): "is better than every tuned baseline",
    ("worse", "worse"): "is worse than every tuned baseline",
    ("mixed", "mixed"): "is better than every tuned baseline on some figures and worse on "
                        "others",
    ("not distinguishable", "not distinguishable"): "is not distinguishable from any tuned "
                                                    "baseline",
    ("better", "worse"): "is better than pid and worse than cascade",
    ("better", "mixed"): "is better than pid, and better than cascade on some figures and "
                         "worse on others",
    ("better", "not distinguishable"): "is better than pid and not distinguishable from "
                                       "cascade",
    ("worse", "better"): "is worse than pid and better than cascade",
    ("worse", "mixed"): "is worse than pid, and better than cascade on some figures and "
                        "worse on others",
    ("worse", "not distinguishable"): "is worse than pid and not distinguishable from cascade",
    ("mixed", "better"): "is better than pid on some figures and worse on others, and better "
                         "than cascade",
    ("mixed", "worse"): "is better than pid on some figures and worse on others, and worse "
                        "than cascade",
    ("mixed", "not distinguishable"): "is better than pid on some figures and worse on "
                                      "others, and not distinguishable from cascade",
    ("not distinguishable", "better"): "is not distinguishable from pid and better than "
                                       "cascade",
    ("not distinguishable", "worse"): "is not distinguishable from pid and worse than cascade",
    ("not distinguishable", "mixed"): "is not distinguishable from pid, and better than "
                                      "cascade on some figures and worse on others",
}


@pytest.mark.parametrize(("against_pid", "against_cascade"), list(product(OUTCOMES, OUTCOMES)))
def test_the_statement_reads_as_a_sentence_for_every_verdict(against_pid: str,
                                                             against_cascade: str) -> None:
    rows = [_row("asmpid", 10, 4), _row("pid", *BASELINE_FOR[against_pid]),
            _row("cascade", *BASELINE_FOR[against_cascade])]
    assert outcomes(rows) == {"pid": against_pid, "cascade": against_cascade}
    text = compare(rows)
    clause = CLAUSES[(against_pid, against_cascade)]
    assert text.startswith(f"Tuned ASMPID {clause} on the held-out set (95 % bootstrap "
                           "intervals over 10 draws; against pid: ")
    assert f"; against pid: {against_pid} (" in text
    assert f"; against cascade: {against_cascade} (" in text
    assert text.endswith(" of 10))."), text
    assert text.count("(") == text.count(")") and ", ," not in text and "  " not in text


def test_the_statement_groups_baselines_and_names_an_untuned_challenger() -> None:
    rows = [_row("asmpid", 10, 4), _row("pid", 20, 8), _row("cascade", 10.5, 4.2),
            _row("asmpid-paper", 30, 9)]
    assert compare(rows).startswith("Tuned ASMPID is better than pid and asmpid-paper, and not "
                                    "distinguishable from cascade on the held-out set")
    untuned = [_row("asmpid-paper", 10, 4), _row("pid", 20, 8)]
    assert compare(untuned, challenger="asmpid-paper").startswith(
        "ASMPID-PAPER (not tuned: no parameter space) is better than pid on the held-out set")
    repeated = [replace(r, runs=30, repeats=3) for r in rows[:2]]
    assert "(95 % two-level bootstrap intervals over 3 tuning repeats and 10 draws; " in (
        compare(repeated))


def test_the_verdict_needs_intervals() -> None:
    bare = Row("asmpid", "tuned", {}, 0, 0, 0, 10)
    with pytest.raises(ValueError, match="bootstrap intervals"):
        verdict(bare, _row("pid", 10, 4))


# ---------------------------------------------------------------------- the statistics
def test_summary_takes_median_and_worst_over_finite_figures() -> None:
    runs = [BASE, replace(BASE, tracking_error_peak_mm=0.03),
            replace(BASE, tracking_error_peak_mm=math.nan, faults=("f",))]
    row = summarise("pid", "tuned", [runs])
    assert row.values["tracking_error_peak_mm_median"] == pytest.approx(0.02)
    assert row.values["tracking_error_peak_mm_worst"] == pytest.approx(0.03)
    assert (row.fault_runs, row.limit_runs, row.infeasible_runs, row.runs) == (1, 0, 1, 3)
    assert row.intervals == {}


def test_bootstrap_intervals_hold_the_estimate_and_the_spread_of_the_draws() -> None:
    peaks = [10.0, 11.0, 12.0, 13.0, 14.0, 15.0, 16.0, 17.0, 18.0, 30.0]
    resamples = resample_indices(len(peaks), 2000, seed=7)
    spans = intervals([_runs(peaks)], resamples)
    assert set(spans) == set(VERDICT_FIGURES)
    worst = spans["tracking_error_peak_mm_worst"]
    assert worst.estimate == pytest.approx(0.030)
    assert worst.high == pytest.approx(0.030)  # no resample exceeds the largest draw
    # The largest resampled draw is <= 16 in 0.7**10 = 2.8 % of the resamples, <= 15 in 0.6 %.
    assert 0.015 <= worst.low <= 0.016
    median = spans["tracking_error_peak_mm_median"]
    assert median.estimate == pytest.approx(0.0145)
    assert 0.010 <= median.low < 0.0145 < median.high <= 0.030
    narrow = intervals([_runs(peaks)], resamples, confidence=50.0)[
        "tracking_error_peak_mm_median"]
    assert median.low <= narrow.low and narrow.high <= median.high
    assert narrow.high - narrow.low < median.high - median.low


def test_infeasible_draws_count_as_infinite_and_stay_infinite() -> None:
    runs = _runs([10.0] * 6) + [replace(BASE, saturated_cycles=3)] * 4
    spans = intervals([runs], resample_indices(len(runs), 2000, seed=1))
    worst = spans["tracking_error_peak_mm_worst"]
    assert worst.estimate == math.inf and worst.high == math.inf
    assert worst.low == math.inf  # 0.6**10 of the resamples miss all four: fewer than 2.5 %
    median = spans["tracking_error_peak_mm_median"]
    assert median.estimate == pytest.approx(0.010) and median.high == math.inf
    feasible = _row("pid", 30, 12)
    mine = Row("asmpid", "tuned", {}, 0, 4, 4, 10, spans)
    assert verdict(mine, feasible)[0] == "worse"  # its worst case is wholly above pid's


PEAKS_UM = (10.0, 11.0, 12.0, 13.0, 14.0, 15.0, 16.0, 17.0, 18.0, 30.0)


def _one_level(resamples: Resamples) -> Resamples:
    """The same draws with every repeat taken once: the bootstrap over the draws alone."""
    count, repeats = resamples.repeats.shape
    return replace(resamples, repeats=np.tile(np.arange(repeats), (count, 1)))


def test_the_two_level_interval_covers_repeats_that_disagree() -> None:
    repeats = [_runs([p + shift for p in PEAKS_UM]) for shift in (0.0, 5.0, 10.0)]
    resamples = resample_indices(len(PEAKS_UM), 2000, seed=7, repeats=3)
    two = intervals(repeats, resamples)["tracking_error_peak_mm_median"]
    one = intervals(repeats, _one_level(resamples))["tracking_error_peak_mm_median"]
    assert two.estimate == one.estimate == pytest.approx(0.0195)  # median of 14.5, 19.5, 24.5
    assert two.low < one.low and one.high < two.high
    assert two.low <= 0.0145 and two.high >= 0.0245  # the best and the worst repeat inside
    assert one.low > 0.0145 and one.high < 0.0245  # the draws' spread alone misses them


def test_repeats_that_agree_give_the_one_level_interval() -> None:
    repeats = [_runs(PEAKS_UM)] * 3
    resamples = resample_indices(len(PEAKS_UM), 2000, seed=7, repeats=3)
    assert intervals(repeats, resamples) == intervals(repeats, _one_level(resamples)) == (
        intervals(repeats[:1], resamples))


def _tight(levels_um: Sequence[float]) -> list[list[RunMetrics]]:
    """One repeat per level, its draws within ±0.2 µm of it."""
    return [_runs([level + 0.05 * (k - 4) for k in range(len(PEAKS_UM))])
            for level in levels_um]


def test_laws_whose_repeats_interleave_are_not_distinguishable() -> None:
    resamples = resample_indices(len(PEAKS_UM), 2000, seed=3, repeats=3)
    mine, other = _tight([10.0, 20.0, 30.0]), _tight([15.0, 25.0, 35.0])
    # Judged on the draws alone, the medians (20 against 25 µm) lie far apart.
    once = [summarise(n, "tuned", r, _one_level(resamples)) for n, r in
            (("asmpid", mine), ("pid", other))]
    assert verdict(*once)[0] == "better"
    twice = [summarise(n, "tuned", r, resamples) for n, r in
             (("asmpid", mine), ("pid", other))]
    assert verdict(*twice) == ("not distinguishable", [], [])
    assert twice[0].repeats == 3 and twice[0].runs == 30 and twice[0].draws == 10
    separate = summarise("pid", "tuned", _tight([40.0, 45.0, 50.0]), resamples)
    assert verdict(twice[0], separate)[0] == "better"  # repeats apart: still told apart


def test_repeat_seeds_come_from_their_own_stream_of_the_master_seed() -> None:
    seeds = repeat_seeds(1, 5)
    assert seeds[:3] == repeat_seeds(1, 3)  # more repeats keep the first ones
    assert len(set(seeds)) == 5 and all(1 <= s < 2**31 for s in seeds)
    assert seeds != repeat_seeds(2, 5)
    sets = repeat_scenarios(StudySettings(seed=1, repeats=3, tuning_count=2))
    assert [sc[0].seed for sc in sets] == list(seeds[:3])
    assert len({sc[1].key() for sc in sets}) == 3


def test_resamples_depend_on_the_master_seed_only() -> None:
    first, again = resample_indices(10, 100, seed=3), resample_indices(10, 100, seed=3)
    assert np.array_equal(first.draws, again.draws)
    assert not np.array_equal(first.draws, resample_indices(10, 100, seed=4).draws)
    assert first.draws.shape == (100, 10) and first.draws.min() >= 0
    assert first.draws.max() <= 9
    with_repeats = resample_indices(10, 100, seed=3, repeats=4)
    assert np.array_equal(with_repeats.draws, first.draws)  # the draws do not move
    assert with_repeats.repeats.shape == (100, 4)
    assert set(np.unique(with_repeats.repeats)) == {0, 1, 2, 3}


# ---------------------------------------------------------------------- registration
class _InterruptedEngine(SerialEngine):
    """An engine whose first batch of runs is interrupted (as Ctrl-C would)."""

    calls = 0

    def map(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
        self.calls += 1
        raise KeyboardInterrupt


def test_study_json_holds_the_rule_seeds_ranges_and_budget_before_any_run(
        tmp_path: Path) -> None:
    settings = StudySettings(budget=7, tuning_count=2, tuning_stroke_mm=STROKE_MM,
                             holdout_count=4, holdout_stroke_mm=STROKE_MM, seed=11)
    engine = _InterruptedEngine()
    with pytest.raises(KeyboardInterrupt):
        run_study(settings, tmp_path, engine)
    assert engine.calls == 1  # interrupted at its first runs: none finished
    record = json.loads((tmp_path / "study.json").read_text())
    assert record["status"] == "registered"
    registered = record["registration"]
    assert registered["verdict_rule"] == settings.rule()
    assert "not distinguishable" in registered["verdict_rule"]
    assert "95 % percentile two-level bootstrap interval from 2000 resamples" in registered[
        "verdict_rule"]
    assert registered["master_seed"] == 11 and registered["budget"] == 7
    assert registered["challenger"] == "asmpid"
    assert registered["baselines"] == ["pid", "cascade"]
    holdout = holdout_scenarios(4, 11, STROKE_MM)
    assert registered["scenario_seeds"]["holdout"] == [sc.seed for sc in holdout]
    assert registered["repeats"] == settings.repeats == 6
    assert registered["repeat_stream"] == REPEAT_STREAM
    seeds = repeat_seeds(11, 6)
    assert registered["repeat_seeds"] == list(seeds)
    assert "tuned 6 time(s)" in registered["verdict_rule"]
    assert f"random stream {REPEAT_STREAM} of the master seed" in registered["verdict_rule"]
    assert "two-level bootstrap interval" in registered["verdict_rule"]
    tuning = registered["scenario_seeds"]["tuning"]
    assert [len(repeat) for repeat in tuning] == [2] * 6  # each repeat's own scenarios
    assert [repeat[0] for repeat in tuning] == list(seeds)  # nominal: the repeat's seed
    assert len({tuple(repeat) for repeat in tuning}) == 6
    assert registered["scenario_ranges"]["holdout"]["friction"] == list(
        HOLDOUT_RANGES.friction)
    assert registered["command"].startswith("broach study --budget 7 --scenarios 2")


def test_a_resumed_study_keeps_its_registration_and_refuses_another(tmp_path: Path) -> None:
    settings = StudySettings(budget=5, tuning_count=1, holdout_count=3, seed=2)
    record = registration(settings, (), holdout_scenarios(3, 2))
    first = register_study(tmp_path, record)
    again = register_study(tmp_path, record, resume=True)
    assert again["registered_utc"] == first["registered_utc"]
    other = registration(replace(settings, confidence=90.0), (), holdout_scenarios(3, 2))
    with pytest.raises(ResumeError, match="differs in command, verdict_rule"):
        register_study(tmp_path, other, resume=True)
    more = replace(settings, repeats=4)
    four_repeats = registration(more, repeat_scenarios(more), holdout_scenarios(3, 2))
    with pytest.raises(ResumeError, match="verdict_rule, repeats, repeat_seeds"):
        register_study(tmp_path, four_repeats, resume=True)
    with pytest.raises(ResumeError, match="nothing to resume"):
        register_study(tmp_path / "empty", record, resume=True)


# ---------------------------------------------------------------------- whole studies
def _fake_figures(task: RunTask) -> RunMetrics:
    """Deterministic figures: pid 10 µm above the others, each draw its own scatter (the
    cascade's mirrors ASMPID's: the same spread, another order)."""
    level = 20.0 if task.controller == "pid" else 10.0
    scatter = zlib.crc32(task.scenario.key().encode()) % 1000 / 1000.0
    peak = (level + (1.0 - scatter if task.controller == "cascade" else scatter)) / 1e3
    return replace(BASE, tracking_error_peak_mm=peak, tracking_error_rms_mm=peak / 3)


class _FakeEngine(SerialEngine):
    """Figures made up from the task instead of bench runs."""

    def map(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
        for task in tasks:
            assert isinstance(task, RunTask)
            yield cast(R, _fake_figures(task))


def test_a_study_on_stubbed_runs_follows_its_registered_rule(
        tmp_path: Path, no_reruns: None) -> None:
    settings = StudySettings(budget=5, tuning_count=1, tuning_stroke_mm=STROKE_MM,
                             holdout_count=8, holdout_stroke_mm=STROKE_MM, seed=5, repeats=3)
    result = run_study(settings, tmp_path, _FakeEngine())
    assert result.outcomes == {"pid": "better", "cascade": "not distinguishable"}
    record = json.loads((tmp_path / "study.json").read_text())
    assert record["status"] == "complete"
    assert record["registration"]["verdict_rule"] == settings.rule()
    assert record["outcomes"] == result.outcomes
    assert record["statement"] == result.statement
    tuned = next(r for r in record["rows"] if r["controller"] == "pid" and
                 r["variant"] == "tuned")
    low, high = tuned["intervals"]["tracking_error_peak_mm_worst"][1:]
    assert 0.020 <= low <= high < 0.021
    assert tuned["repeats"] == 3 and tuned["runs"] == 24
    assert len(record["runs"]["pid/tuned"]) == 3 and len(record["runs"]["pid/default"]) == 1
    assert [r["variant"] for r in record["repeat_rows"] if r["controller"] == "pid"] == [
        "repeat 1", "repeat 2", "repeat 3"]
    seeds = repeat_seeds(5, 3)
    assert [t["seed"] for t in record["tuning"]["pid"]] == list(seeds)
    sweeps = {(name, k): json.loads((tmp_path / f"tune-{name}" / f"repeat-{k}" /
                                     "sweep.json").read_text())
              for name in ("asmpid", "pid", "cascade") for k in (1, 2, 3)}
    for k in (1, 2, 3):  # repeat k: one seed and one scenario set for every controller
        assert {sweeps[(n, k)]["seed"] for n in ("asmpid", "pid", "cascade")} == {
            seeds[k - 1]}
        assert sweeps[("asmpid", k)]["scenarios"] == sweeps[("cascade", k)]["scenarios"]
    assert sweeps[("pid", 1)]["scenarios"] != sweeps[("pid", 2)]["scenarios"]
    cells = table_rows(result)
    assert [c[1] for c in cells[:5]] == ["default", "tuned, median of 3", "  repeat 1",
                                         "  repeat 2", "  repeat 3"]
    markdown = (tmp_path / "study.md").read_text()
    assert "Verdict rule (registered in study.json before the runs)" in markdown
    assert result.statement in markdown


def test_a_study_interrupted_in_its_tuning_resumes_to_the_same_result(
        tmp_path: Path, no_reruns: None) -> None:
    class Interrupting(_FakeEngine):
        calls = 0

        def map(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
            self.calls += 1
            if self.calls == 4:
                raise KeyboardInterrupt
            return super().map(fn, tasks)

    settings = StudySettings(budget=5, tuning_count=1, tuning_stroke_mm=STROKE_MM,
                             holdout_count=4, holdout_stroke_mm=STROKE_MM, repeats=2)
    with pytest.raises(KeyboardInterrupt):
        run_study(settings, tmp_path / "study", Interrupting())
    assert (tmp_path / "study" / "tune-pid" / "repeat-2").exists()  # interrupted there,
    assert not (tmp_path / "study" / "tune-cascade").exists()  # before the cascade's sweeps
    resumed = run_study(settings, tmp_path / "study", _FakeEngine(), resume=True)
    fresh = run_study(settings, tmp_path / "fresh", _FakeEngine())
    assert resumed.rows == fresh.rows and resumed.statement == fresh.statement
    with pytest.raises(ResumeError, match="differs in command, verdict_rule, repeats"):
        run_study(replace(settings, repeats=3), tmp_path / "study", _FakeEngine(),
                  resume=True)


def test_the_paper_law_enters_a_study_untuned_with_its_own_parameters(
        tmp_path: Path, no_reruns: None) -> None:
    seen: list[RunTask] = []

    class Recording(_FakeEngine):
        def map(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
            seen.extend(t for t in tasks if isinstance(t, RunTask))
            return super().map(fn, tasks)

    settings = StudySettings(budget=5, tuning_count=1, tuning_stroke_mm=STROKE_MM,
                             holdout_count=4, holdout_stroke_mm=STROKE_MM,
                             controllers=("asmpid-paper", "pid"))
    result = run_study(settings, tmp_path, Recording())
    assert set(result.tuning) == {"pid"}
    assert not (tmp_path / "tune-asmpid-paper").exists()
    paper = [t.params for t in seen if t.params == AsmpidParams.paper()]
    assert len(paper) == 4  # default and "tuned" rows share their runs: each draw once
    assert result.runs[("asmpid-paper", "default")] == result.runs[("asmpid-paper", "tuned")]
    assert result.statement.startswith("ASMPID-PAPER (not tuned: no parameter space)")
    record = json.loads((tmp_path / "study.json").read_text())
    assert record["registration"]["untuned"] == ["asmpid-paper"]
    assert record["command"].endswith("--controllers asmpid-paper,pid")
    cells = table_rows(result)
    assert cells[1][:2] == ["asmpid-paper", "tuned (= default)"]
    assert cells[1][-1] == "— (not tuned)"


def test_tiny_study_writes_table_plots_and_statement(tmp_path: Path) -> None:
    settings = StudySettings(budget=5, tuning_count=1, tuning_stroke_mm=STROKE_MM,
                             holdout_count=2, holdout_stroke_mm=STROKE_MM, repeats=2)
    result = run_study(settings, tmp_path, SerialEngine())
    assert [(r.controller, r.variant) for r in result.rows] == [
        (c, v) for c in ("asmpid", "pid", "cascade") for v in ("default", "tuned")]
    for name in ("study.json", "study.md", "study-errors.png", "study-worst-trace.png"):
        assert (tmp_path / name).stat().st_size > 0
    record = json.loads((tmp_path / "study.json").read_text())
    assert record["statement"] == result.statement
    assert "two-level bootstrap intervals over 2 tuning repeats and 2 draws" in (
        result.statement)
    assert record["command"].startswith("broach study --budget 5 --scenarios 1 --stroke-mm 200")
    assert "--repeats 2" in record["command"]
    assert set(result.outcomes) == {"pid", "cascade"}
    for name, repeats in result.tuning.items():
        assert len(repeats) == 2
        for k, tuning in enumerate(repeats, start=1):
            assert tuning.best_cost <= tuning.start_cost
            assert (tmp_path / f"tune-{name}" / f"repeat-{k}" / f"{name}.toml").is_file()


def test_study_command_refuses_bad_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "--resume"]) == 2
    assert "--resume needs --out" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["study", "--budget", "3"])
    with pytest.raises(SystemExit):
        main(["study", "--resamples", "10"])
    with pytest.raises(SystemExit):
        main(["study", "--confidence", "100"])
    with pytest.raises(SystemExit):
        main(["study", "--repeats", "0"])
    assert main(["study", "--controllers", "asmpid,lqr"]) == 2
    assert "unknown controller(s) lqr" in capsys.readouterr().err
    assert main(["study", "--controllers", "pid"]) == 2
    assert "two or more controllers" in capsys.readouterr().err
