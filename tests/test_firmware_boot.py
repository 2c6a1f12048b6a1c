"""Bring-up over the bus: the CiA 402 enable sequence, and refusals that move nothing."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace

import pytest

from controller_fw.config import (
    FirmwareConfig,
    SdoWrite,
    default_main_axis,
    default_main_writes,
    with_rpdo_deadline,
)
from controller_fw.errors import ConfigError
from controller_fw.status import Phase
from dbc import load_contract
from dbc.cia402 import PowerState, state_from_statusword
from tools.bench import BenchOptions, LockstepBench

CONTRACT = load_contract()
RPDO1 = CONTRACT.pdo("RPDO1", 1)
TPDO1 = CONTRACT.pdo("TPDO1", 1)


@contextmanager
def bench(config: FirmwareConfig | None = None, with_drive: bool = True
          ) -> Iterator[LockstepBench]:
    world = LockstepBench(BenchOptions(firmware=config or FirmwareConfig()), with_drive)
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


def test_enable_sequence_on_the_bus_is_shutdown_switch_on_enable() -> None:
    with bench() as world:
        _run_until(world, Phase.RUN, 3000)  # homing takes about 0.7 s
        assert world.firmware.status.phase is Phase.RUN
        commands = [RPDO1.decode(m.data)[0] for m in world.frames if m.arbitration_id == 0x201]
        states = [state_from_statusword(int(TPDO1.decode(m.data)[0]))
                  for m in world.frames if m.arbitration_id == 0x181]
    distinct_commands = [c for i, c in enumerate(commands) if i == 0 or commands[i - 1] != c]
    # Disable voltage (0) until the first TPDO1 after NMT start, then the enable sequence.
    assert distinct_commands[:4] == [0x00, 0x06, 0x07, 0x0F]
    distinct_states = [s for i, s in enumerate(states) if i == 0 or states[i - 1] != s]
    assert distinct_states == [PowerState.SWITCH_ON_DISABLED, PowerState.READY_TO_SWITCH_ON,
                               PowerState.SWITCHED_ON, PowerState.OPERATION_ENABLED]


def test_boot_resets_communication_and_waits_for_the_boot_up() -> None:
    with bench() as world:
        _run_until(world, Phase.CONFIGURE, 50)
        ids = [(m.arbitration_id, bytes(m.data)) for m in world.frames]
    reset = ids.index((0x000, bytes([0x82, 0x01])))
    assert (0x701, b"\x00") in ids[reset:]


def _nothing_moved(world: LockstepBench) -> None:
    commands = [RPDO1.decode(m.data) for m in world.frames if m.arbitration_id == 0x201]
    assert all(int(cw) & 0x0F != 0x0F and torque == 0 for cw, torque in commands)
    if world.drive is not None:
        assert world.drive.device.state is PowerState.SWITCH_ON_DISABLED
        assert abs(world.drive.model.velocity_m_s) < 1e-6


def test_missing_node_is_named_and_nothing_moves() -> None:
    config = FirmwareConfig(boot_timeout_cycles=300)
    with bench(config, with_drive=False) as world:
        _run_until(world, Phase.CONFIGURE, 400)
        assert world.firmware.status.phase is Phase.FAULT
        assert world.firmware.status.fault == (
            "node 1 (main) sent no boot-up message within 0.3 s"
        )
        _nothing_moved(world)


def test_wrong_identity_is_refused_and_nothing_moves() -> None:
    main = replace(default_main_axis(), product_code=0x1234)
    with bench(FirmwareConfig(main=main)) as world:
        _run_until(world, Phase.RUN, 300)
        assert world.firmware.status.phase is Phase.FAULT
        assert world.firmware.status.fault == (
            "node 1 (main): product code 0x1018:2 is 0x00140001, expected 0x00001234"
        )
        _nothing_moved(world)


@pytest.mark.parametrize(
    ("write", "code"),
    [
        (SdoWrite(0x6041, 0, 0, 2), "0x06010002"),  # statusword is read-only
        (SdoWrite(0x6123, 0, 0, 2), "0x06020000"),  # no such object
        (SdoWrite(0x6060, 0, 10, 4), "0x06070012"),  # 4 bytes into an INTEGER8
    ],
)
def test_sdo_abort_during_configuration_is_refused_with_the_code(
    write: SdoWrite, code: str
) -> None:
    main = replace(default_main_axis(), writes=(*default_main_writes(), write))
    config = FirmwareConfig(main=main)
    with bench(config) as world:
        _run_until(world, Phase.RUN, 300)
        status = world.firmware.status
        assert status.phase is Phase.FAULT
        assert status.fault is not None
        assert status.fault.startswith(f"node 1 (main): SDO write 0x{write.index:04X}:00")
        assert status.fault.endswith(f"aborted with {code}")
        _nothing_moved(world)


def test_config_with_a_bad_value_names_it() -> None:
    with pytest.raises(Exception, match="boot_timeout_cycles"):
        replace(FirmwareConfig(), boot_timeout_cycles=0)


def test_the_rpdo_deadline_option_reaches_every_drive_and_nothing_else() -> None:
    default = FirmwareConfig()
    config = with_rpdo_deadline(default, 20)
    changed = [(axis.name, write.index, write.subindex, write.value)
               for axis, before in zip(config.axes, default.axes, strict=True)
               for write, old in zip(axis.writes, before.writes, strict=True) if write != old]
    assert changed == [("main", 0x1400, 5, 20), ("lift", 0x1401, 5, 20)]
    world = LockstepBench(BenchOptions(firmware=config, machine_cycle=True))
    try:
        _run_until(world, Phase.RUN, 3000)
        assert world.firmware.status.phase is Phase.RUN
        assert [drive.store.get(0x1400 + i, 5) for i, drive in enumerate(world.drives)] == [
            20, 20]
    finally:
        world.close()
    with pytest.raises(ConfigError, match=r"RPDO deadline must be 1\.\.65535 ms, got 0"):
        with_rpdo_deadline(default, 0)
