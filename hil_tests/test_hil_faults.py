"""Every fault of DESIGN §7 in the middle of a cut: the reaction, within its bound.

Each case injects one fault with the ram ≈ 400 mm up its cut at 100 mm/s and asserts from the
bus: the EMCY it must produce, both axes in a safe state (switch on disabled, fault or quick
stop), the ram at standstill within the bound, and the distance it travelled after the fault.
The quick-stop ramp (1 m/s²) stops the ram from 100 mm/s in 0.1 s and 5 mm; each bound adds
the detection time the case has.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import pytest

from dbc import load_machine
from dbc.cia301 import FunctionCode, cob_id
from dbc.machine import SdoWrite
from drive_emulator.faults import Fault, FaultKind
from hil_tests.faults_harness import inject_and_watch, run_to_mid_cut
from hil_tests.rig import Rig
from hil_tests.summary import HilSummary
from rig.lockstep import BenchOptions

pytestmark = pytest.mark.injection
STROKE_LIMIT_MM = 1235.0 + 3.0
RPDO1_1 = cob_id(FunctionCode.RPDO1, 1)


@dataclass(frozen=True)
class Case:
    """One fault, the reaction it must produce, and its bounds."""

    name: str
    fault: Fault
    node: int
    emcy: tuple[int, int]  # (node, code) that must appear
    reaction: str
    bound_s: float
    bound_mm: float


CASES = (
    Case("SYNC loss", Fault(FaultKind.SYNC_LOSS, node_id=1), 1, (1, 0x8700),
         "main: EMCY 0x8700, quick stop, brake; lift quick-stopped", 0.30, 12.0),
    Case("RPDO timeout", Fault(FaultKind.DROP, node_id=1, cob_ids=(RPDO1_1,)), 1, (1, 0x8250),
         "main: EMCY 0x8250, quick stop, brake", 0.30, 12.0),
    Case("master heartbeat loss", Fault(FaultKind.HEARTBEAT_LOSS, node_id=1), 1, (1, 0x8130),
         "main: EMCY 0x8130 after 300 ms, quick stop", 0.55, 40.0),
    Case("drive heartbeat loss (lift off)", Fault(FaultKind.BUS_OFF, node_id=2), 2, (0, 0),
         "controller: lift lost, main quick-stopped", 0.30, 12.0),
    Case("I²t overload", Fault(FaultKind.OVERHEAT, node_id=1, i2t_load=1.3), 1, (1, 0x2310),
         "main: EMCY 0x2310, quick stop, brake", 0.30, 12.0),
    Case("tool jam", Fault(FaultKind.TOOL_JAM, node_id=1, extra_force_n=400e3), 1, (0, 0),
         "torque limit, ram stops, machine stops", 1.0, 5.0),
    Case("encoder glitch", Fault(FaultKind.ENCODER_GLITCH, node_id=1, glitch_inc=2_000_000),
         1, (1, 0x7305), "main: EMCY 0x7305 encoder fault, quick stop", 0.30, 12.0),
    Case("bus-off (main)", Fault(FaultKind.BUS_OFF, node_id=1, duration_s=0.05), 1,
         (1, 0x8140), "main: stops; EMCY 0x8140 on recovery; controller stops", 0.40, 15.0),
)


@pytest.mark.physics
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_fault_in_the_cut(case: Case, open_rig: Callable[..., Rig], hil: HilSummary) -> None:
    rig = open_rig(BenchOptions(machine_cycle=True, seed=6))
    run_to_mid_cut(rig)
    screw_peak_n = [0.0]
    main_model = rig.drives[0].model

    def inject() -> None:
        rig.inject(case.fault, case.node)

    outcome = inject_and_watch(rig, inject, timeout_s=4.0)
    screw_peak_n[0] = abs(main_model.screw_force_n)
    measured = (f"{outcome.seconds_to_standstill:.3f} s, {outcome.travel_mm:.1f} mm, "
                f"EMCY {[hex(c) for n in outcome.emcy.values() for c in n]}")
    ok = (outcome.stopped and outcome.seconds_to_standstill <= case.bound_s
          and outcome.travel_mm <= case.bound_mm)
    hil.fault(case.name, case.reaction, f"≤ {case.bound_s:g} s, ≤ {case.bound_mm:g} mm",
              measured, ok)
    assert outcome.stopped, f"not in a safe state at standstill: {outcome.states}"
    node, code = case.emcy
    if code:
        assert code in outcome.emcy[node], f"EMCY 0x{code:04X} not seen: {outcome.emcy}"
    assert outcome.seconds_to_standstill <= case.bound_s
    assert outcome.travel_mm <= case.bound_mm
    assert outcome.peak_position_mm < STROKE_LIMIT_MM
    assert rig.firmware.status.fault is not None


@pytest.mark.physics
def test_tool_jam_is_held_at_the_torque_limit(open_rig: Callable[..., Rig],
                                              hil: HilSummary) -> None:
    """A rigid jam: the motor torque never exceeds 0x6072, the ram stops where it jammed.

    The screw force peak is reported, not bounded: a rigid jam at 100 mm/s stops the ram in
    microseconds while the motor's inertia (≈ 46 t reflected to the ram) keeps compressing the
    screw; no torque limit can prevent that spike, only a compliant tool or a slower cut can.
    """
    rig = open_rig(BenchOptions(machine_cycle=True, seed=6))
    run_to_mid_cut(rig)
    drive = rig.drives[0]
    model = drive.model
    limit_nm = drive.store.get(0x6072, 0) * drive.store.get(0x6076, 0) / 1e6
    jam_mm = model.position_m * 1e3
    rig.inject(Fault(FaultKind.TOOL_JAM, node_id=1, extra_force_n=400e3), 1)
    peak_n = peak_torque_nm = 0.0

    def watch(r: Rig) -> bool:
        nonlocal peak_n, peak_torque_nm
        peak_n = max(peak_n, abs(model.screw_force_n))
        peak_torque_nm = max(peak_torque_nm, abs(model.motor_torque_nm))
        return r.firmware.status.fault is not None and abs(model.velocity_m_s) < 1e-4

    assert rig.run_until(watch, timeout_s=3.0)
    hil.figure("screw force peak in a rigid tool jam", peak_n / 1e3, "kN")
    assert peak_torque_nm <= limit_nm * 1.001
    assert model.position_m * 1e3 - jam_mm < 2.0


def _limited(writes: tuple[SdoWrite, ...]) -> BenchOptions:
    """The main drive with further SDO writes at configuration (the machine description's)."""
    machine = load_machine()
    machine = machine.replace_axis("main", writes=(*machine.axis("main").writes, *writes))
    return BenchOptions(machine_cycle=True, seed=6, machine=machine)


@pytest.mark.physics
def test_software_limit_allows_no_motion_past_it(open_rig: Callable[..., Rig],
                                                 hil: HilSummary) -> None:
    limit_mm = 600.0
    rig = open_rig(_limited((SdoWrite(0x607D, 2, round(limit_mm / 5e-6), 4),)))
    model = rig.drives[0].model
    peak_mm = 0.0

    def watch(r: Rig) -> bool:
        nonlocal peak_mm
        peak_mm = max(peak_mm, model.position_m * 1e3)
        return r.firmware.status.fault is not None and abs(model.velocity_m_s) < 1e-4

    assert rig.run_until(watch, timeout_s=30.0)
    overrun = peak_mm - limit_mm
    hil.fault("software limit 0x607D", "no motion past it; machine stops", "≤ 1 mm past",
              f"{overrun:.3f} mm past", overrun <= 1.0)
    assert overrun <= 1.0


@pytest.mark.physics
def test_over_speed_faults_the_drive(open_rig: Callable[..., Rig], hil: HilSummary) -> None:
    """0x6080 set to 1000 rpm: the cut needs 1200 rpm, so the drive faults with 0x8400."""
    rig = open_rig(_limited((SdoWrite(0x6080, 0, 1000, 4),)))
    assert rig.run_until(lambda r: r.firmware.status.fault is not None, timeout_s=30.0)
    codes = [e.code for e in rig.drive(1).emcy_history]
    hil.fault("over-speed", "main: EMCY 0x8400, quick stop", "EMCY within 1 cycle",
              f"EMCY {[hex(c) for c in codes[:3]]}", 0x8400 in codes)
    assert 0x8400 in codes
