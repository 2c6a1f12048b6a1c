"""Sweep throughput: what is counted as a run, what as a cache hit, and what stays timing.

No figure here is timed: the fake engine reports a fixed CPU time per run, so the counts and
the sums are exact; the rates are checked on given times.
"""

from __future__ import annotations

import io
import json
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, TypeVar, cast

import pytest
from rich.console import Console

from tools.study_cmd import print_study
from tools.tuning.cache import EvaluationCache
from tools.tuning.engines import SerialEngine
from tools.tuning.objective import RunMetrics, RunTask
from tools.tuning.scenarios import tuning_scenarios
from tools.tuning.session import tune_in_folder
from tools.tuning.study import StudySettings, run_study
from tools.tuning.throughput import Throughput, ThroughputMeter, combined, markdown_lines
from tools.tuning.tuner import TuneSettings, tune

T = TypeVar("T")
R = TypeVar("R")

STROKE_MM = 200.0
RUN_CPU_S = 0.25
"""The CPU time the fake engine reports for every run."""
BASE = RunMetrics(0.01, 0.004, 0.002, 0.0, 30.0, 90.0, 40.0, 0, 1.0)
TIMING_FIELDS = ("throughput",)
"""The entries of tune-report.json that are timing: left out when two sweeps are compared."""


class FakeEngine(SerialEngine):
    """Made-up figures for each task (no bench run), each with :data:`RUN_CPU_S` of CPU;
    counts the runs it was given."""

    def __init__(self) -> None:
        self.executed = 0

    def map(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
        for task in tasks:
            assert isinstance(task, RunTask)
            self.executed += 1
            scatter = zlib.crc32(f"{task.params!r}|{task.scenario.key()}".encode()) % 1000
            peak_mm = 0.01 + scatter / 1e6
            yield cast(R, replace(BASE, tracking_error_peak_mm=peak_mm,
                                  tracking_error_rms_mm=peak_mm / 3, wall_s=RUN_CPU_S,
                                  cpu_s=RUN_CPU_S))


def _without(record: dict[str, Any], keys: Sequence[str]) -> dict[str, Any]:
    return {k: v for k, v in record.items() if k not in keys}


# ---------------------------------------------------------------------- the figures
def test_rates_are_runs_over_minutes_and_absent_when_nothing_ran() -> None:
    rate = Throughput("local", workers=2, runs_executed=6, runs_cached=4, wall_s=30.0,
                      runs_cpu_s=45.0, runs_wall_s=50.0)
    assert rate.runs_per_min_wall == pytest.approx(12.0)
    assert rate.runs_per_min_per_worker_wall == pytest.approx(6.0)
    assert rate.runs_per_min_per_core_cpu == pytest.approx(8.0)
    record = rate.to_json()
    assert Throughput.from_json(json.loads(json.dumps(record))) == rate
    assert "cache" in record["what"] and "CPU" in record["cpu_basis"]
    text = rate.text()
    assert "6 scenario run(s) executed (4 from the cache, not counted)" in text
    assert "by the wall clock 12.0 runs/min, 6.0 runs/min per worker" in text
    assert "by the workers' CPU time 8.0 runs/min per core" in text
    assert "timing, not decided by the seed" in markdown_lines(rate)[0]

    resumed = Throughput("local", workers=0, runs_executed=0, runs_cached=10, wall_s=0.1,
                         runs_cpu_s=0.0)
    assert resumed.runs_per_min_wall is None and resumed.runs_per_min_per_core_cpu is None
    assert "runs/min" not in resumed.text()
    unmeasured = replace(rate, runs_cpu_s=0.0)
    assert unmeasured.runs_per_min_per_core_cpu is None
    assert "CPU time not measured" in unmeasured.text()

    both = combined([rate, resumed], "local")
    assert (both.runs_executed, both.runs_cached, both.workers) == (6, 14, 2)
    assert both.wall_s == pytest.approx(30.1) and both.runs_cpu_s == pytest.approx(45.0)


def test_the_meter_counts_runs_and_hits_and_bounds_the_workers_by_the_batch() -> None:
    meter = ThroughputMeter("local", workers=4)
    meter.batch(2)
    meter.executed(replace(BASE, cpu_s=1.0, wall_s=1.5))
    meter.executed(replace(BASE, cpu_s=2.0, wall_s=2.5))
    meter.cached(3)
    meter.batch(0)
    result = meter.result()
    assert (result.runs_executed, result.runs_cached, result.workers) == (2, 3, 2)
    assert (result.runs_cpu_s, result.runs_wall_s) == (3.0, 4.0)
    assert result.wall_s > 0


def test_timing_does_not_make_two_runs_differ() -> None:
    assert replace(BASE, wall_s=1.0, cpu_s=2.0) == BASE


# ---------------------------------------------------------------------- sweeps
def test_a_sweep_counts_what_it_ran_and_a_replay_counts_cache_hits() -> None:
    scenarios = tuning_scenarios(2, seed=3, stroke_mm=STROKE_MM)
    settings = TuneSettings("pid", budget=8, seed=3)
    cache = EvaluationCache()
    engine = FakeEngine()
    first = tune(settings, scenarios, engine, cache)
    rate = first.throughput
    assert rate is not None
    assert rate.runs_executed == engine.executed == first.runs_executed > 0
    assert rate.runs_cached == first.runs_cached
    assert rate.runs_cpu_s == pytest.approx(RUN_CPU_S * engine.executed)
    assert rate.workers == 1 and rate.engine == "serial"

    again = FakeEngine()
    replay = tune(settings, scenarios, again, cache)  # the same sweep: every run cached
    assert again.executed == 0
    assert replay.throughput is not None
    assert replay.throughput.runs_executed == 0
    assert replay.throughput.runs_cached == first.runs_executed + first.runs_cached
    assert replay.throughput.runs_per_min_per_core_cpu is None
    assert (replay.best_params, replay.best_cost, replay.history, replay.best_runs) == (
        first.best_params, first.best_cost, first.history, first.best_runs)


def test_tune_reports_differ_only_in_their_throughput(tmp_path: Path) -> None:
    scenarios = tuning_scenarios(1, seed=2, stroke_mm=STROKE_MM)
    settings = TuneSettings("cascade", budget=6, seed=2)
    records = []
    for name in ("a", "b"):
        _, files = tune_in_folder(settings, scenarios, tmp_path / name, FakeEngine())
        records.append(json.loads(files.report_json.read_text()))
        assert "Throughput:" in files.report_md.read_text()
    for record in records:
        assert record["throughput"]["runs_executed"] == record["runs_executed"]
        assert record["throughput"]["runs_cpu_s"] == pytest.approx(
            RUN_CPU_S * record["runs_executed"])
    assert _without(records[0], TIMING_FIELDS) == _without(records[1], TIMING_FIELDS)


def test_a_study_counts_its_sweeps_and_held_out_runs_and_a_resume_its_hits(
        tmp_path: Path, no_reruns: None) -> None:
    settings = StudySettings(budget=5, tuning_count=1, tuning_stroke_mm=STROKE_MM,
                             holdout_count=3, holdout_stroke_mm=STROKE_MM, repeats=2,
                             controllers=("asmpid", "pid"))
    engine = FakeEngine()
    result = run_study(settings, tmp_path, engine)
    total, tuning, held_out = (result.throughput[k] for k in ("total", "tuning", "held_out"))
    assert total.runs_executed == engine.executed
    assert tuning.runs_executed == sum(t.runs_executed for ts in result.tuning.values()
                                       for t in ts)
    assert held_out.runs_executed == engine.executed - tuning.runs_executed > 0
    record = json.loads((tmp_path / "study.json").read_text())["throughput"]
    assert record["runs_executed"] == engine.executed
    assert record["runs_cpu_s"] == pytest.approx(RUN_CPU_S * engine.executed)
    assert record["parts"]["held_out"]["runs_executed"] == held_out.runs_executed
    assert "what" in record and "what" not in record["parts"]["tuning"]
    assert "Throughput:" in (tmp_path / "study.md").read_text()
    out = io.StringIO()
    print_study(Console(file=out, width=400), result)
    printed = out.getvalue()
    for label in ("of the tuning sweeps", "of the held-out runs", "in all"):
        assert f"Throughput {label}: " in printed

    again = FakeEngine()
    resumed = run_study(settings, tmp_path, again, resume=True)
    assert again.executed == 0
    assert resumed.throughput["total"].runs_executed == 0
    assert resumed.throughput["held_out"].runs_cached == held_out.runs_executed
    assert resumed.rows == result.rows and resumed.statement == result.statement
