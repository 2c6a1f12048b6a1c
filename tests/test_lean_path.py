"""The drives' lean cyclic path against their full path: the same machine, frame for frame.

A drive in operational answers a SYNC with :meth:`ServoDrive._on_sync_lean`, which takes the
protections' and the motion functions' lean forms while nothing but the cyclic command is
going on; ``BROACH_DRIVE_PATH=reference`` makes every SYNC take the full path. Both must put
the same frames on the bus at the same times, through faults that leave the lean path in the
middle of the cut and come back to it.
"""

from __future__ import annotations

import pytest
from bus_frames import Frame, FrameLog, assert_same_frames

from drive_emulator.drive import DRIVE_PATH_ENV, lean_path_enabled
from drive_emulator.fault_plan import Fault, FaultKind
from drive_emulator.faults import FaultInjector
from rig.lockstep import BenchOptions, LockstepBench

CUT_START_S = 6.0  # mid-cut: seed 2's stroke cuts from 3.2 s to 9.1 s


def _run(monkeypatch: pytest.MonkeyPatch, path: str, options: BenchOptions,
         faults: tuple[Fault, ...] = ()) -> tuple[list[Frame], list[tuple[int, int]]]:
    """The frames of one bench run with ``path``, and each drive's SYNCs and lean SYNCs
    (counted from ``CUT_START_S`` on when there are faults, which start then)."""
    monkeypatch.setenv(DRIVE_PATH_ENV, path)
    bench = LockstepBench(options)
    injector: FaultInjector | None = None
    try:
        for drive in bench.drives:
            assert drive.lean is (path == "lean")
        log = FrameLog()
        start = [(0, 0)] * len(bench.drives)
        if faults:
            while bench.clock.now_ns() < CUT_START_S * 1e9:
                bench.step([log])
            start = [(drive.sync_count, drive.lean_syncs) for drive in bench.drives]
            injector = FaultInjector(bench.drives[0], faults, seed=5)
        bench.run([log])
        return log.frames, [(drive.sync_count - syncs, drive.lean_syncs - lean)
                            for drive, (syncs, lean) in zip(bench.drives, start, strict=True)]
    finally:
        if injector is not None:
            injector.detach()
        bench.close()


def test_machine_cycle_is_the_same_frame_for_frame(monkeypatch: pytest.MonkeyPatch) -> None:
    options = BenchOptions(seed=1, machine_cycle=True, trace=False)
    lean, counts = _run(monkeypatch, "lean", options)
    reference, reference_counts = _run(monkeypatch, "reference", options)
    assert_same_frames(lean, reference)
    assert len(counts) == 2
    for syncs, lean_syncs in counts:
        assert lean_syncs > 0.9 * syncs  # the lean path answered nearly every SYNC
    assert all(lean_syncs == 0 for _, lean_syncs in reference_counts)


@pytest.mark.parametrize(("fault", "rejoins"), [
    # an encoder error: the full path while it lasts (20 SYNCs), the cut goes on
    (Fault(FaultKind.ENCODER_GLITCH, duration_s=0.02, glitch_inc=40_000), True),
    # I²t above the warning: the protections' full form, the warning bit, the machine stops
    (Fault(FaultKind.OVERHEAT, i2t_load=0.95), False),
    # RPDOs lost: the deadline monitor (0x1400:5), its EMCY and the fault reaction
    (Fault(FaultKind.DROP, duration_s=0.05, cob_ids=(0x201,)), False),
    # encoder noise for 0.1 s: the full path while it lasts, the cut goes on
    (Fault(FaultKind.ENCODER_NOISE, duration_s=0.1, noise_inc=20.0), True),
], ids=lambda value: value.kind.value if isinstance(value, Fault) else None)
def test_faults_mid_cut_leave_the_lean_path_identically(
        monkeypatch: pytest.MonkeyPatch, fault: Fault, rejoins: bool) -> None:
    options = BenchOptions(seed=2, trace=False, duration_s=CUT_START_S + 1.5)
    lean, counts = _run(monkeypatch, "lean", options, (fault,))
    reference, _ = _run(monkeypatch, "reference", options, (fault,))
    assert_same_frames(lean, reference)
    (syncs, lean_syncs), = counts  # from the fault's start on
    assert lean_syncs < syncs  # the fault took SYNCs off the lean path
    if rejoins:
        assert lean_syncs > 0.9 * syncs


def test_a_wrong_drive_path_is_refused_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(DRIVE_PATH_ENV, "fast")
    with pytest.raises(ValueError, match=f"{DRIVE_PATH_ENV} must be 'lean' or 'reference'"):
        lean_path_enabled()
    monkeypatch.delenv(DRIVE_PATH_ENV)
    assert lean_path_enabled()
