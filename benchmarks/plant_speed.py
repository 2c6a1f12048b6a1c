"""Cost of the plant per 1 ms period for one axis: jitted (warm) and with NUMBA_DISABLE_JIT.

Usage: ``python benchmarks/plant_speed.py [--periods N]``. The jitted figure is what the
lockstep bench pays per axis and cycle; the pure-Python figure is the debugging cost.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

from drive_emulator.plant import AxisModel, CuttingLoad, main_axis_params
from drive_emulator.plant import kernel as kn
from drive_emulator.plant.axis import pack_params

PERIOD_S = 1e-3
BLOCK_PERIODS = 500  # 0.5 s of cutting at ≈ 100 mm/s, then the ram is put back


def _cutting_model(substep_s: float) -> AxisModel:
    """Returns the main axis moving up at 100 mm/s just inside the cut."""
    model = AxisModel(main_axis_params(), CuttingLoad(seed=1), substep_s, position_m=0.2)
    _rewind(model)
    return model


def _rewind(model: AxisModel) -> None:
    """Puts the ram back at 0.2 m moving up at cutting speed."""
    r = model.params.screw_ratio_m_rad
    stretch = (model.params.weight_n + 75e3) / model.params.stiffness_at_n_m(0.2)
    model.set_state(
        motor_angle_rad=(0.2 + stretch) / r,
        motor_speed_rad_s=0.1 / r,
        position_m=0.2,
        velocity_m_s=0.1,
        motor_torque_nm=84.0,
    )


def _us_per_period(model: AxisModel, periods: int, raw_kernel: bool = False) -> float:
    """Returns the mean wall time of one 1 ms advance in µs (state reset between blocks)."""
    substeps = round(PERIOD_S / model.substep_s)
    cutting = model.cutting
    assert cutting is not None
    packed = pack_params(model.params, model.substep_s, cutting)
    teeth = cutting.tooth_forces_n
    spent_s = 0.0
    done = 0
    while done < periods:
        _rewind(model)
        state = model.state
        block = min(BLOCK_PERIODS, periods - done)
        start = time.perf_counter()
        if raw_kernel:
            for _ in range(block):
                kn.advance_kernel(state, packed, teeth, 84.0, substeps, False, 0.0)
        else:
            for _ in range(block):
                model.advance(84.0, PERIOD_S)
        spent_s += time.perf_counter() - start
        done += block
    return spent_s / periods * 1e6


def _child(periods: int) -> None:
    """Prints the µs per period of this interpreter (run with NUMBA_DISABLE_JIT=1)."""
    print(f"{_us_per_period(_cutting_model(1e-4), periods):.3f}")


def main() -> None:
    """Runs the benchmark and prints the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=50_000, help="jitted periods to time")
    parser.add_argument("--python-periods", type=int, default=300, help="no-JIT periods")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    options = parser.parse_args()
    if options.child:
        _child(options.python_periods)
        return

    model = _cutting_model(1e-4)
    _us_per_period(model, 2 * BLOCK_PERIODS)  # compile (or load the cache) and warm up
    wrapped = min(_us_per_period(model, options.periods) for _ in range(3))
    raw = min(_us_per_period(model, options.periods, raw_kernel=True) for _ in range(3))
    fine = _cutting_model(2e-5)
    _us_per_period(fine, BLOCK_PERIODS)
    fine_us = min(_us_per_period(fine, options.periods // 5) for _ in range(3))

    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    child = subprocess.run(
        [sys.executable, __file__, "--child", "--python-periods", str(options.python_periods)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    python_us = float(child.stdout.strip())

    print("plant cost per 1 ms period, one axis (main, cutting, best of 3)")
    print(f"  jit, AxisModel.advance, 10 substeps of 100 µs : {wrapped:8.2f} µs")
    print(f"  jit, kernel call alone, 10 substeps           : {raw:8.2f} µs")
    print(f"  jit, AxisModel.advance, 50 substeps of 20 µs  : {fine_us:8.2f} µs")
    print(f"  NUMBA_DISABLE_JIT=1, 10 substeps              : {python_us:8.1f} µs")
    print(f"  two axes at 1 kHz: {2 * wrapped / 1e3 * 100:.2f} % of real time spent in the plant")


if __name__ == "__main__":
    main()
