"""The firmware's lean machine cycle against its general path: the same bus, frame for frame.

In the steady state of the machine cycle :meth:`Firmware._run_lean` does what
:meth:`Firmware._run` does in one step; ``BROACH_FIRMWARE_PATH=reference`` makes every cycle
take the general path. Both must put the same frames on the bus at the same times, through
faults that send the firmware back to the general path for a cycle, for good, or to a stop.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest
from bus_frames import Frame, FrameLog, assert_same_frames

from controller_fw.config import FirmwareConfig, SupervisionConfig
from controller_fw.firmware import FIRMWARE_PATH_ENV, Firmware, lean_path_enabled
from controller_fw.status import Phase
from drive_emulator.fault_plan import Fault, FaultKind
from drive_emulator.faults import FaultInjector
from rig.lockstep import BenchOptions, LockstepBench

CUT_START_S = 6.0  # mid-cut: seed 1's machine cycle cuts from about 3.6 s to 16 s
FAULT_RUN_S = CUT_START_S + 1.0


def _run(monkeypatch: pytest.MonkeyPatch, path: str, options: BenchOptions,
         faults: tuple[Fault, ...] = (), node_index: int = 0,
         at_cut: Callable[[Firmware, float], None] | None = None,
         ) -> tuple[list[Frame], int, int, tuple[Phase, str | None]]:
    """The frames of one bench run with ``path``; the cycles and lean cycles from
    ``CUT_START_S`` on (from the start without faults or commands); the last phase and the
    reason of a stop.

    ``faults`` go to the drive ``node_index`` from ``CUT_START_S`` on; ``at_cut`` is called
    every cycle from then on with the firmware and the seconds since.
    """
    monkeypatch.setenv(FIRMWARE_PATH_ENV, path)
    bench = LockstepBench(options)
    injector: FaultInjector | None = None
    fw = bench.firmware
    try:
        assert fw.lean is (path == "lean")
        log = FrameLog()
        start = (0, 0)
        if faults or at_cut is not None:
            while bench.clock.now_ns() < CUT_START_S * 1e9:
                bench.step([log])
            assert fw.status.phase is Phase.RUN
            start = (fw.status.cycle, fw.lean_cycles)
            if faults:
                injector = FaultInjector(bench.drives[node_index], faults, seed=5)
        if at_cut is None:
            bench.run([log])
        else:
            end_ns = options.duration_s * 1e9 if options.duration_s is not None else 0.0
            while bench.clock.now_ns() < end_ns:
                at_cut(fw, bench.clock.now_ns() / 1e9 - CUT_START_S)
                bench.step([log])
        return (log.frames, fw.status.cycle - start[0], fw.lean_cycles - start[1],
                (fw.status.phase, fw.status.fault))
    finally:
        if injector is not None:
            injector.detach()
        bench.close()


def test_machine_cycle_is_the_same_frame_for_frame(monkeypatch: pytest.MonkeyPatch) -> None:
    options = BenchOptions(seed=1, machine_cycle=True, trace=False)
    lean, cycles, lean_cycles, phase = _run(monkeypatch, "lean", options)
    reference, _, reference_lean, reference_phase = _run(monkeypatch, "reference", options)
    assert_same_frames(lean, reference)
    assert phase == reference_phase == (Phase.DONE, None)
    assert lean_cycles > 0.9 * cycles  # nearly every cycle but bring-up's took the lean path
    assert reference_lean == 0


PATIENT = FirmwareConfig(supervision=SupervisionConfig(following_error_cycles=10_000))
"""A following error stops the machine only after 10 s: the other checks find the fault."""
TOUCHY = FirmwareConfig(supervision=SupervisionConfig(following_error_cycles=10_000,
                                                      overspeed_cycles=1))
"""As :data:`PATIENT`, and one cycle above the speed limit stops the machine."""


@pytest.mark.parametrize("controller", ["pid", "cascade", "asmpid-paper"])
def test_every_control_law_is_the_same_on_the_lean_path(
        monkeypatch: pytest.MonkeyPatch, controller: str) -> None:
    options = BenchOptions(seed=1, machine_cycle=True, trace=False, duration_s=5.0,
                           controller=controller)
    lean, cycles, lean_cycles, phase = _run(monkeypatch, "lean", options)
    reference, _, _, reference_phase = _run(monkeypatch, "reference", options)
    assert_same_frames(lean, reference)
    assert phase == reference_phase
    if phase[0] is Phase.RUN:
        assert lean_cycles > 0.8 * cycles
    else:  # the paper's plain law: a following error stops the machine early
        assert phase[0] is Phase.FAULT and lean_cycles > 0


@pytest.mark.parametrize(("fault", "node_index", "config", "rejoins", "stops"), [
    # two cyclic TPDOs lost: the last command held, the cut goes on
    (Fault(FaultKind.DROP, duration_s=0.0015, cob_ids=(0x181,), direction="tx"), 0,
     FirmwareConfig(), True, False),
    # the lift's cyclic TPDO lost for 10 cycles: the general path's check stops the machine
    (Fault(FaultKind.DROP, duration_s=0.01, cob_ids=(0x182,), direction="tx"), 1,
     FirmwareConfig(), False, True),
    # TPDOs one byte short: counted and named, the general path from then on, a stop
    (Fault(FaultKind.CORRUPT, duration_s=0.01, cob_ids=(0x182,), direction="tx",
           corruption="truncate"), 1, FirmwareConfig(), False, True),
    # the lift's heartbeat lost: the general path's check stops the machine
    (Fault(FaultKind.DROP, duration_s=0.5, cob_ids=(0x702,), direction="tx"), 1,
     FirmwareConfig(), False, True),
    # I²t above the warning: new statuswords in operation enabled, a following error
    (Fault(FaultKind.OVERHEAT, i2t_load=0.95), 0, FirmwareConfig(), False, True),
    # a jammed tool: the following error, found on the lean path
    (Fault(FaultKind.TOOL_JAM, extra_force_n=400_000.0), 0, FirmwareConfig(), False, True),
    # a jammed tool: the torque command saturated, found on the lean path
    (Fault(FaultKind.TOOL_JAM, extra_force_n=400_000.0), 0, PATIENT, False, True),
    # encoder noise: the speed limit, found on the lean path
    (Fault(FaultKind.ENCODER_NOISE, duration_s=0.1, noise_inc=20_000.0), 0, TOUCHY, False,
     True),
], ids=["tpdo-lost", "lift-tpdo-lost", "tpdo-short", "heartbeat-lost", "overheat",
        "jam-following-error", "jam-saturated", "noise-overspeed"])
def test_faults_mid_cut_leave_the_lean_path_identically(
        monkeypatch: pytest.MonkeyPatch, fault: Fault, node_index: int, config: FirmwareConfig,
        rejoins: bool, stops: bool) -> None:
    options = BenchOptions(seed=1, machine_cycle=True, trace=False, duration_s=FAULT_RUN_S,
                           firmware=config)
    lean, cycles, lean_cycles, phase = _run(monkeypatch, "lean", options, (fault,), node_index)
    reference, _, reference_lean, reference_phase = _run(
        monkeypatch, "reference", options, (fault,), node_index)
    assert_same_frames(lean, reference)
    assert phase == reference_phase
    assert (phase[0] in (Phase.FAULT, Phase.ESTOP)) is stops
    assert lean_cycles < cycles  # the fault took cycles off the lean path
    if rejoins:
        assert lean_cycles > 0.9 * cycles
    assert reference_lean == 0


def _feed_hold_then_stop(fw: Firmware, since_s: float) -> None:
    if 0.0 <= since_s < 0.001:
        fw.pause()
    elif 0.3 <= since_s < 0.301:
        fw.resume()
    elif 0.7 <= since_s < 0.701:
        fw.emergency_stop()


def test_feed_hold_and_emergency_stop_are_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    options = BenchOptions(seed=1, machine_cycle=True, trace=False, duration_s=FAULT_RUN_S)
    lean, cycles, lean_cycles, phase = _run(monkeypatch, "lean", options,
                                            at_cut=_feed_hold_then_stop)
    reference, _, _, reference_phase = _run(monkeypatch, "reference", options,
                                            at_cut=_feed_hold_then_stop)
    assert_same_frames(lean, reference)
    assert phase == reference_phase == (Phase.ESTOP, "emergency stop commanded")
    assert 0.6 * cycles < lean_cycles < cycles  # the ramps on the lean path, the stop not


def test_a_wrong_firmware_path_is_refused_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(FIRMWARE_PATH_ENV, "fast")
    with pytest.raises(ValueError, match=f"{FIRMWARE_PATH_ENV} must be 'lean' or 'reference'"):
        lean_path_enabled()
    monkeypatch.delenv(FIRMWARE_PATH_ENV)
    assert lean_path_enabled()
