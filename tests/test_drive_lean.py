"""The lean pieces of the drives' cyclic path against the reference they stand in for.

The fused TPDO readers must give the bytes the mapped objects' own readers give, at every
moment (at a SYNC and between them); what an SDO upload reads of the live objects after lean
cycles must be what it reads after the full path's cycles.
"""

from __future__ import annotations

import pytest

from drive_emulator.drive import DRIVE_PATH_ENV
from drive_emulator.fault_plan import Fault, FaultKind
from drive_emulator.faults import FaultInjector
from rig.lockstep import BenchOptions, LockstepBench

# live objects an SDO upload reads: statusword, actual values, demand, error, I²t, mode, DIO
SDO_OBJECTS = ((0x6041, 0), (0x6064, 0), (0x6063, 0), (0x6062, 0), (0x6077, 0), (0x606C, 0),
               (0x60F4, 0), (0x2100, 0), (0x6061, 0), (0x60FD, 0), (0x60FE, 1), (0x603F, 0),
               (0x1001, 0))
SDO_EVERY_CYCLES = 7


def test_fused_tpdo_readers_give_the_objects_readers_bytes() -> None:
    bench = LockstepBench(BenchOptions(seed=1, machine_cycle=True, trace=False))
    fused = 0
    try:
        while bench.cycles < bench.max_cycles:
            bench.step()
            for drive in bench.drives:
                pdos = drive.pdos
                for tx in (*pdos.tx_sync, *pdos.tx_on_change, *pdos.tx_event):
                    if tx.data is not tx.generic_data:
                        fused += 1
                        assert tx.data() == tx.generic_data(), (drive.node_id, tx.number)
            if bench.firmware.status.phase.name in ("DONE", "FAULT", "ESTOP"):
                break
    finally:
        bench.close()
    assert fused > 1000  # both drives' TPDO1 go through one


def _sdo_reads(monkeypatch: pytest.MonkeyPatch, path: str, options: BenchOptions,
               faults: tuple[Fault, ...] = ()) -> list[tuple[int, int, bytes]]:
    """Every ``SDO_EVERY_CYCLES`` cycles, what an SDO upload of each of ``SDO_OBJECTS`` reads
    of each drive."""
    monkeypatch.setenv(DRIVE_PATH_ENV, path)
    bench = LockstepBench(options)
    injector: FaultInjector | None = None
    reads: list[tuple[int, int, bytes]] = []
    try:
        while bench.cycles < bench.max_cycles:
            bench.step()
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
    return reads


def test_sdo_reads_after_lean_cycles_are_the_reference_ones(
        monkeypatch: pytest.MonkeyPatch) -> None:
    options = BenchOptions(seed=1, machine_cycle=True, trace=False)
    lean = _sdo_reads(monkeypatch, "lean", options)
    reference = _sdo_reads(monkeypatch, "reference", options)
    assert len(lean) == len(reference) > 1000
    for index, (a, b) in enumerate(zip(lean, reference, strict=True)):
        assert a == b, f"read {index}: lean {a} vs reference {b}"


@pytest.mark.parametrize("fault", [
    Fault(FaultKind.ENCODER_NOISE, duration_s=0.1, noise_inc=20.0),
    Fault(FaultKind.DROP, duration_s=0.05, cob_ids=(0x201,)),
], ids=lambda fault: fault.kind.value)
def test_sdo_reads_through_faults_are_the_reference_ones(
        monkeypatch: pytest.MonkeyPatch, fault: Fault) -> None:
    options = BenchOptions(seed=2, trace=False, duration_s=7.0)
    lean = _sdo_reads(monkeypatch, "lean", options, (fault,))
    reference = _sdo_reads(monkeypatch, "reference", options, (fault,))
    assert len(lean) == len(reference) > 500
    for index, (a, b) in enumerate(zip(lean, reference, strict=True)):
        assert a == b, f"read {index}: lean {a} vs reference {b}"
