"""Tuning: parameter spaces, the objective's ordering, the cache, the tuner on a small budget."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller_fw.config_file import load_config
from controller_fw.control import AsmpidParams, CascadeParams, PidParams
from rig.lockstep import BenchOptions, run_bench
from tools.tuning.cache import EvaluationCache, task_key
from tools.tuning.engines import SerialEngine
from tools.tuning.objective import RunMetrics, RunTask, Weights, run_cost, set_cost
from tools.tuning.outputs import config_text
from tools.tuning.scenarios import holdout_scenarios, tuning_scenarios
from tools.tuning.session import tune_in_folder
from tools.tuning.space import SpaceError, asmpid_space, pid_space, space_for
from tools.tuning.tuner import TuneSettings, TuningError, tune

STROKE_MM = 200.0  # the first tooth cuts at 150 mm


def _metrics(**changes: object) -> RunMetrics:
    base = RunMetrics(tracking_error_peak_mm=0.02, tracking_error_rms_mm=0.01,
                      overshoot_top_mm=0.01, overshoot_bottom_mm=0.0, torque_rms_nm=30.0,
                      torque_peak_nm=90.0, energy_per_cycle_kj=5.0, saturated_cycles=0,
                      completed=1.0)
    return replace(base, **changes)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- spaces
PID_KP = PidParams().kp_permille_per_mm


def test_spaces_start_at_the_defaults_and_stay_valid_at_the_corners() -> None:
    for name, defaults in (("asmpid", AsmpidParams()), ("pid", PidParams()),
                           ("cascade", CascadeParams())):
        space = space_for(name)
        assert space.params(space.start()) == defaults
        for corner in (np.zeros(space.size), np.ones(space.size)):
            space.params(corner)  # the dataclass checks pass at every corner
    asmpid = asmpid_space()
    assert asmpid.names == ("lambda_1_s", "kp0", "ki0", "kd0", "eta_permille",
                            "boundary_layer_mm_s", "gamma_p", "gamma_i", "gamma_d")
    top = asmpid.params(np.ones(asmpid.size))
    assert isinstance(top, AsmpidParams)
    assert top.kd0 == pytest.approx(AsmpidParams().kd0 * 4) and top.kd_bounds[1] >= top.kd0


def test_wide_ranges_widen_asmpid_gain_bounds_and_apply_to_all() -> None:
    for name in ("asmpid", "pid", "cascade"):
        space = space_for(name, gain=12.0, rate=20.0)
        for corner in (np.zeros(space.size), np.ones(space.size)):
            space.params(corner)
    top = asmpid_space(gain=12.0).params(np.ones(9))
    assert isinstance(top, AsmpidParams)
    ki_top = AsmpidParams().ki0 * 12
    assert top.ki0 == pytest.approx(ki_top) and top.ki_bounds[1] == pytest.approx(ki_top)
    assert pid_space(gain=12.0).dimensions[0].high == pytest.approx(PID_KP * 12)
    with pytest.raises(SpaceError, match="range factors"):
        space_for("pid", gain=1.0)


def test_log_dimension_maps_the_unit_interval_geometrically() -> None:
    kp = pid_space().dimensions[0]
    assert kp.value(0.0) == pytest.approx(PID_KP / 4)
    assert kp.value(0.5) == pytest.approx(PID_KP)
    assert kp.value(1.0) == pytest.approx(PID_KP * 4)
    assert kp.unit(kp.value(0.3)) == pytest.approx(0.3)


def test_space_refuses_wrong_names_and_sizes() -> None:
    with pytest.raises(SpaceError, match="controller must be one of"):
        space_for("fuzzy")
    with pytest.raises(SpaceError, match="expected 3 coordinates"):
        pid_space().params([0.5])


# -------------------------------------------------------------------------- scenarios
def test_scenario_sets_are_seeded_and_the_holdout_differs() -> None:
    tuning = tuning_scenarios(4, seed=3, stroke_mm=STROKE_MM)
    assert tuning == tuning_scenarios(4, seed=3, stroke_mm=STROKE_MM)
    assert tuning[0].name == "nominal" and tuning[0].plant.mass == 1.0
    for s in tuning[1:]:
        assert 0.7 <= s.plant.mass <= 1.3 and 0.8 <= s.material_factor <= 1.3
    holdout = holdout_scenarios(4, seed=3)
    assert {s.seed for s in holdout}.isdisjoint({s.seed for s in tuning})
    assert all(s.stroke_mm == 1235.0 for s in holdout)


# -------------------------------------------------------------------------- objective
def test_cost_is_the_documented_weighted_sum() -> None:
    m = _metrics()
    expected = 0.02 / 0.05 + 0.01 / 0.02 + 0.5 * 0.01 / 0.05 + 0.25 * 30 / 75 + 0.25 * 90 / 215
    assert run_cost(m) == pytest.approx(expected)
    worse = _metrics(tracking_error_peak_mm=0.04)
    assert set_cost([m, worse]) == pytest.approx(
        0.5 * (run_cost(m) + run_cost(worse)) / 2 + 0.5 * run_cost(worse))


def test_infeasible_runs_rank_last_but_still_order() -> None:
    feasible = _metrics(tracking_error_peak_mm=1.0)
    saturated = _metrics(saturated_cycles=50)
    one_fault = _metrics(faults=("following error",), completed=0.8)
    early_fault = _metrics(faults=("following error",), completed=0.1)
    two_faults = _metrics(faults=("a", "b"), completed=0.8)
    nan_run = _metrics(tracking_error_peak_mm=math.nan)
    costs = [run_cost(m) for m in (feasible, saturated, one_fault, early_fault, two_faults)]
    assert costs == sorted(costs)
    assert costs[1] >= Weights().penalty
    assert run_cost(nan_run) >= Weights().penalty


def test_cache_reads_back_and_drops_a_cut_line(tmp_path: Path) -> None:
    path = tmp_path / "cache.jsonl"
    task = RunTask("pid", PidParams(), tuning_scenarios(1, stroke_mm=STROKE_MM)[0])
    cache = EvaluationCache(path)
    metrics = _metrics(faults=("x",), overshoot_bottom_mm=math.nan)
    cache.put(task_key(task), metrics)
    cache.close()
    with path.open("a") as file:
        file.write('{"key": "cut sho')  # an interrupted write
    again = EvaluationCache(path, resume=True)
    restored = again.get(task_key(task))
    again.close()
    assert restored is not None and restored.faults == ("x",)
    assert math.isnan(restored.overshoot_bottom_mm)
    assert EvaluationCache(path, resume=True).get(task_key(task)) is not None


# ------------------------------------------------------------------------------ tuner
def test_tuner_improves_the_objective_on_a_small_budget() -> None:
    scenarios = tuning_scenarios(1, stroke_mm=STROKE_MM)
    result = tune(TuneSettings("pid", budget=10), scenarios, SerialEngine())
    assert result.evaluations == 10
    assert result.history[0].stage == "start"
    assert result.start_params == PidParams()
    assert result.best_cost < 0.9 * result.start_cost
    assert all(m.feasible for m in result.best_runs)


def test_settings_are_checked() -> None:
    with pytest.raises(TuningError, match="budget"):
        TuneSettings("pid", budget=4)
    with pytest.raises(TuningError, match="polish"):
        TuneSettings("pid", polish="BFGS")


def test_tuned_file_loads_and_runs_without_faults(tmp_path: Path) -> None:
    scenarios = tuning_scenarios(1, stroke_mm=STROKE_MM)
    result, files = tune_in_folder(TuneSettings("cascade", budget=6), scenarios, tmp_path,
                                   SerialEngine())
    config = load_config(files.config)
    assert config.controller.type == "cascade"
    assert config.controller.cascade == result.best_params
    run = run_bench(BenchOptions(stroke_mm=STROKE_MM, controller=config.controller.type,
                                 firmware=config))
    assert run.summary["faults"] == []
    assert run.summary["controller"] == "cascade"
    assert run.summary["tracking_error_peak_mm"] == pytest.approx(
        result.best_runs[0].tracking_error_peak_mm)
    assert files.report_md.read_text().startswith("# Tuning of cascade")


def test_config_text_round_trips_asmpid_bounds_and_none() -> None:
    params = replace(AsmpidParams(), boundary_layer_mm_s=None, kd_bounds=(0.0, 0.25))
    text = config_text("asmpid", params)
    assert 'boundary_layer_mm_s = "none"' in text
    assert "kd_bounds = [0.0, 0.25]" in text
