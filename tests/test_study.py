"""The controller study: its statement, its statistics and a tiny end-to-end run."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest

from tools.cli import main
from tools.tuning.engines import SerialEngine
from tools.tuning.objective import RunMetrics
from tools.tuning.study import Row, StudySettings, compare, run_study, summarise

STROKE_MM = 200.0


def _row(name: str, peak_um: float, rms_um: float, faulted: int = 0) -> Row:
    values = {"tracking_error_peak_mm_median": peak_um / 2e3,
              "tracking_error_peak_mm_worst": peak_um / 1e3,
              "tracking_error_rms_mm_median": rms_um / 2e3,
              "tracking_error_rms_mm_worst": rms_um / 1e3}
    return Row(name, "tuned", values, fault_runs=faulted, limit_runs=0,
               infeasible_runs=faulted, runs=10)


def test_statement_says_whether_asmpid_beat_each_baseline() -> None:
    rows = [_row("asmpid", 10, 4), _row("pid", 20, 5), _row("cascade", 15, 6)]
    assert compare(rows).startswith("Tuned ASMPID beat every tuned baseline")
    rows = [_row("asmpid", 10, 4), _row("pid", 20, 5), _row("cascade", 8, 3)]
    text = compare(rows)
    assert text.startswith("Tuned ASMPID beat pid but not cascade")
    assert "lower on 0 of 4 error figures (worst-case peak 10.0 µm vs 8.0 µm): lost to" in text
    mixed = [_row("asmpid", 10, 4), _row("pid", 12, 3)]
    assert compare(mixed).endswith("lower on 2 of 4 error figures "
                                   "(worst-case peak 10.0 µm vs 12.0 µm): mixed).")


def test_fewer_infeasible_draws_decide_before_the_error_figures() -> None:
    rows = [_row("asmpid", 10, 4, faulted=1), _row("pid", 20, 5), _row("cascade", 20, 5)]
    assert compare(rows).startswith("Tuned ASMPID did not beat the tuned baselines")
    rows = [_row("asmpid", 10, 4), _row("pid", 5, 2, faulted=2)]
    text = compare(rows)
    assert text.startswith("Tuned ASMPID beat every tuned baseline")
    assert "0 vs 2 draws infeasible" in text


def test_summary_takes_median_and_worst_over_finite_figures() -> None:
    base = RunMetrics(0.01, 0.004, 0.002, 0.0, 30.0, 90.0, 40.0, 0, 1.0)
    runs = [base, replace(base, tracking_error_peak_mm=0.03),
            replace(base, tracking_error_peak_mm=math.nan, faults=("f",))]
    row = summarise("pid", "tuned", runs)
    assert row.values["tracking_error_peak_mm_median"] == pytest.approx(0.02)
    assert row.values["tracking_error_peak_mm_worst"] == pytest.approx(0.03)
    assert (row.fault_runs, row.limit_runs, row.infeasible_runs, row.runs) == (1, 0, 1, 3)


def test_tiny_study_writes_table_plots_and_statement(tmp_path: Path) -> None:
    settings = StudySettings(budget=5, tuning_count=1, tuning_stroke_mm=STROKE_MM,
                             holdout_count=2, holdout_stroke_mm=STROKE_MM)
    result = run_study(settings, tmp_path, SerialEngine())
    assert [(r.controller, r.variant) for r in result.rows] == [
        (c, v) for c in ("asmpid", "pid", "cascade") for v in ("default", "tuned")]
    for name in ("study.json", "study.md", "study-errors.png", "study-worst-trace.png"):
        assert (tmp_path / name).stat().st_size > 0
    record = json.loads((tmp_path / "study.json").read_text())
    assert record["statement"] == result.statement
    assert "as measured on 2 draws" in result.statement
    assert record["command"].startswith("broach study --budget 5 --scenarios 1 --stroke-mm 200")
    for name, tuning in result.tuning.items():
        assert tuning.best_cost <= tuning.start_cost
        assert (tmp_path / f"tune-{name}" / f"{name}.toml").is_file()


def test_study_command_refuses_bad_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "--resume"]) == 2
    assert "--resume needs --out" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["study", "--budget", "3"])
