"""The tuner: differential evolution over a controller's space, then a local polish.

The budget counts objective evaluations (parameter sets, each run on every tuning scenario).
A share of it goes to ``scipy.optimize.differential_evolution`` on the unit cube: a Latin
hypercube population with the controller's own defaults as its first member, whole
generations handed to the engine at once. The rest goes to a bounded Nelder-Mead (or
Powell) polish from the best point; its scenario runs still go out in parallel.

Every run lands in the :class:`~tools.tuning.cache.EvaluationCache` as it finishes. The
sweep is deterministic for a seed, so resuming replays it: points already run come from the
cache and only the missing runs execute. The sweep counts the runs it executes apart from
those the cache gives and times itself (:mod:`tools.tuning.throughput`); the figures ride
along in :attr:`TuneResult.throughput`, outside everything the seed decides.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import differential_evolution, minimize
from scipy.stats import qmc

from controller_fw.control import ControllerParams
from controller_fw.errors import ConfigError
from tools.errors import ToolError
from tools.tuning.cache import EvaluationCache, task_key
from tools.tuning.engines import Engine, SerialEngine
from tools.tuning.objective import (
    RunMetrics,
    RunTask,
    Weights,
    evaluate_run,
    failed_metrics,
    set_cost,
)
from tools.tuning.scenarios import Scenario
from tools.tuning.space import (
    GAIN_FACTOR,
    RATE_FACTOR,
    ParameterSpace,
    UnitVector,
    space_for,
)
from tools.tuning.throughput import Throughput, ThroughputMeter

POLISH_METHODS = ("Nelder-Mead", "Powell")
MIN_POPULATION = 5
"""The smallest population differential evolution accepts."""
SIMPLEX_STEP = 0.1
"""Edge of the polish's initial simplex in unit-cube coordinates."""

Progress = Callable[[float, float], None]
"""Called as runs finish: (evaluations completed so far, best cost so far)."""


class TuningError(ToolError, ValueError):
    """Settings a sweep cannot run with."""


class BudgetExhaustedError(Exception):
    """Raised inside the polish when the evaluation budget is spent."""


@dataclass(frozen=True)
class TuneSettings:
    """How a controller is tuned.

    Attributes:
        controller: ``"asmpid"``, ``"pid"`` or ``"cascade"``.
        budget: objective evaluations (parameter sets) in all.
        seed: seed of the population and of the evolution.
        de_share: share of the budget for differential evolution, the rest for the polish.
        population: DE population (at least 5); None picks ``round(sqrt(1.5·DE budget))``
            in 5..20.
        polish: ``"Nelder-Mead"`` or ``"Powell"``.
        weights: the cost of a run.
        base: the starting parameters (None: the controller's defaults).
        gain_range: gains are searched from start / gain_range to start · gain_range.
        rate_range: adaptation rates likewise (ASMPID's γ).
    """

    controller: str
    budget: int = 60
    seed: int = 1
    de_share: float = 0.7
    population: int | None = None
    polish: str = "Nelder-Mead"
    weights: Weights = field(default_factory=Weights)
    base: ControllerParams | None = None
    gain_range: float = GAIN_FACTOR
    rate_range: float = RATE_FACTOR

    def __post_init__(self) -> None:
        if self.budget < MIN_POPULATION:
            raise TuningError(f"budget must be >= {MIN_POPULATION} evaluations, "
                              f"got {self.budget}")
        if not 0 < self.de_share <= 1:
            raise TuningError(f"de_share must be in (0, 1], got {self.de_share}")
        if self.polish not in POLISH_METHODS:
            raise TuningError(f"polish must be one of {', '.join(POLISH_METHODS)}, "
                              f"got {self.polish!r}")
        if not (self.gain_range > 1 and self.rate_range > 1):
            raise TuningError(f"range factors must be > 1, got gain {self.gain_range}, "
                              f"rate {self.rate_range}")
        if self.population is not None and self.population < MIN_POPULATION:
            raise TuningError(f"population must be >= {MIN_POPULATION}, got {self.population}")

    def population_size(self) -> int:
        """The DE population this budget gets."""
        if self.population is not None:
            return min(self.population, self.budget)
        de_budget = self.budget * self.de_share
        return min(max(round(math.sqrt(1.5 * de_budget)), MIN_POPULATION), 20, self.budget)


@dataclass(frozen=True)
class Evaluation:
    """One evaluated parameter set."""

    index: int
    stage: str
    unit: tuple[float, ...]
    values: dict[str, float]
    cost: float
    feasible: bool


@dataclass
class TuneResult:
    """The outcome of a sweep."""

    controller: str
    space: ParameterSpace
    scenarios: tuple[Scenario, ...]
    start_params: ControllerParams
    best_params: ControllerParams
    start_cost: float
    best_cost: float
    start_runs: list[RunMetrics]
    best_runs: list[RunMetrics]
    evaluations: int
    runs_executed: int
    runs_cached: int
    history: list[Evaluation]
    throughput: Throughput | None = field(default=None, compare=False)
    """Runs per minute of the sweep (timing: not decided by the seed)."""

    @property
    def improvement(self) -> float:
        """Relative improvement of the cost over the start (0.25 = 25 % lower)."""
        return 1.0 - self.best_cost / self.start_cost if self.start_cost else 0.0


class Tuner:
    """One sweep of one controller over a scenario set on an engine."""

    def __init__(self, settings: TuneSettings, scenarios: Sequence[Scenario],
                 engine: Engine | None = None, cache: EvaluationCache | None = None,
                 progress: Progress | None = None) -> None:
        if not scenarios:
            raise TuningError("tuning needs at least one scenario")
        self.settings = settings
        self.space = space_for(settings.controller, settings.base, settings.gain_range,
                               settings.rate_range)
        self.scenarios = tuple(scenarios)
        self.engine = engine if engine is not None else SerialEngine()
        self.cache = cache if cache is not None else EvaluationCache()
        self.progress = progress
        self.history: list[Evaluation] = []
        self.runs_executed = 0
        self.runs_cached = 0
        self.meter = ThroughputMeter(self.engine.name, self.engine.workers)
        self._best: tuple[float, int, list[RunMetrics]] = (math.inf, -1, [])
        self._start: tuple[float, list[RunMetrics]] | None = None
        self._stage = "de"
        self._seen: set[tuple[float, ...]] = set()

    # ------------------------------------------------------------------ evaluation
    def _tasks(self, params: ControllerParams) -> list[RunTask]:
        return [RunTask(self.settings.controller, params, s) for s in self.scenarios]

    def evaluate(self, points: Sequence[UnitVector]) -> list[float]:
        """The costs of unit-cube points; runs missing from the cache go to the engine."""
        fresh = [p for p in points if tuple(float(u) for u in p) not in self._seen]
        if len(self.history) + len(fresh) > self.settings.budget:
            raise BudgetExhaustedError
        params: list[ControllerParams | str] = []
        for point in points:
            try:
                params.append(self.space.params(point))
            except ConfigError as exc:
                params.append(f"invalid parameters: {exc}")
        todo: dict[str, RunTask] = {}
        for p in params:
            if not isinstance(p, str):
                todo.update((task_key(t), t) for t in self._tasks(p))
        missing = {k: t for k, t in todo.items() if self.cache.get(k) is None}
        self.runs_cached += len(todo) - len(missing)
        self.meter.cached(len(todo) - len(missing))
        self.meter.batch(len(missing))
        done = len(self.history) + (len(todo) - len(missing)) / len(self.scenarios)
        self._report(done)
        for key, metrics in zip(missing, self.engine.map(evaluate_run, list(missing.values())),
                                strict=True):
            self.cache.put(key, metrics)
            self.runs_executed += 1
            self.meter.executed(metrics)
            done += 1 / len(self.scenarios)
            self._report(done)
        costs = []
        for point, p in zip(points, params, strict=True):
            runs = ([failed_metrics(p)] * len(self.scenarios) if isinstance(p, str) else
                    [self.cache.get(task_key(t)) or failed_metrics("lost")
                     for t in self._tasks(p)])
            costs.append(self._record(point, runs))
        self._report(len(self.history))
        return costs

    def _record(self, point: UnitVector, runs: list[RunMetrics]) -> float:
        cost = set_cost(runs, self.settings.weights)
        unit = tuple(float(u) for u in point)
        if unit in self._seen:
            return cost  # the polish revisiting a point of this sweep: not a new evaluation
        self._seen.add(unit)
        index = len(self.history)
        stage = "start" if index == 0 else self._stage
        self.history.append(Evaluation(index, stage, unit,
                                       self.space.values(point), cost,
                                       all(r.feasible for r in runs)))
        if index == 0:
            self._start = (cost, runs)
        if cost < self._best[0]:
            self._best = (cost, index, runs)
        return cost

    def _report(self, done: float) -> None:
        if self.progress is not None:
            self.progress(done, self._best[0])

    # ------------------------------------------------------------------ the sweep
    def initial_population(self) -> UnitVector:
        """Latin hypercube points with the starting parameters as the first member."""
        size, dims = self.settings.population_size(), self.space.size
        sampler = qmc.LatinHypercube(d=dims, rng=np.random.default_rng(self.settings.seed))
        population: UnitVector = np.asarray(sampler.random(size), dtype=float)
        population[0] = self.space.start()
        return population

    def run(self) -> TuneResult:
        """Run the sweep to its budget and return the best parameters found."""
        s = self.settings
        population = self.initial_population()
        generations = max(int(s.budget * s.de_share) // len(population), 1)
        bounds = [(0.0, 1.0)] * self.space.size

        def batch(x: UnitVector) -> UnitVector:
            costs: UnitVector = np.array(self.evaluate(list(np.atleast_2d(x.T))), dtype=float)
            return costs

        self._stage = "de"
        differential_evolution(batch, bounds, init=population, maxiter=generations - 1,
                               vectorized=True, updating="deferred", polish=False,
                               rng=s.seed, tol=0.0, atol=0.0)
        self._polish(bounds)
        return self._result()

    def _polish(self, bounds: list[tuple[float, float]]) -> None:
        remaining = self.settings.budget - len(self.history)
        if remaining < 1:
            return
        self._stage = "polish"
        x0 = self._unit_of(self._best[1])

        def single(x: UnitVector) -> float:
            return self.evaluate([np.asarray(x, dtype=float)])[0]

        # The budget itself stops the polish (BudgetExhaustedError); revisits of points are free.
        options: dict[str, Any] = {"maxfev": 10 * (remaining + self.space.size + 1)}
        if self.settings.polish == "Nelder-Mead":
            simplex = [x0]
            for axis in range(self.space.size):
                vertex = x0.copy()
                step = SIMPLEX_STEP if x0[axis] + SIMPLEX_STEP <= 1.0 else -SIMPLEX_STEP
                vertex[axis] += step
                simplex.append(vertex)
            options |= {"initial_simplex": np.array(simplex), "xatol": 1e-3, "fatol": 1e-4}
        with contextlib.suppress(BudgetExhaustedError):
            minimize(single, x0, method=self.settings.polish, bounds=bounds, options=options)

    def _unit_of(self, index: int) -> UnitVector:
        return np.array(self.history[index].unit)

    def _result(self) -> TuneResult:
        if self._start is None:
            raise TuningError("the sweep evaluated nothing")
        best_cost, best_index, best_runs = self._best
        return TuneResult(
            controller=self.settings.controller, space=self.space, scenarios=self.scenarios,
            start_params=self.space.base,
            best_params=self.space.params(self._unit_of(best_index)),
            start_cost=self._start[0], best_cost=best_cost, start_runs=self._start[1],
            best_runs=best_runs, evaluations=len(self.history),
            runs_executed=self.runs_executed, runs_cached=self.runs_cached,
            history=self.history, throughput=self.meter.result(),
        )


def tune(settings: TuneSettings, scenarios: Sequence[Scenario], engine: Engine | None = None,
         cache: EvaluationCache | None = None, progress: Progress | None = None) -> TuneResult:
    """Tune ``settings.controller`` on ``scenarios``; see :class:`Tuner`."""
    return Tuner(settings, scenarios, engine, cache, progress).run()
