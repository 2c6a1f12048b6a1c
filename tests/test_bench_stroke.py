"""The broaching stroke end to end in lockstep: figures within spec, logs deterministic."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import can
import pytest

from dbc import load_machine
from dbc.cia301 import SYNC_COB_ID, FunctionCode, cob_id
from rig.lockstep import BenchOptions, BenchResult, run_bench

CONTROLLER_NODE_ID = load_machine().bus.controller_node_id


@pytest.fixture(scope="module")
def stroke(tmp_path_factory: pytest.TempPathFactory) -> BenchResult:
    return run_bench(BenchOptions(seed=1, out_dir=tmp_path_factory.mktemp("stroke")))


@pytest.fixture(scope="module")
def summary(stroke: BenchResult) -> dict[str, Any]:
    return stroke.summary


def test_stroke_completes_without_fault(summary: dict[str, Any]) -> None:
    assert summary["faults"] == []


def test_cut_speed_is_100_mm_s_within_2_percent(summary: dict[str, Any]) -> None:
    assert summary["cut_speed_mean_mm_s"] == pytest.approx(100.0, rel=0.02)


def test_return_speed_is_200_mm_s_within_2_percent(summary: dict[str, Any]) -> None:
    assert summary["return_speed_mean_mm_s"] == pytest.approx(200.0, rel=0.02)


def test_peak_cutting_force_is_75_to_85_kn(summary: dict[str, Any]) -> None:
    assert 75.0 <= summary["cutting_force_peak_kn"] <= 85.0


def test_peak_tracking_error_in_the_cut_is_at_most_0_1_mm(summary: dict[str, Any]) -> None:
    assert summary["tracking_error_peak_mm"] <= 0.1
    assert summary["tracking_error_rms_mm"] <= summary["tracking_error_peak_mm"]


def test_cycle_time_matches_the_plan(summary: dict[str, Any]) -> None:
    assert summary["cycle_time_s"] == pytest.approx(summary["planned_cycle_time_s"], abs=0.002)


def test_motor_stays_inside_its_ratings(summary: dict[str, Any]) -> None:
    assert summary["motor_torque_peak_nm"] <= 215.0
    assert 8.0 <= summary["motor_power_peak_kw"] <= 20.0


def test_run_folder_has_the_summary_and_a_readable_can_log(stroke: BenchResult) -> None:
    assert stroke.out_dir is not None
    written = json.loads((stroke.out_dir / "summary.json").read_text())
    keys = {
        "cut_speed_mean_mm_s", "cut_speed_ripple_pct", "return_speed_mean_mm_s",
        "cutting_force_peak_kn", "tracking_error_peak_mm", "tracking_error_rms_mm",
        "motor_torque_peak_nm", "motor_power_peak_kw", "cycle_time_s", "realtime_factor",
    }
    assert keys <= written.keys()
    assert all(isinstance(written[key], (int, float)) for key in keys)
    assert written["faults"] == []
    frames = list(can.LogReader(stroke.out_dir / "can.log"))
    ids = {frame.arbitration_id for frame in frames}
    assert {SYNC_COB_ID, cob_id(FunctionCode.TPDO1, 1), cob_id(FunctionCode.RPDO1, 1),
            cob_id(FunctionCode.HEARTBEAT, 1), cob_id(FunctionCode.HEARTBEAT, CONTROLLER_NODE_ID),
            cob_id(FunctionCode.TPDO1, CONTROLLER_NODE_ID),
            cob_id(FunctionCode.TPDO2, CONTROLLER_NODE_ID)} <= ids
    syncs = [frame for frame in frames if frame.arbitration_id == SYNC_COB_ID]
    assert len(syncs) == stroke.firmware.status.cycle


def _log_bytes(out: Path, seed: int) -> bytes:
    result = run_bench(BenchOptions(seed=seed, out_dir=out, stroke_mm=300.0))
    assert result.summary["cutting_force_peak_kn"] > 50.0  # the seed matters: metal is cut
    return (out / "can.log").read_bytes()


def test_same_seed_gives_a_byte_identical_can_log(tmp_path: Path) -> None:
    first = _log_bytes(tmp_path / "a", seed=7)
    second = _log_bytes(tmp_path / "b", seed=7)
    assert first == second
    assert _log_bytes(tmp_path / "c", seed=8) != first
