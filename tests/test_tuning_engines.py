"""Tuning engines: interruption and resume, and the same sweep on a local Dask cluster."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TypeVar

import pytest

from tools.tuning.engines import DaskEngine, LocalEngine, SerialEngine
from tools.tuning.scenarios import tuning_scenarios
from tools.tuning.session import ResumeError, tune_in_folder
from tools.tuning.tuner import TuneResult, TuneSettings, tune

T = TypeVar("T")
R = TypeVar("R")

STROKE_MM = 200.0
SETTINGS = TuneSettings("pid", budget=6, seed=4)


class CountingEngine(SerialEngine):
    """In process; counts the runs it executes and can stop with Ctrl-C after some."""

    def __init__(self, interrupt_after: int | None = None) -> None:
        self.executed = 0
        self.interrupt_after = interrupt_after

    def map(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
        for task in tasks:
            if self.interrupt_after is not None and self.executed >= self.interrupt_after:
                raise KeyboardInterrupt
            self.executed += 1
            yield fn(task)


def _same(a: TuneResult, b: TuneResult) -> None:
    assert a.best_params == b.best_params
    assert a.best_cost == b.best_cost
    assert [e.cost for e in a.history] == [e.cost for e in b.history]


def test_resume_after_interruption_continues_instead_of_restarting(tmp_path: Path) -> None:
    scenarios = tuning_scenarios(2, seed=4, stroke_mm=STROKE_MM)
    full_engine = CountingEngine()
    full, _ = tune_in_folder(SETTINGS, scenarios, tmp_path / "full", full_engine)

    first = CountingEngine(interrupt_after=5)
    with pytest.raises(KeyboardInterrupt):
        tune_in_folder(SETTINGS, scenarios, tmp_path / "cut", first)
    assert first.executed == 5
    second = CountingEngine()
    resumed, _ = tune_in_folder(SETTINGS, scenarios, tmp_path / "cut", second, resume=True)

    assert second.executed == full_engine.executed - 5
    assert resumed.runs_executed == second.executed
    assert resumed.throughput is not None and full.throughput is not None
    assert resumed.throughput.runs_executed == second.executed
    assert resumed.throughput.runs_cached == resumed.runs_cached >= 5  # cache hits apart
    assert full.throughput.runs_executed == full_engine.executed
    _same(resumed, full)

    again = CountingEngine()
    tune_in_folder(SETTINGS, scenarios, tmp_path / "cut", again, resume=True)
    assert again.executed == 0


def test_resume_refuses_a_different_sweep(tmp_path: Path) -> None:
    scenarios = tuning_scenarios(1, stroke_mm=STROKE_MM)
    with pytest.raises(ResumeError, match="nothing to resume"):
        tune_in_folder(SETTINGS, scenarios, tmp_path, CountingEngine(), resume=True)
    tune_in_folder(TuneSettings("pid", budget=5), scenarios, tmp_path, CountingEngine())
    with pytest.raises(ResumeError, match="budget"):
        tune_in_folder(TuneSettings("pid", budget=6), scenarios, tmp_path, CountingEngine(),
                       resume=True)


def test_dask_cluster_gives_the_local_result() -> None:
    distributed = pytest.importorskip("distributed")
    scenarios = tuning_scenarios(2, seed=4, stroke_mm=STROKE_MM)
    settings = TuneSettings("pid", budget=5, seed=4)
    with LocalEngine(workers=2) as pool:
        local = tune(settings, scenarios, pool)
    assert local.throughput is not None  # CPU time measured in the worker processes
    assert local.throughput.workers == 2 and local.throughput.runs_cpu_s > 0
    _same(local, tune(settings, scenarios, SerialEngine()))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        engine = DaskEngine(client=client)
        assert engine.workers == 1
        on_dask = tune(settings, scenarios, engine)
        engine.close()
    assert on_dask.throughput is not None  # CPU time of the worker's thread
    assert on_dask.throughput.engine == "dask" and on_dask.throughput.runs_cpu_s > 0
    _same(on_dask, local)
    assert on_dask.runs_executed == local.runs_executed
