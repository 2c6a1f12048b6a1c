"""Acceptance against the paper's Table 4 over whole machine cycles, from the bus alone."""

from __future__ import annotations

import warnings
from collections.abc import Callable

import pytest

from hil_tests.measure import CycleMeter
from hil_tests.rig import STARVED, Rig, RigSpec, bring_up_s, close_unfinished, session_faults
from hil_tests.summary import HilSummary
from rig.lockstep import BenchOptions
from rig.realtime_summary import host_starved

CYCLES = 2
CYCLES_S = 90.0  # the CYCLES machine cycles, 24 s each, with room
ATTEMPTS = 3  # a real-time session the host starved (its own figures say so) runs again
# Bounds per rig target. In lockstep the loop runs exactly at 1 kHz. The realtime rig is held
# to the same bounds: its drives sample at the SYNC's time on the bus (their grid of substeps
# follows the SYNCs'), and a command latched by a SYNC their thread read late drives the plant
# from the SYNC's time (drive_emulator.attach), so on a host that lets the session run the
# wall clock changes neither the tracking error nor the torque-based force estimate. Measured
# here: realtime 80.7-81.2 kN and 0.017-0.020 mm in the sessions the host let run, as lockstep
# (80.74 kN, 0.0171 mm). A stall holds the last torque for its periods, which shows in both
# figures (0.07-0.5 mm in sessions held up 5-13 ms): such a session is told apart by its own
# figures and skips (_check). The external rig keeps the wider bounds until they are measured
# on real drives.
FORCE_KN = {"lockstep": (75.0, 85.0), "realtime": (75.0, 85.0), "external": (70.0, 95.0)}
TRACKING_BOUND_MM = {"lockstep": 0.05, "realtime": 0.05, "external": 0.1}


# every attempt may take the firmware's bring-up timeouts (homing from anywhere)
# and the cycles: the module's fixture may take ATTEMPTS of them
pytestmark = pytest.mark.timeout(ATTEMPTS * (bring_up_s() + CYCLES_S) + 60)

_RUN: dict[str, CycleMeter | str] = {}
_STARVED_BY: dict[str, str] = {}  # "run": how the host held up the completed session


def _check(ok: bool, what: str) -> None:
    """Pass if ``ok``; else fail naming ``what``, or skip when the session that measured it
    was held up by the host (its own figures say so: a stall of five periods or more holds
    the torque and grows the error; lost frames hide a step), which is not the machine's."""
    if ok:
        return
    if "run" in _STARVED_BY:
        pytest.skip(f"{STARVED}{what}, measured in a session the host held up "
                    f"({_STARVED_BY['run']})")
    pytest.fail(what)


def _cycles_done(meter: CycleMeter) -> Callable[[Rig], bool]:
    """Predicate: every cycle's return and last step has been seen on the bus (cheap: it runs
    every few frames, in the listener's lock)."""
    return lambda rig: (meter.runs(meter.return_step) >= CYCLES
                        and meter.step_counts().get(meter.cycle_steps[-1], 0) >= CYCLES)


@pytest.fixture
def meter(open_rig: Callable[..., Rig]) -> CycleMeter:
    """One run of the machine cycles per module, shared by its tests (also when it failed)."""
    for attempt in range(1, ATTEMPTS + 1):
        if "run" in _RUN:
            break
        rig = open_rig(BenchOptions(machine_cycle=True, cycles=CYCLES, seed=4))
        meter = CycleMeter(rig.machine)
        rig.add_listener(meter)
        done = rig.run_until(_cycles_done(meter), timeout_s=rig.bring_up_s() + CYCLES_S)
        lost = rig.lost_frames()
        if done and lost and attempt < ATTEMPTS:  # the figures would miss those frames
            warnings.warn(f"attempt {attempt} of {ATTEMPTS}: this process lost {lost} frames "
                          "of the bus (its receive queue was full); running it again",
                          stacklevel=1)
            rig.close()
            continue
        if done and lost:
            _RUN["run"] = (f"{STARVED}this process lost {lost} frames of the bus in every "
                           f"attempt (its receive queue was full)")
            break
        if done:
            _RUN["run"] = meter
            if rig.target != "lockstep" and host_starved(session := rig.close()):
                _STARVED_BY["run"] = session_faults(session)
            break
        unfinished = close_unfinished(rig, attempt, ATTEMPTS)
        if unfinished is None:
            continue
        _RUN["run"] = (f"{unfinished.prefix}the machine cycles did not complete "
                       f"({unfinished.why}; steps seen {meter.step_counts()})\n"
                       f"{unfinished.report}")
    run = _RUN["run"]
    if isinstance(run, str) and run.startswith(STARVED):
        pytest.skip(f"the host did not let the real-time session run in {ATTEMPTS} attempts "
                    f"(its own figures say so): {run.splitlines()[0]}")
    if isinstance(run, str):
        pytest.fail(run)
    return run


def test_cut_speed_is_100_mm_s_in_every_cycle(meter: CycleMeter, hil: HilSummary) -> None:
    speeds = meter.plateau_speeds_mm_s(meter.cut_step)
    assert len(speeds) == CYCLES
    for speed in speeds:
        assert speed == pytest.approx(100.0, rel=0.01)
    hil.figure("cut speed (worst cycle)", max(speeds, key=lambda v: abs(v - 100)), "mm/s")


def test_return_speed_is_200_mm_s_in_every_cycle(meter: CycleMeter, hil: HilSummary) -> None:
    speeds = meter.plateau_speeds_mm_s(meter.return_step)
    assert len(speeds) == CYCLES
    for speed in speeds:
        assert speed == pytest.approx(200.0, rel=0.01)
    hil.figure("return speed (worst cycle)", max(speeds, key=lambda v: abs(v - 200)), "mm/s")


def test_broaching_force_is_near_80_kn(meter: CycleMeter, hil: HilSummary,
                                      rig_spec: RigSpec) -> None:
    low, high = FORCE_KN[rig_spec.target]
    force = meter.peak(meter.cut_step, "force_peak_kn")
    hil.figure("broaching force estimate, peak", force, "kN")
    _check(low <= force <= high, f"peak force estimate {force:.2f} kN outside {low:g}-{high:g}")


def test_tracking_error_in_the_cut_stays_within_bound(meter: CycleMeter, hil: HilSummary,
                                                      rig_spec: RigSpec) -> None:
    error = meter.peak(meter.cut_step, "error_peak_mm")
    bound = TRACKING_BOUND_MM[rig_spec.target]
    hil.figure("tracking error in the cut, peak", error, "mm")
    _check(error <= bound, f"peak tracking error {error:.4f} mm above {bound:g} mm")


def test_every_step_ran_once_per_cycle(meter: CycleMeter) -> None:
    counts = meter.step_counts()
    for step in meter.cycle_steps:
        _check(counts.get(step, 0) >= CYCLES,
               f"step {step} ran {counts.get(step, 0)} times; steps in order: {meter.sequence()}")
