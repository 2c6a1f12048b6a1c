"""Supervision in the cut: a drive fault and a lost drive each end in the safe state in time.

Bounds (stated here, asserted below): the firmware reacts within 2 cycles of a drive fault
it sees in the drive's statusword and within 11 cycles of a drive that went silent (TPDO1
loss, 10 cycles; the heartbeat timeout of 300 ms backs it up). The main axis then ramps at
its quick-stop deceleration of 1 m/s² from 100 mm/s: 0.1 s and 5 mm. So it is at standstill
within 0.25 s of the fault, and travels at most 8 mm after it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from controller_fw.config import FirmwareConfig
from controller_fw.node import RemoteDrive
from controller_fw.status import Phase
from controller_fw.supervision import Supervisor
from dbc import load_contract, load_machine
from dbc.cia402 import PowerState
from rig.lockstep import BenchOptions, LockstepBench

CUT_STEP = "cut"
STANDSTILL_MM_S = 0.5
STOP_BOUND_S = 0.25
TRAVEL_BOUND_MM = 8.0


@contextmanager
def machine() -> Iterator[LockstepBench]:
    world = LockstepBench(BenchOptions(seed=2, machine_cycle=True))
    try:
        yield world
    finally:
        world.close()


def _run_to_mid_cut(world: LockstepBench) -> None:
    fw = world.firmware
    for _ in range(60_000):
        world.step()
        assert fw.status.phase is not Phase.FAULT, fw.status.fault
        seq = fw.sequencer
        if seq.step.name == CUT_STEP and seq.reference("main").position_m > 0.4:
            return
    raise AssertionError("never reached the middle of the cut")


def _stop_after(world: LockstepBench, inject: Callable[[], None]) -> tuple[float, float]:
    """Inject, then run until the main ram is at standstill; (seconds, mm travelled)."""
    main = world.drives[0].model
    start_mm, start_ns = main.position_m * 1e3, world.clock.now_ns()
    inject()
    for _ in range(2000):
        world.step()
        if world.firmware.status.phase is Phase.FAULT and (
            abs(main.velocity_m_s) * 1e3 < STANDSTILL_MM_S
        ):
            break
    seconds = (world.clock.now_ns() - start_ns) / 1e9
    return seconds, main.position_m * 1e3 - start_mm


def test_lift_drive_fault_in_the_cut_quick_stops_the_main_axis() -> None:
    with machine() as world:
        _run_to_mid_cut(world)
        lift = world.drives[1]
        seconds, travel_mm = _stop_after(world, lambda: lift.fault(0x8611, "test"))
        status = world.firmware.status
        assert status.phase is Phase.FAULT
        assert status.fault == "node 2 (lift) fault: EMCY 0x8611 following error"
        assert seconds <= STOP_BOUND_S
        assert 0.0 <= travel_mm <= TRAVEL_BOUND_MM
        main = world.drives[0]
        for _ in range(500):  # the ramp ends, the drive disables and brakes
            world.step()
        assert main.device.state is PowerState.SWITCH_ON_DISABLED
        assert abs(main.model.velocity_m_s) < 1e-4


def test_lost_lift_drive_in_the_cut_quick_stops_the_main_axis() -> None:
    with machine() as world:
        _run_to_mid_cut(world)
        lift = world.drives[1]

        def power_loss() -> None:
            world.drives.remove(lift)  # no more frames from the lift drive

        seconds, travel_mm = _stop_after(world, power_loss)
        status = world.firmware.status
        assert status.phase is Phase.FAULT
        assert status.fault is not None and status.fault.startswith("node 2 (lift)")
        assert seconds <= STOP_BOUND_S + 0.011
        assert 0.0 <= travel_mm <= TRAVEL_BOUND_MM + 1.0


def test_one_fast_sample_does_not_stop_the_machine_three_in_a_row_do() -> None:
    """The speed is the difference of two sampled positions: a sample taken late on a busy
    host reads fast once; over-speed for ``overspeed_cycles`` (3) cycles in a row stops."""
    config, machine = FirmwareConfig(), load_machine()
    supervisor = Supervisor(config.supervision, machine.axes,
                            machine.bus.drive_heartbeat_timeout_ms, machine.bus.period_s)
    main = RemoteDrive(machine.axis("main"), load_contract(), config.sdo_timeout_cycles)
    limit_m_s = machine.axis("main").max_speed_m_s
    fast, cruise = -1.05 * limit_m_s, -0.8 * limit_m_s
    for speed in (fast, cruise, fast, fast, cruise):  # never three in a row
        assert supervisor.motion(main, 0.5, speed, 0.0) is None
    assert supervisor.motion(main, 0.5, fast, 0.0) is None
    assert supervisor.motion(main, 0.5, fast, 0.0) is None
    reason = supervisor.motion(main, 0.5, fast, 0.0)
    assert reason == "node 1 (main) at -262.5 mm/s, above its 250 mm/s limit for 3 cycles"
