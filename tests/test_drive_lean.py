"""The lean pieces of the drives' cyclic path against the reference they stand in for.

The fused TPDO readers must give the bytes the mapped objects' own readers give, at every
moment (at a SYNC and between them); what an SDO upload reads of the live objects after lean
cycles must be what it reads after the full path's cycles, and the frames the same, through
faults that take the drives off the lean path and back.
"""

from __future__ import annotations

import pytest
from bus_frames import Frame, FrameLog, assert_same_frames

from drive_emulator.drive import DRIVE_PATH_ENV
from drive_emulator.fault_plan import Fault, FaultKind
from drive_emulator.faults import FaultInjector
from rig.lockstep import BenchOptions, LockstepBench

# live objects an SDO upload reads: statusword, actual values, demand, error, I²t, mode, DIO
SDO_OBJECTS = ((0x6041, 0), (0x6064, 0), (0x6063, 0), (0x6062, 0), (0x6077, 0), (0x606C, 0),
               (0x60F4, 0), (0x2100, 0), (0x6061, 0), (0x60FD, 0), (0x60FE, 1), (0x603F, 0),
               (0x1001, 0))
SDO_EVERY_CYCLES = 7


def _check_fused_readers(bench: LockstepBench) -> int:
    """Each drive's fused TPDO readers give what their objects' readers give; how many.
    (Not while an encoder error is injected: a position read between cycles draws from it.)"""
    fused = 0
    for drive in bench.drives:
        if drive.encoder_error_inc is not None:
            continue
        pdos = drive.pdos
        for tx in (*pdos.tx_sync, *pdos.tx_on_change, *pdos.tx_event):
            if tx.data is not tx.generic_data:
                fused += 1
                assert tx.data() == tx.generic_data(), (drive.node_id, tx.number)
    return fused


def test_fused_tpdo_readers_give_the_objects_readers_bytes() -> None:
    bench = LockstepBench(BenchOptions(seed=1, machine_cycle=True, trace=False))
    fused = 0
    try:
        while bench.cycles < bench.max_cycles:
            bench.step()
            fused += _check_fused_readers(bench)
            if bench.firmware.status.phase.name in ("DONE", "FAULT", "ESTOP"):
                break
    finally:
        bench.close()
    assert fused > 1000  # both drives' TPDO1 go through one


Run = tuple[list[tuple[int, int, bytes]], list[Frame]]


def _run(monkeypatch: pytest.MonkeyPatch, path: str, options: BenchOptions,
         faults: tuple[Fault, ...] = ()) -> Run:
    """Every ``SDO_EVERY_CYCLES`` cycles, what an SDO upload of each of ``SDO_OBJECTS`` reads
    of each drive; and every frame of the run (faults armed 6 s in, mid-cut)."""
    monkeypatch.setenv(DRIVE_PATH_ENV, path)
    bench = LockstepBench(options)
    injector: FaultInjector | None = None
    reads: list[tuple[int, int, bytes]] = []
    log = FrameLog()
    try:
        while bench.cycles < bench.max_cycles:
            bench.step([log])
            _check_fused_readers(bench)
            if faults and injector is None and bench.clock.now_ns() >= 6_000_000_000:
                injector = FaultInjector(bench.drives[0], faults, seed=5)
            if bench.cycles % SDO_EVERY_CYCLES:
                continue
            for drive in bench.drives:
                for index, sub in SDO_OBJECTS:
                    if (index, sub) in drive.store.variables:
                        reads.append((drive.node_id, index, drive.store.read_bytes(index, sub)))
            if bench.firmware.status.phase.name in ("DONE", "FAULT", "ESTOP"):
                break
    finally:
        if injector is not None:
            injector.detach()
        bench.close()
    return reads, log.frames


def _assert_same(lean: Run, reference: Run, at_least: int) -> None:
    (lean_reads, lean_frames), (reference_reads, reference_frames) = lean, reference
    assert len(lean_reads) == len(reference_reads) > at_least
    for index, (a, b) in enumerate(zip(lean_reads, reference_reads, strict=True)):
        assert a == b, f"read {index}: lean {a} vs reference {b}"
    assert_same_frames(lean_frames, reference_frames)


def test_sdo_reads_after_lean_cycles_are_the_reference_ones(
        monkeypatch: pytest.MonkeyPatch) -> None:
    options = BenchOptions(seed=1, machine_cycle=True, trace=False)
    _assert_same(_run(monkeypatch, "lean", options), _run(monkeypatch, "reference", options),
                 1000)


@pytest.mark.parametrize("fault", [
    Fault(FaultKind.ENCODER_NOISE, duration_s=0.1, noise_inc=20.0),
    Fault(FaultKind.DROP, duration_s=0.05, cob_ids=(0x201,)),
    # SYNCs lost: the SYNC watchdog (0x1006) expires, its EMCY, the fault reaction
    Fault(FaultKind.SYNC_LOSS, duration_s=0.05),
    # the statusword's warning bit from the CAN controller, in the fused TPDO reader
    Fault(FaultKind.ERROR_PASSIVE, duration_s=0.2),
    # short RPDOs: the PDO length error and its EMCY, the latch without them
    Fault(FaultKind.CORRUPT, duration_s=0.004, cob_ids=(0x201,), corruption="truncate"),
    Fault(FaultKind.DUPLICATE, duration_s=0.1, cob_ids=(0x201,)),
    Fault(FaultKind.TOOL_JAM, duration_s=0.3, extra_force_n=2e5),
], ids=lambda fault: fault.kind.value)
def test_sdo_reads_and_frames_through_faults_are_the_reference_ones(
        monkeypatch: pytest.MonkeyPatch, fault: Fault) -> None:
    options = BenchOptions(seed=2, trace=False, duration_s=7.0)
    _assert_same(_run(monkeypatch, "lean", options, (fault,)),
                 _run(monkeypatch, "reference", options, (fault,)), 500)
