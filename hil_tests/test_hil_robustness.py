"""Robustness: the machine's parameters drawn at random (seeded); the default controller stays
within spec on every draw, and the worst case is reported."""

from __future__ import annotations

import random
from collections.abc import Callable

import pytest

from hil_tests.measure import CycleMeter
from hil_tests.rig import Rig
from hil_tests.summary import HilSummary
from rig.lockstep import BenchOptions, PlantVariation

pytestmark = pytest.mark.physics
DRAWS = 8
SEED = 20261214


def _draws() -> list[tuple[PlantVariation, float]]:
    rng = random.Random(SEED)
    return [
        (PlantVariation(mass=rng.uniform(0.7, 1.3), friction=rng.uniform(0.5, 1.5),
                        stiffness=rng.uniform(0.6, 1.4), tooth_scatter=rng.uniform(0.0, 0.1)),
         rng.uniform(0.8, 1.3))
        for _ in range(DRAWS)
    ]


WORST: dict[str, float] = {}


@pytest.mark.parametrize(("draw", "material"), _draws(),
                         ids=[f"draw{i}" for i in range(DRAWS)])
def test_default_controller_in_spec_on_every_draw(
    draw: PlantVariation, material: float, open_rig: Callable[..., Rig], hil: HilSummary
) -> None:
    rig = open_rig(BenchOptions(machine_cycle=False, seed=SEED % 1000, plant=draw,
                                material_factor=material))
    meter = CycleMeter(rig.machine)
    rig.add_listener(meter)
    done = rig.run_until(lambda r: len(meter.plateau_speeds_mm_s(meter.return_step)) >= 1
                         and r.model.step == 8, timeout_s=30.0)
    assert done and rig.firmware.status.fault is None, rig.firmware.status.fault
    error = meter.peak(meter.cut_step, "error_peak_mm")
    assert meter.plateau_speeds_mm_s(meter.cut_step)[0] == pytest.approx(100.0, rel=0.01)
    assert meter.plateau_speeds_mm_s(meter.return_step)[0] == pytest.approx(200.0, rel=0.01)
    assert error <= 0.05
    if error > WORST.get("error", 0.0):
        WORST["error"] = error
        hil.figure(f"robustness worst so far (mass x{draw.mass:.2f}, friction "
                   f"x{draw.friction:.2f}, stiffness x{draw.stiffness:.2f}, Kw {material:.2f})",
                   error, "mm")
