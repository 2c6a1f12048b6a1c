"""The virtual-prototype report: its figures against a hand computation from a run."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from dbc import load_machine
from rig.lockstep import BenchOptions, LockstepBench, run_bench
from rig.trace import Trace
from tools.cli import main
from tools.ram_stress import paper_ram_section
from tools.tuning.report import (
    NO_LIFT,
    Array,
    Item,
    PrototypeReport,
    markdown,
    prototype_report,
    report_of_result,
    report_of_run_dir,
    to_json,
)

OPTIONS = BenchOptions(stroke_mm=300.0)


def _true_screw_force_n() -> tuple[Array, Array]:
    """The plant's own screw force after every drive service of OPTIONS, and its trace."""
    bench = LockstepBench(OPTIONS)
    main_drive = bench.drives[0]
    service = main_drive.service
    force: list[float] = []

    def service_and_sample(sample_ns: int | None = None, hold_ns: int | None = None) -> None:
        service(sample_ns, hold_ns)
        force.append(main_drive.model.screw_force_n)

    main_drive.service = service_and_sample  # type: ignore[method-assign]
    try:
        bench.run([])
    finally:
        bench.close()
    return np.array(force, dtype=float), bench.trace.column("ram_velocity_mm_s").copy()


@pytest.mark.pure_build
def test_report_matches_a_hand_computation_from_the_run(tmp_path: Path) -> None:
    result = run_bench(replace(OPTIONS, out_dir=tmp_path))
    report = report_of_run_dir(tmp_path)
    with np.load(tmp_path / "trace.npz") as archive:
        torque, speed = archive["motor_torque_nm"], archive["motor_speed_rad_s"]
        velocity = archive["ram_velocity_mm_s"]

    # Screw force: the report's estimate against the plant's own, which no column records.
    true_force, true_velocity = _true_screw_force_n()
    np.testing.assert_array_equal(true_velocity, velocity)  # the same run, bit for bit
    force_kn = report.item("screw force, peak").value
    assert force_kn is not None
    assert force_kn == pytest.approx(true_force.max() / 1e3, rel=0.01)
    stress = report.item("ram stress, section model")
    assert stress.value == pytest.approx(paper_ram_section().stress(force_kn * 1e3).total_mpa)
    assert stress.limit == pytest.approx(235 / 1.5)
    assert "103.5 MPa" in stress.basis  # set beside the paper's figure, not scaled from it

    power_w = torque * speed
    energy_kj = sum(max(p, 0.0) for p in power_w) * 1e-3 / 1e3
    assert report.item("energy per cycle").value == pytest.approx(energy_kj)
    assert report.item("energy per cycle").value == pytest.approx(
        result.summary["energy_per_cycle_kj"])
    assert report.item("peak power, main").value == pytest.approx(max(abs(power_w)) / 1e3)
    assert report.item("RMS torque, main").value == pytest.approx(
        math.sqrt(sum(t * t for t in torque) / len(torque)))
    assert report.item("peak power, lift").passed is None  # stroke only: no lift
    assert report.passed

    in_memory = report_of_result(result)
    assert [i.value for i in in_memory.items] == [i.value for i in report.items]


def test_lift_items_and_a_failing_item_from_columns() -> None:
    n = 1000
    names = Trace(0, load_machine()).columns  # the machine cycle's: the lift's columns too
    columns: dict[str, Array] = {name: np.zeros(n) for name in names}
    columns["t_s"] = np.arange(n, dtype=float) * 1e-3
    columns["motor_torque_nm"] = np.full(n, 80.0)  # above the 75 N·m continuous rating
    columns["motor_speed_rad_s"] = np.full(n, 100.0)
    columns["lift_motor_torque_nm"] = np.full(n, 10.0)
    columns["lift_velocity_mm_s"] = np.full(n, 100.0)
    columns["cutting_force_n"] = np.full(n, 80e3)
    columns["ram_velocity_mm_s"] = np.full(n, 100.0)
    report = prototype_report({"cycles_completed": 1, "cycle_time_s": 1.0}, columns)
    lift_w = 10.0 * 0.1 * 2 * math.pi / 0.020
    assert report.item("peak power, lift").value == pytest.approx(lift_w / 1e3)
    assert report.item("RMS torque, lift").value == pytest.approx(10.0)
    assert report.item("energy per cycle").value == pytest.approx((8000 + lift_w) * 1.0 / 1e3)
    force_n = 936.6 * 9.81 + 80e3 + 58.0
    assert report.item("ram stress, section model").value == pytest.approx(
        paper_ram_section().stress(force_n).total_mpa)
    thin = prototype_report({"cycles_completed": 1, "cycle_time_s": 1.0}, columns,
                            section=paper_ram_section(wall_m=0.010))
    value, thin_value = (r.item("ram stress, section model").value for r in (report, thin))
    assert value is not None and thin_value is not None and thin_value > value
    assert report.item("RMS torque, main").passed is False
    assert not report.passed


def test_report_command_writes_files_and_exit_codes(tmp_path: Path) -> None:
    run_bench(BenchOptions(stroke_mm=200.0, out_dir=tmp_path))
    assert main(["report", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "prototype-report.json").read_text())
    assert data["passed"] is True and len(data["items"]) == 7
    assert (tmp_path / "prototype-report.md").read_text().startswith("# Virtual-prototype")
    assert main(["report", str(tmp_path), "--yield-mpa", "5"]) == 1  # below the ≈ 7 MPa
    assert main(["report", str(tmp_path), "--ram-wall-mm", "300"]) == 2  # wider than the box
    assert main(["report", str(tmp_path / "missing")]) == 2


def test_a_report_with_a_figure_missing_or_nan_does_not_pass_as_a_library_either() -> None:
    judged = Item("ram stress, section model", math.nan, "MPa", 117.5, None, "trace")
    fine = Item("RMS torque, main", 20.0, "N·m", 30.0, True, "trace")
    not_applicable = Item("peak power, lift", None, "kW", 4.0, None, f"trace; {NO_LIFT}")
    report = PrototypeReport("run", (fine, judged, not_applicable))
    assert report.verdict == "no evidence" and not report.passed
    assert report.no_evidence == ["ram stress, section model (nan)"]
    assert to_json(report)["passed"] is False
    assert "Overall: no evidence" in markdown(report)
    assert PrototypeReport("run", (fine, not_applicable)).passed
