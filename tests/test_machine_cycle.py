"""The full machine cycle in lockstep: both axes home, every step, figures within spec."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from tools.bench import BenchOptions, BenchResult, run_bench

STEPS = ("clamp", "lift_down", "engage", "cut", "retrieve", "return", "unclamp", "lift_up")


@pytest.fixture(scope="module")
def machine(tmp_path_factory: pytest.TempPathFactory) -> BenchResult:
    out: Path = tmp_path_factory.mktemp("machine")
    return run_bench(BenchOptions(seed=3, cycles=2, machine_cycle=True, out_dir=out))


@pytest.fixture(scope="module")
def summary(machine: BenchResult) -> dict[str, Any]:
    return machine.summary


def test_both_axes_home_and_two_cycles_complete_without_fault(
    machine: BenchResult, summary: dict[str, Any]
) -> None:
    assert summary["faults"] == []
    assert summary["cycles_completed"] == 2
    messages = " ".join(machine.firmware.status.messages)
    assert "homing" in messages
    assert [d.node_id for d in machine.drives] == [1, 2]
    homed = [d for d in machine.drives if d.store.get(0x6098, 0) in (19, 21)]
    assert len(homed) == 2


def test_every_step_runs_in_order(machine: BenchResult, summary: dict[str, Any]) -> None:
    names = [name for _, name, _ in machine.firmware.sequencer.step_durations_s]
    # Homing leaves each axis at its home switch: a prepare step brings it to the start.
    assert names == ["prepare", *STEPS, *STEPS]
    assert set(summary["phase_durations_s"]) == {"prepare", *STEPS}


def test_cut_and_return_speeds_within_1_percent(summary: dict[str, Any]) -> None:
    assert summary["cut_speed_mean_mm_s"] == pytest.approx(100.0, rel=0.01)
    assert summary["return_speed_mean_mm_s"] == pytest.approx(200.0, rel=0.01)


def test_peak_cutting_force_75_to_85_kn(summary: dict[str, Any]) -> None:
    assert 75.0 <= summary["cutting_force_peak_kn"] <= 85.0


def test_cycle_time_within_10_percent_of_the_plan(summary: dict[str, Any]) -> None:
    assert summary["cycle_time_s"] == pytest.approx(summary["planned_cycle_time_s"], rel=0.10)


def test_peak_tracking_error_in_the_cut_at_most_0_05_mm(summary: dict[str, Any]) -> None:
    assert summary["tracking_error_peak_mm"] <= 0.05


def test_lift_moves_its_stroke(summary: dict[str, Any], machine: BenchResult) -> None:
    lift_mm = machine.trace.column("lift_position_mm")
    assert lift_mm.min() == pytest.approx(0.0, abs=0.5)
    assert lift_mm.max() == pytest.approx(700.0, abs=0.5)
    assert summary["lift_speed_peak_mm_s"] == pytest.approx(500.0, rel=0.02)
