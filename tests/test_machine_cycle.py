"""The full machine cycle in lockstep: every axis homes, every step, figures within spec; at
another SYNC period and with a third axis, each from the machine description alone."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bus_observer.model import BusModel
from dbc import MachineDescription, contract_for, load_machine
from dbc.machine_file import MACHINE_PATH, loads_machine, with_sync_period
from rig.lockstep import BenchOptions, BenchResult, run_bench
from rig.log_io import read_log
from tools.bus.decode import decode_frames, write_csv
from tools.plot import build_figures, load_trace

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


# ------------------------------------------------------------------ from the description alone
TABLE_AXIS = """
[[axes]]
name = "table"
node_id = 3
mode = "csp"
park_m = 0.0
soft_limits_m = [-0.002, 0.1]
max_speed_m_s = 0.3
following_error_limit_m = 0.002
quick_stop_deceleration_m_s2 = 2.0
identity = { device_type = 0x00020192, vendor_id = 0x42524348, product_code = 0x00040001 }
scaling = { encoder_increments = 1_000_000, feed_um = 10_000, rated_torque_mnm = 22_000 }
homing = { method = 21, offset_m = 0.005 }
moves = [
    { step = "index", to_m = 0.090, profile = "table" },
    { step = "lift_up", to_m = 0.0, profile = "table" },
]
tpdos = [{ number = 1, objects = ["statusword", "position_actual"], transmission_type = 1 }]
[[axes.rpdos]]
number = 1
objects = ["controlword", "target_position"]
transmission_type = 1
event_timer_ms = 10
[axes.emulation]
plant = "generic"
moving_mass_kg = 40.0
peak_torque_nm = 45.0
rotor_inertia_kgm2 = 0.003
travel_m = [-0.005, 0.105]
home_switch_m = 0.005
"""


def three_axes() -> MachineDescription:
    """The paper's machine and a part-indexing table on node 3 (CSP), in the file alone: the
    axis, its step ``index`` after ``unclamp`` and its profile."""
    text = MACHINE_PATH.read_text(encoding="utf-8")
    text = text.replace('    { name = "lift_up", code = 9 },',
                        '    { name = "index", code = 13 },\n    { name = "lift_up", code = 9 },')
    text = text.replace('    { name = "lift", velocity_m_s = 0.500,',
                        '    { name = "table", velocity_m_s = 0.2, acceleration_m_s2 = 2.0, '
                        'jerk_m_s3 = 20.0 },\n    { name = "lift", velocity_m_s = 0.500,')
    return loads_machine(text + TABLE_AXIS)


@pytest.fixture(scope="module")
def table_run(tmp_path_factory: pytest.TempPathFactory) -> BenchResult:
    out: Path = tmp_path_factory.mktemp("table")
    return run_bench(BenchOptions(machine=three_axes(), machine_cycle=True, out_dir=out))


def test_a_third_axis_is_brought_up_and_moved_in_its_step(table_run: BenchResult) -> None:
    summary = table_run.summary
    assert summary["faults"] == []
    assert [d.node_id for d in table_run.drives] == [1, 2, 3]
    names = [name for _, name, _ in table_run.firmware.sequencer.step_durations_s]
    assert "index" in names
    table_mm = table_run.trace.column("table_position_mm")
    assert table_mm.max() == pytest.approx(90.0, abs=0.5)
    assert table_run.trace.column("table_ref_position_mm").max() == pytest.approx(90.0)
    assert summary["table_speed_peak_mm_s"] == pytest.approx(200.0, rel=0.02)
    assert summary["cut_speed_mean_mm_s"] == pytest.approx(100.0, rel=0.01)


def test_decode_dashboard_and_plots_show_the_third_axis(table_run: BenchResult) -> None:
    out = table_run.out_dir
    assert out is not None
    contract = contract_for(table_run.firmware.machine)
    text = io.StringIO()
    write_csv(decode_frames(read_log(out / "can.log"), contract), text, contract, si=True)
    header = text.getvalue().splitlines()[0].split(",")
    assert "TPDO1_N3.PositionActual[m]" in header
    model = BusModel(contract)
    model.feed_all(read_log(out / "can.log"))
    table = model.snapshot().drive(3)
    assert table.axis == "table" and table.nmt == "operational"
    assert table.position_mm == pytest.approx(0.0, abs=0.5)
    assert "table" in build_figures(load_trace(out))


@pytest.fixture(scope="module")
def two_ms() -> BenchResult:
    machine = with_sync_period(load_machine(), 2000)
    return run_bench(BenchOptions(machine=machine, machine_cycle=True, seed=3))


def test_a_two_ms_sync_period_from_the_description_runs_the_cycle_in_spec(
        two_ms: BenchResult) -> None:
    summary = two_ms.summary
    assert summary["faults"] == []
    assert summary["sync_period_us"] == 2000
    assert [d.store.get(0x1006) for d in two_ms.drives] == [2000, 2000]
    assert summary["cut_speed_mean_mm_s"] == pytest.approx(100.0, rel=0.01)
    assert summary["return_speed_mean_mm_s"] == pytest.approx(200.0, rel=0.01)
    assert 75.0 <= summary["cutting_force_peak_kn"] <= 85.0
    assert summary["tracking_error_peak_mm"] <= 0.05
    period_s = np.diff(two_ms.trace.column("t_s"))
    assert np.allclose(period_s, 0.002)
