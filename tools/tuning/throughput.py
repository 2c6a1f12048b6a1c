"""Sweep throughput: scenario runs per minute, by the wall clock and by the workers' CPU time.

A scenario run is one :func:`~tools.tuning.objective.evaluate_run`: one lockstep stroke of
one scenario with one parameter set. Only runs a sweep executes count; a run taken from the
evaluation cache (a resumed sweep, a point the polish revisits) is a cache hit, counted
apart. Two rates answer two questions:

- wall clock: runs executed over the sweep's wall time (the optimiser, the cache and the
  engine's overhead included), in all and per worker used — what a sweep of this size
  costs on this engine;
- CPU: runs executed over the CPU time the workers spent in them (measured in each worker
  around its run and returned with the result) — runs per minute of one busy core, honest
  when the workers share cores with each other or with other jobs.

The figures are timing: they are written beside the results (``throughput`` in the
reports), never into anything a seed decides; the reports of two sweeps with the same seed
differ in them alone (and in the runs' own ``wall_s`` and ``cpu_s`` where runs are kept).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from time import perf_counter
from typing import Any

from tools.tuning.objective import RunMetrics

WHAT = ("scenario runs executed, each one lockstep stroke of one scenario; runs taken from "
        "the cache are counted apart and are not in the rates")
WALL_BASIS = "wall clock of the sweep (optimiser and engine overhead included)"
CPU_BASIS = "CPU time the workers spent in the runs (measured in each worker)"


@dataclass(frozen=True)
class Throughput:
    """How many scenario runs a sweep executed and how fast.

    Attributes:
        engine: the engine's name (``serial``, ``local``, ``dask``).
        workers: workers used: the engine's workers, at most the largest batch of runs it
            was given at once (a batch of one keeps one worker busy however many there
            are; 0 when nothing was executed).
        runs_executed: scenario runs executed.
        runs_cached: runs taken from the evaluation cache instead (not in the rates).
        wall_s: wall time of the sweep, s.
        runs_cpu_s: CPU time of the executed runs in their workers, s (0: not measured).
        runs_wall_s: wall time of the executed runs in their workers, s, added up (above
            ``runs_cpu_s`` when the workers waited for a core).
    """

    engine: str
    workers: int
    runs_executed: int
    runs_cached: int
    wall_s: float
    runs_cpu_s: float
    runs_wall_s: float = 0.0

    @property
    def runs_per_min_wall(self) -> float | None:
        """Runs executed per minute of wall time, all workers together (None: nothing
        executed)."""
        if self.runs_executed == 0 or self.wall_s <= 0:
            return None
        return self.runs_executed / (self.wall_s / 60.0)

    @property
    def runs_per_min_per_worker_wall(self) -> float | None:
        """:attr:`runs_per_min_wall` per worker used."""
        rate = self.runs_per_min_wall
        return rate / max(self.workers, 1) if rate is not None else None

    @property
    def runs_per_min_per_core_cpu(self) -> float | None:
        """Runs executed per minute of one busy core, from the workers' CPU time (None:
        nothing executed or not measured)."""
        if self.runs_executed == 0 or self.runs_cpu_s <= 0:
            return None
        return self.runs_executed / (self.runs_cpu_s / 60.0)

    def to_json(self, described: bool = True) -> dict[str, Any]:
        """Plain values: the counts, the times and the three rates, with what they count
        and their bases unless ``described`` is False."""
        record = {
            "engine": self.engine, "workers": self.workers,
            "runs_executed": self.runs_executed, "runs_cached": self.runs_cached,
            "wall_s": self.wall_s, "runs_cpu_s": self.runs_cpu_s,
            "runs_wall_s": self.runs_wall_s,
            "runs_per_min_wall": self.runs_per_min_wall,
            "runs_per_min_per_worker_wall": self.runs_per_min_per_worker_wall,
            "runs_per_min_per_core_cpu": self.runs_per_min_per_core_cpu,
        }
        if not described:
            return record
        return {"what": WHAT, **record, "wall_basis": WALL_BASIS, "cpu_basis": CPU_BASIS}

    @classmethod
    def from_json(cls, record: Mapping[str, Any]) -> Throughput:
        """The throughput written by :meth:`to_json`."""
        return cls(engine=str(record["engine"]), workers=int(record["workers"]),
                   runs_executed=int(record["runs_executed"]),
                   runs_cached=int(record["runs_cached"]), wall_s=float(record["wall_s"]),
                   runs_cpu_s=float(record["runs_cpu_s"]),
                   runs_wall_s=float(record.get("runs_wall_s", 0.0)))

    def text(self, label: str = "Throughput") -> str:
        """For the console: ``label``, the counts, then (on a line of its own) the rates
        with their bases."""
        head = (f"{label}: {self.runs_executed} scenario run(s) executed "
                f"({self.runs_cached} from the cache, not counted) in {self.wall_s:.1f} s "
                f"wall on {self.workers} worker(s) ({self.engine})")
        wall, per_worker = self.runs_per_min_wall, self.runs_per_min_per_worker_wall
        if wall is None or per_worker is None:
            return head
        per_core = self.runs_per_min_per_core_cpu
        cpu = ("not measured" if per_core is None else
               f"{per_core:.1f} runs/min per core ({self.runs_cpu_s:.1f} s CPU)")
        return (f"{head}:\n  by the wall clock {wall:.1f} runs/min, {per_worker:.1f} "
                f"runs/min per worker; by the workers' CPU time {cpu}")


def markdown_lines(throughput: Throughput, note: str = "") -> list[str]:
    """:meth:`Throughput.text` as a markdown paragraph, said to be timing (``note`` added)."""
    text = " ".join(line.strip() for line in throughput.text().splitlines())
    return [f"{text} (timing, not decided by the seed{note}).", ""]


def combined(parts: Iterable[Throughput], engine: str) -> Throughput:
    """The throughput of sweeps run one after the other: counts and times added, the most
    workers any of them used."""
    items = list(parts)
    return Throughput(engine=engine, workers=max((p.workers for p in items), default=0),
                      runs_executed=sum(p.runs_executed for p in items),
                      runs_cached=sum(p.runs_cached for p in items),
                      wall_s=sum(p.wall_s for p in items),
                      runs_cpu_s=sum(p.runs_cpu_s for p in items),
                      runs_wall_s=sum(p.runs_wall_s for p in items))


class ThroughputMeter:
    """Counts a sweep's runs and cache hits as they happen and times it from construction.

    Args:
        engine: the engine's name.
        workers: the engine's workers.
    """

    def __init__(self, engine: str, workers: int) -> None:
        self.engine = engine
        self.engine_workers = max(workers, 1)
        self.runs_executed = 0
        self.runs_cached = 0
        self.runs_cpu_s = 0.0
        self.runs_wall_s = 0.0
        self._largest_batch = 0
        self._started_s = perf_counter()

    def batch(self, runs: int) -> None:
        """``runs`` runs are handed to the engine at once."""
        self._largest_batch = max(self._largest_batch, runs)

    def executed(self, metrics: RunMetrics) -> None:
        """A run finished in a worker (its CPU time comes with its metrics)."""
        self.runs_executed += 1
        self.runs_cpu_s += metrics.cpu_s
        self.runs_wall_s += metrics.wall_s

    def cached(self, runs: int) -> None:
        """``runs`` runs were taken from the cache."""
        self.runs_cached += runs

    def result(self) -> Throughput:
        """The throughput so far."""
        workers = min(self.engine_workers, self._largest_batch)
        return Throughput(self.engine, workers, self.runs_executed, self.runs_cached,
                          perf_counter() - self._started_s, self.runs_cpu_s, self.runs_wall_s)
