"""The tuning objective: one bench run per (controller parameters, scenario), then its cost.

:func:`evaluate_run` is a pure, picklable function of a :class:`RunTask`: it runs the main
stroke in lockstep and returns its :class:`RunMetrics`; the same task gives the same metrics
on any engine, in any process. The cost of a run is a weighted sum of figures a machine
builder signs off, each divided by a scale it is judged against:

    J = w_pk·e_pk/0.05 mm + w_rms·e_rms/0.02 mm + w_os·(os_top + os_bottom)/0.05 mm
        + w_Trms·T_rms/75 N·m + w_Tpk·T_pk/215 N·m

(cut tracking error peak and RMS, overshoot at both stroke ends, motor torque RMS over the
run and its peak against the continuous and peak ratings). A run with a fault, a torque
command at the controller's limit, or a figure that is not finite is infeasible and costs
``penalty + faults + saturated cycles / 1000 + (1 − share of the run completed)``, so it
ranks behind every feasible run but infeasible points still order among themselves.
A set of scenarios costs ``(1 − worst_share)·mean + worst_share·max`` of its runs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

from controller_fw.control import ControllerConfig, ControllerParams
from controller_fw.errors import ConfigError
from drive_emulator.plant.checks import PlantError
from rig.lockstep import BenchOptions, BenchResult, run_bench
from tools.tuning.scenarios import Scenario


def controller_config(controller: str, params: ControllerParams) -> ControllerConfig:
    """A controller configuration that runs ``controller`` with ``params``."""
    changes: dict[str, Any] = {controller: params}
    return replace(ControllerConfig(type=controller), **changes)


@dataclass(frozen=True)
class RunTask:
    """One bench run of a controller with given parameters on one scenario."""

    controller: str
    params: ControllerParams
    scenario: Scenario

    def options(self) -> BenchOptions:
        """The bench options of this run."""
        base = self.scenario.options()
        firmware = replace(base.firmware,
                           controller=controller_config(self.controller, self.params))
        return replace(base, controller=self.controller, firmware=firmware)


@dataclass(frozen=True)
class RunMetrics:
    """The figures of one run that the objective and the study use.

    Attributes:
        tracking_error_peak_mm: peak tracking error in the cut.
        tracking_error_rms_mm: RMS tracking error in the cut.
        overshoot_top_mm: overshoot at the end of the cut.
        overshoot_bottom_mm: overshoot at the end of the return.
        torque_rms_nm: RMS motor torque over the run.
        torque_peak_nm: peak motor torque.
        energy_per_cycle_kj: motoring energy of the main motor per cycle.
        saturated_cycles: cycles with the torque command at the controller's limit.
        completed: share of the planned run that was simulated (1.0 when it finished).
        faults: the run's faults (empty when none).
        wall_s: wall time of the evaluation in its worker (build, run, figures), s.
        cpu_s: CPU time of the evaluation in its worker's thread, s.

    ``wall_s`` and ``cpu_s`` are timing: not part of any cost, and left out of the
    comparison of two metrics (equal figures are equal metrics whatever they took).
    """

    tracking_error_peak_mm: float
    tracking_error_rms_mm: float
    overshoot_top_mm: float
    overshoot_bottom_mm: float
    torque_rms_nm: float
    torque_peak_nm: float
    energy_per_cycle_kj: float
    saturated_cycles: int
    completed: float
    faults: tuple[str, ...] = ()
    wall_s: float = field(default=0.0, compare=False)
    cpu_s: float = field(default=0.0, compare=False)

    @property
    def overshoot_mm(self) -> float:
        """The larger overshoot of the two stroke ends."""
        return max(self.overshoot_top_mm, self.overshoot_bottom_mm)

    @property
    def feasible(self) -> bool:
        """No fault, no torque limit hit, every figure finite."""
        figures = (self.tracking_error_peak_mm, self.tracking_error_rms_mm,
                   self.overshoot_top_mm, self.overshoot_bottom_mm, self.torque_rms_nm,
                   self.torque_peak_nm)
        return (not self.faults and self.saturated_cycles == 0
                and all(math.isfinite(v) for v in figures))

    def to_json(self) -> dict[str, Any]:
        """Plain values (floats written so that :meth:`from_json` reads them back equal)."""
        values = asdict(self)
        values["faults"] = list(self.faults)
        return values

    @classmethod
    def from_json(cls, values: Mapping[str, Any]) -> RunMetrics:
        """The metrics written by :meth:`to_json`."""
        names = {f.name for f in fields(cls)}
        kwargs = {k: v for k, v in values.items() if k in names}
        kwargs["faults"] = tuple(kwargs.get("faults", ()))
        return cls(**kwargs)


def metrics_from_result(result: BenchResult, torque_limit_permille: float) -> RunMetrics:
    """The metrics of a finished bench run."""
    s = result.summary
    torque_nm = result.trace.column("motor_torque_nm")
    command = result.trace.column("torque_command_permille")
    torque_rms = float(np.sqrt(np.mean(torque_nm**2))) if torque_nm.size else math.nan
    saturated = int(np.count_nonzero(np.abs(command) >= torque_limit_permille * (1 - 1e-9)))
    planned_s = float(s["planned_cycle_time_s"])
    run_s = float(s["simulated_s"]) - float(s["boot_time_s"])
    done = not s["faults"]
    completed = 1.0 if done else min(max(run_s / planned_s, 0.0), 1.0) if planned_s > 0 else 0.0
    return RunMetrics(
        tracking_error_peak_mm=float(s["tracking_error_peak_mm"]),
        tracking_error_rms_mm=float(s["tracking_error_rms_mm"]),
        overshoot_top_mm=float(s["overshoot_top_mm"]),
        overshoot_bottom_mm=float(s["overshoot_bottom_mm"]),
        torque_rms_nm=torque_rms,
        torque_peak_nm=float(s["motor_torque_peak_nm"]),
        energy_per_cycle_kj=float(s["energy_per_cycle_kj"]),
        saturated_cycles=saturated,
        completed=completed,
        faults=tuple(str(f) for f in s["faults"]),
    )


def failed_metrics(reason: str) -> RunMetrics:
    """The metrics of a run that could not be built or blew up numerically."""
    nan = math.nan
    return RunMetrics(nan, nan, nan, nan, nan, nan, nan, 0, 0.0, (reason,))


def run_task(task: RunTask) -> BenchResult:
    """Run the bench for ``task`` and keep its trace (for plots and reports)."""
    return run_bench(task.options())


def evaluate_run(task: RunTask) -> RunMetrics:
    """Run ``task`` and return its metrics; pure and picklable, for every engine.

    The metrics carry the evaluation's wall time and CPU time, both measured here, in the
    worker. The CPU time is the calling thread's (``time.thread_time``): a lockstep run is
    single-threaded, and a worker that is a thread of a larger process (Dask's threads)
    would count its neighbours' work in the process's CPU time.
    """
    started_s, started_cpu_s = time.perf_counter(), time.thread_time()
    try:
        result = run_task(task)
    except (ConfigError, PlantError, ArithmeticError) as exc:
        metrics = failed_metrics(f"{type(exc).__name__}: {exc}")
    else:
        metrics = metrics_from_result(result, task.params.torque_limit_permille)
    return replace(metrics, wall_s=time.perf_counter() - started_s,
                   cpu_s=time.thread_time() - started_cpu_s)


@dataclass(frozen=True)
class Weights:
    """Weights and scales of the cost of a run, and how scenarios are combined."""

    peak_error: float = 1.0
    peak_error_scale_mm: float = 0.05
    rms_error: float = 1.0
    rms_error_scale_mm: float = 0.02
    overshoot: float = 0.5
    overshoot_scale_mm: float = 0.05
    torque_rms: float = 0.25
    torque_rms_scale_nm: float = 75.0
    torque_peak: float = 0.25
    torque_peak_scale_nm: float = 215.0
    worst_share: float = 0.5
    penalty: float = 1000.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"weights.{f.name} must be >= 0 and finite, got {value!r}")
        if self.worst_share > 1:
            raise ValueError(f"weights.worst_share must be <= 1, got {self.worst_share}")


def run_cost(metrics: RunMetrics, weights: Weights | None = None) -> float:
    """The cost of one run (see the module docstring)."""
    w = weights or Weights()
    if not metrics.feasible:
        return (w.penalty + len(metrics.faults) + metrics.saturated_cycles / 1000.0
                + (1.0 - metrics.completed))
    return (w.peak_error * metrics.tracking_error_peak_mm / w.peak_error_scale_mm
            + w.rms_error * metrics.tracking_error_rms_mm / w.rms_error_scale_mm
            + w.overshoot * (metrics.overshoot_top_mm + metrics.overshoot_bottom_mm)
            / w.overshoot_scale_mm
            + w.torque_rms * metrics.torque_rms_nm / w.torque_rms_scale_nm
            + w.torque_peak * metrics.torque_peak_nm / w.torque_peak_scale_nm)


def set_cost(runs: Sequence[RunMetrics], weights: Weights | None = None) -> float:
    """The cost of a parameter set over its scenario runs: mean and worst case blended."""
    w = weights or Weights()
    if not runs:
        raise ValueError("a set cost needs at least one run")
    costs = [run_cost(m, w) for m in runs]
    return (1.0 - w.worst_share) * float(np.mean(costs)) + w.worst_share * max(costs)
