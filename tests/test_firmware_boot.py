"""Bring-up over the bus: the master configures drives in factory state from the machine
description alone, and every refusal names the node, the object and why, and moves nothing."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import pytest

from controller_fw.config import FirmwareConfig
from controller_fw.errors import ConfigError
from controller_fw.status import Phase
from dbc import MachineDescription, contract_for, load_machine
from dbc.cia301 import COB_ID_INVALID, FunctionCode, NmtCommand, NmtState, cob_id
from dbc.cia402 import PowerState, state_from_statusword
from dbc.eds import PRODUCTS, render_dcf
from dbc.machine import SdoWrite
from dbc.machine_file import MACHINE_PATH, with_rpdo_deadline
from dbc.machine_file import load_machine as load_file
from drive_emulator.faults import Fault, FaultInjector, FaultKind
from drive_emulator.machine import drive_configs, workpiece
from rig.lockstep import BenchOptions, LockstepBench

MACHINE = load_machine()
CONTRACT = contract_for(MACHINE)
RPDO1 = CONTRACT.pdo("RPDO1", 1)
TPDO1 = CONTRACT.pdo("TPDO1", 1)


@contextmanager
def bench(machine: MachineDescription = MACHINE, with_drive: bool = True,
          **options: object) -> Iterator[LockstepBench]:
    world = LockstepBench(BenchOptions(machine=machine, machine_cycle=True, **options),  # type: ignore[arg-type]
                          with_drive)
    world.keep_frames = True
    try:
        yield world
    finally:
        world.close()


def _run_until(world: LockstepBench, phase: Phase, max_cycles: int) -> None:
    for _ in range(max_cycles):
        world.step()
        if world.firmware.status.phase in (phase, Phase.FAULT):
            return


def _nothing_moved(world: LockstepBench) -> None:
    commands = [RPDO1.decode(m.data) for m in world.frames
                if m.arbitration_id == RPDO1.frame_id and len(m.data) == RPDO1.length]
    assert all(c.controlword & 0x0F != 0x0F and c.target_torque == 0 for c in commands)
    for drive in world.drives:
        assert drive.device.state is PowerState.SWITCH_ON_DISABLED
        assert abs(drive.model.velocity_m_s) < 1e-6


def _fault(world: LockstepBench) -> str:
    assert world.firmware.status.phase is Phase.FAULT, world.firmware.status.messages
    assert world.firmware.status.fault is not None
    return world.firmware.status.fault


def test_drives_boot_in_factory_state() -> None:
    with bench(with_drive=True) as world:
        for drive in world.drives:
            store = drive.store
            assert store.get(0x1006) == 0  # no SYNC watchdog until a master configures one
            assert store.get(0x1A00, 0) == 1 and store.get(0x1A00, 1) == 0x6041_0010
            assert store.get(0x1800, 2) == 255  # event-driven
            assert store.get(0x1600, 0) == 1 and store.get(0x1600, 1) == 0x6040_0010
            assert store.get(0x1801, 1) & 0x8000_0000  # TPDO2 disabled


def test_the_cycle_runs_because_the_master_configured_every_pdo() -> None:
    with bench() as world:
        _run_until(world, Phase.RUN, 3000)
        assert world.firmware.status.phase is Phase.RUN, world.firmware.status.messages
        for axis, drive in zip(MACHINE.axes, world.drives, strict=True):
            assert drive.store.get(0x1006) == MACHINE.bus.sync_period_us
            for pdo in axis.tpdos:
                assert [drive.store.get(0x1A00 + pdo.number - 1, sub)
                        for sub in range(1, len(pdo.mapped) + 1)] == [o.entry for o in pdo.mapped]
                assert drive.store.get(0x1800 + pdo.number - 1, 2) == pdo.transmission_type
            used = {pdo.number for pdo in axis.rpdos}
            for number in range(1, 5):
                valid = not drive.store.get(0x1400 + number - 1, 1) & 0x8000_0000
                assert valid == (number in used), (axis.name, number)
        requests = [m for m in world.frames if m.arbitration_id == cob_id(FunctionCode.SDO_RX, 1)]
        mapping_writes = [m for m in requests if m.data[0] & 0xE0 == 0x20
                          and int.from_bytes(m.data[1:3], "little") == 0x1A00]
        assert len(mapping_writes) == 2 + 3  # count 0, three entries, count 3


def test_without_the_master_s_pdo_writes_bring_up_stops_with_a_named_error() -> None:
    with bench(write_pdos=False) as world:
        _run_until(world, Phase.RUN, 500)
        assert _fault(world) == (
            "node 1 (main): RPDO1 transmission type 0x1400:02 reads back 0x000000FF, "
            "expected 0x00000001")
        _nothing_moved(world)


def test_a_vendor_like_factory_mapping_is_overwritten_and_the_cycle_passes() -> None:
    vendor = ((0x1A00, 0, 2), (0x1A00, 1, 0x6041_0010), (0x1A00, 2, 0x2100_0008),
              (0x1800, 2, 255), (0x1800, 5, 50), (0x1600, 0, 2), (0x1600, 2, 0x6060_0008),
              (0x1401, 1, COB_ID_INVALID | cob_id(FunctionCode.RPDO2, 1)))
    drives = tuple(replace(config, power_on_values=vendor)
                   for config in drive_configs(MACHINE, workpiece(1)))
    with bench(drives=drives) as world:
        assert world.drives[0].store.get(0x1A00, 2) == 0x2100_0008
        _run_until(world, Phase.RUN, 3000)
        assert world.firmware.status.phase is Phase.RUN, world.firmware.status.messages
        assert world.drives[0].store.get(0x1A00, 2) == 0x6064_0020
        for _ in range(500):
            world.step()
        assert world.firmware.status.fault is None


def test_a_mapping_the_drive_refuses_stops_bring_up_naming_node_object_and_abort() -> None:
    main = MACHINE.axis("main")
    tpdo3 = replace(main.tpdos[2], objects=("error_code", "0x1018:02/32u"))
    machine = MACHINE.replace_axis("main", tpdos=(*main.tpdos[:2], tpdo3))
    with bench(machine) as world:
        _run_until(world, Phase.RUN, 500)
        assert _fault(world) == (
            "node 1 (main): TPDO3 mapping 0x1A02:02 (obj_1018_02): SDO write 0x1A02:02 = "
            "0x10180220 aborted with 0x06040041 (object cannot be mapped to the PDO)")
        _nothing_moved(world)


def test_a_cyclic_pdo_shorter_than_its_mapping_is_a_named_fault() -> None:
    with bench() as world:
        _run_until(world, Phase.RUN, 3000)
        injector = FaultInjector(world.drives[0], seed=1)
        injector.inject(Fault(kind=FaultKind.CORRUPT, corruption="truncate", direction="tx",
                              cob_ids=(TPDO1.frame_id,), rate=1.0))
        _run_until(world, Phase.FAULT, 100)
        fault = _fault(world)
        assert fault.startswith("node 1 (main): TPDO1 (0x181) with ")
        assert fault.endswith(" data bytes, its mapping has 8 (3 in a row)")
        assert any("its mapping has 8" in m for m in world.firmware.status.messages[:-1])


def test_enable_sequence_on_the_bus_is_shutdown_switch_on_enable() -> None:
    with bench() as world:
        _run_until(world, Phase.RUN, 3000)  # homing takes about 0.7 s
        assert world.firmware.status.phase is Phase.RUN
        commands = [RPDO1.decode(m.data).controlword for m in world.frames
                    if m.arbitration_id == RPDO1.frame_id and len(m.data) == RPDO1.length]
        states = [state_from_statusword(TPDO1.decode(m.data).statusword) for m in world.frames
                  if m.arbitration_id == TPDO1.frame_id and len(m.data) == TPDO1.length]
    distinct_commands = [c for i, c in enumerate(commands) if i == 0 or commands[i - 1] != c]
    # Disable voltage (0) until the first TPDO after NMT start, then the enable sequence.
    assert distinct_commands[:4] == [0x00, 0x06, 0x07, 0x0F]
    distinct_states = [s for i, s in enumerate(states) if i == 0 or states[i - 1] != s]
    assert distinct_states == [PowerState.SWITCH_ON_DISABLED, PowerState.READY_TO_SWITCH_ON,
                               PowerState.SWITCHED_ON, PowerState.OPERATION_ENABLED]


def test_boot_resets_each_node_and_waits_for_the_boot_up() -> None:
    with bench() as world:
        _run_until(world, Phase.CONFIGURE, 50)
        ids = [(m.arbitration_id, bytes(m.data)) for m in world.frames]
    for node in (1, 2):
        reset = ids.index((int(FunctionCode.NMT), bytes([NmtCommand.RESET_NODE, node])))
        assert (cob_id(FunctionCode.HEARTBEAT, node), bytes([NmtState.INITIALISING])) in ids[reset:]


def test_missing_node_is_named_and_nothing_moves() -> None:
    with bench(with_drive=False, firmware=FirmwareConfig(boot_timeout_cycles=300)) as world:
        _run_until(world, Phase.CONFIGURE, 400)
        assert _fault(world) == "node 1 (main) sent no boot-up message within 0.3 s"
        _nothing_moved(world)


def test_wrong_identity_is_refused_before_anything_is_written() -> None:
    main = MACHINE.axis("main")
    machine = MACHINE.replace_axis("main", identity=replace(main.identity, product_code=0x1234))
    with bench(machine, drives=drive_configs(MACHINE, workpiece(1))) as world:
        _run_until(world, Phase.RUN, 300)
        assert _fault(world) == (
            "node 1 (main): product code 0x1018:2 is 0x00140001, expected 0x00001234")
        downloads = [m for m in world.frames if m.arbitration_id == cob_id(
            FunctionCode.SDO_RX, 1) and m.data[0] & 0xE0 == 0x20]
        assert downloads == []
        _nothing_moved(world)


def test_a_factor_group_other_than_the_description_s_is_refused() -> None:
    main = MACHINE.axis("main")
    machine = MACHINE.replace_axis("main", scaling=replace(main.scaling, gear_motor_revs=4))
    with bench(machine, drives=drive_configs(MACHINE, workpiece(1))) as world:
        _run_until(world, Phase.RUN, 300)
        assert _fault(world) == ("node 1 (main): factor group gear_motor_revs 0x6091:1 is "
                                 "0x00000005, expected 0x00000004")


@pytest.mark.parametrize(
    ("write", "code"),
    [
        (SdoWrite(0x6041, 0, 0, 2), "0x06010002 (attempt to write a read-only object)"),
        (SdoWrite(0x6123, 0, 0, 2), "0x06020000 (object does not exist in the object dictionary)"),
        (SdoWrite(0x6060, 0, 10, 4), "0x06070012 (data type does not match, length of service "
                                     "parameter too high)"),
    ],
)
def test_sdo_abort_during_configuration_is_refused_with_the_code(write: SdoWrite,
                                                                  code: str) -> None:
    main = MACHINE.axis("main")
    with bench(MACHINE.replace_axis("main", writes=(*main.writes, write))) as world:
        _run_until(world, Phase.RUN, 300)
        fault = _fault(world)
        assert fault.startswith(f"node 1 (main): 0x{write.index:04X}:00 (axis writes): SDO "
                                f"write 0x{write.index:04X}:00")
        assert fault.endswith(f"aborted with {code}")
        _nothing_moved(world)


def test_the_rpdo_deadline_variant_reaches_every_drive_and_nothing_else() -> None:
    machine = with_rpdo_deadline(MACHINE, 20)
    with bench(machine) as world:
        _run_until(world, Phase.RUN, 3000)
        assert world.firmware.status.phase is Phase.RUN
        main, lift = world.drives
        assert (main.store.get(0x1400, 5), lift.store.get(0x1401, 5)) == (20, 20)
        assert main.store.get(0x1403, 5) == 0  # the outputs' RPDO stays unmonitored


def test_a_drive_specific_dcf_is_written_first(tmp_path: Path) -> None:
    dcf = tmp_path / "main.dcf"
    dcf.write_text(render_dcf(PRODUCTS[0].path.read_text(encoding="utf-8"), 1,
                              {(0x6065, 0): 150_000, (0x6080, 0): 2800}), encoding="utf-8")
    description = tmp_path / "machine.toml"
    text = MACHINE_PATH.read_text(encoding="utf-8").replace(
        'name = "main"\nnode_id = 1\n', 'name = "main"\nnode_id = 1\ndcf = "main.dcf"\n')
    description.write_text(text, encoding="utf-8")
    with bench(load_file(description)) as world:
        _run_until(world, Phase.RUN, 3000)
        assert world.firmware.status.phase is Phase.RUN, world.firmware.status.messages
        main = world.drives[0]
        assert (main.store.get(0x6065), main.store.get(0x6080)) == (150_000, 2800)
        downloads = [int.from_bytes(m.data[1:3], "little") for m in world.frames
                     if m.arbitration_id == cob_id(FunctionCode.SDO_RX, 1)
                     and m.data[0] & 0xE0 == 0x20]
    assert downloads[:3] == [0x6065, 0x6080, 0x1006]  # the DCF's, then the standard ones


def test_a_dcf_the_master_cannot_read_is_refused_before_anything_is_sent(tmp_path: Path) -> None:
    machine = MACHINE.replace_axis("main", dcf=str(tmp_path / "missing.dcf"))
    with pytest.raises(ConfigError, match=rf"^main.dcf: cannot read {tmp_path}/missing.dcf"):
        LockstepBench(BenchOptions(machine=machine, machine_cycle=True))


def test_a_homing_that_does_not_finish_names_the_drives_still_homing() -> None:
    config = replace(FirmwareConfig(), homing_timeout_cycles=200)  # homing takes about 0.7 s
    with bench(firmware=config) as world:
        _run_until(world, Phase.RUN, 3000)
        fault = _fault(world)
    assert fault.startswith("homing did not finish within 0.2 s: node 1 (main) (statusword 0x")
    assert " mm)" in fault
