"""A degraded bus: frames lost, delayed and duplicated — the cycle still completes in spec."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from drive_emulator.faults import Fault, FaultKind
from hil_tests.measure import CycleMeter
from hil_tests.rig import Rig
from hil_tests.summary import HilSummary
from rig.lockstep import BenchOptions

pytestmark = pytest.mark.injection
CLAMP_STEP = 2

DEGRADATIONS = {
    "1 % random frame loss": Fault(FaultKind.DROP, rate=0.01, direction="both"),
    "0.5 ms delays": Fault(FaultKind.DELAY, delay_ms=0.5, direction="tx"),
    "1 % duplicated frames": Fault(FaultKind.DUPLICATE, rate=0.01, direction="both"),
}


@pytest.mark.parametrize("name", list(DEGRADATIONS))
def test_cycle_completes_in_spec_on_a_degraded_bus(
    name: str, open_rig: Callable[..., Rig], hil: HilSummary
) -> None:
    rig = open_rig(BenchOptions(machine_cycle=True, seed=8))
    meter = CycleMeter(rig.machine)
    rig.add_listener(meter)
    # Degrade once the machine runs (bring-up's SDO has its own retries to prove elsewhere).
    assert rig.run_until(lambda r: r.model.step == CLAMP_STEP, timeout_s=10.0)
    for node in (1, 2):
        rig.inject(DEGRADATIONS[name], node)
    done = rig.run_until(lambda r: meter.step_counts().get(9, 0) >= 1, timeout_s=40.0)
    assert done, "the machine cycle did not complete"
    assert rig.firmware.status.fault is None
    cut = meter.plateau_speeds_mm_s(meter.cut_step)
    ret = meter.plateau_speeds_mm_s(meter.return_step)
    assert cut[0] == pytest.approx(100.0, rel=0.01)
    assert ret[0] == pytest.approx(200.0, rel=0.01)
    assert meter.peak(meter.cut_step, "error_peak_mm") <= 0.05
    # The counters say what happened.
    injected = rig.injected()
    assert injected > 0
    missed = sum(d.feedback.missed_cycles for d in rig.firmware.drives)
    bus = rig.snapshot().bus
    hil.figure(f"{name}: frames affected", injected)
    hil.figure(f"{name}: cycles without a TPDO seen by the firmware", missed)
    hil.figure(f"{name}: tracking error peak", meter.peak(meter.cut_step, "error_peak_mm"), "mm")
    if "loss" in name:
        assert missed > 0 and bus.missing > 0
    if "duplicated" in name:
        assert sum(row.duplicates for row in bus.rows) > 0
