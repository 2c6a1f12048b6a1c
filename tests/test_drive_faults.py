"""Every injectable fault, with the drive's reaction as the bus sees it."""

from __future__ import annotations

import statistics
import struct
from collections.abc import Iterator
from dataclasses import replace

import can
import pytest
from drive_rig import DriveRig

from dbc.cia301 import FunctionCode, NmtCommand, NmtState, cob_id
from dbc.cia402 import (
    CMD_ENABLE_OPERATION,
    CMD_FAULT_RESET,
    SW_INTERNAL_LIMIT,
    SW_WARNING,
    PowerState,
    state_from_statusword,
)
from drive_emulator.config import main_drive_config
from drive_emulator.faults import Fault, FaultInjector, FaultKind
from drive_emulator.plant import CuttingLoad

CSP = 8
TPDO1_1 = cob_id(FunctionCode.TPDO1, 1)
RPDO1_1 = cob_id(FunctionCode.RPDO1, 1)
SDO_TX_1 = cob_id(FunctionCode.SDO_TX, 1)
SDO_RX_1 = cob_id(FunctionCode.SDO_RX, 1)
HEARTBEAT_1 = cob_id(FunctionCode.HEARTBEAT, 1)


@pytest.fixture
def rig(channel: str) -> Iterator[DriveRig]:
    """The main drive configured like the firmware does, with the rig's heartbeat."""
    world = DriveRig(channel, replace(main_drive_config(), start_position_m=0.3),
                     master_heartbeat_ms=100)
    world.configure()
    yield world
    world.close()


def _holding(rig: DriveRig) -> int:
    """Operational, CSP, enabled, holding its position with RPDO2; the target."""
    rig.enable(CSP, cycles=0)
    target = rig.drive.position_increments()
    rig.step(150, rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, target))
    return target


def _state(rig: DriveRig) -> PowerState:
    return state_from_statusword(rig.statusword())


def test_dropped_rpdos_at_a_seeded_rate_are_counted_and_deterministic(channel: str) -> None:
    counts = []
    for run in range(2):
        world = DriveRig(f"{channel}-{run}")
        injector = FaultInjector(world.drive, [Fault(FaultKind.DROP, cob_ids=(RPDO1_1,),
                                                     rate=0.3)], seed=11)
        world.nmt(NmtCommand.START)
        world.step(200, rpdo=world.rpdo1(0x06))
        counts.append(injector.counts["rx drop"])
        assert world.state() is PowerState.READY_TO_SWITCH_ON
        world.close()
    assert counts[0] == counts[1] and 40 < counts[0] < 80


def test_dropped_tpdos_never_reach_the_bus(rig: DriveRig) -> None:
    FaultInjector(rig.drive, [Fault(FaultKind.DROP, direction="tx", cob_ids=(TPDO1_1,),
                                    duration_s=0.0505)])
    rig.nmt(NmtCommand.START)
    assert rig.of(TPDO1_1, rig.step(50)) == []
    assert len(rig.of(TPDO1_1, rig.step(10))) == 10


def test_delayed_tpdos_arrive_late(rig: DriveRig) -> None:
    FaultInjector(rig.drive, [Fault(FaultKind.DELAY, direction="tx", cob_ids=(TPDO1_1,),
                                    delay_ms=3.0)])
    rig.nmt(NmtCommand.START)
    frames = rig.step(10)
    stamps = [round(m.timestamp * 1e3) for m in frames if m.arbitration_id == TPDO1_1]
    assert stamps == list(range(4, 11))  # the TPDO of SYNC k arrives at k + 3 ms


def test_delayed_requests_are_answered_late(rig: DriveRig) -> None:
    FaultInjector(rig.drive, [Fault(FaultKind.DELAY, cob_ids=(SDO_RX_1,), delay_ms=2.0)])
    rig.send(SDO_RX_1, bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0]))
    assert rig.service() == []
    rig.step(1, sync=False)
    assert rig.of(SDO_TX_1, rig.step(1, sync=False)) == [bytes.fromhex("4300100092010200")]


def test_duplicated_sdo_request_is_answered_twice(rig: DriveRig) -> None:
    FaultInjector(rig.drive, [Fault(FaultKind.DUPLICATE, cob_ids=(SDO_RX_1,))])
    rig.send(SDO_RX_1, bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0]))
    assert rig.of(SDO_TX_1, rig.service()) == [bytes.fromhex("4300100092010200")] * 2


def test_corrupted_rpdo_is_refused_with_emcy_8210(rig: DriveRig) -> None:
    FaultInjector(rig.drive, [Fault(FaultKind.CORRUPT, cob_ids=(RPDO1_1,),
                                    corruption="truncate")])
    rig.nmt(NmtCommand.START)
    frames = rig.step(5, rpdo=rig.rpdo1(0x06))
    assert rig.emcy(frames) == [(0x8210, 0x11)]
    assert rig.state() is PowerState.SWITCH_ON_DISABLED


def test_corrupted_sdo_request_gets_an_abort(rig: DriveRig) -> None:
    FaultInjector(rig.drive, [Fault(FaultKind.CORRUPT, cob_ids=(SDO_RX_1,),
                                    corruption="truncate")], seed=3)
    rig.send(SDO_RX_1, bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0]))
    answer = rig.of(SDO_TX_1, rig.service())[0]
    assert answer[0] == 0x80 and struct.unpack_from("<I", answer, 4)[0] == 0x06070010


def test_sync_loss_faults_stops_and_brakes(rig: DriveRig) -> None:
    target = _holding(rig)
    FaultInjector(rig.drive, [Fault(FaultKind.SYNC_LOSS, start_s=0.0, duration_s=0.5)])
    frames = rig.step(200, rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, target))
    assert rig.emcy(frames) == [(0x8700, 0x11)]
    assert rig.state() is PowerState.FAULT
    assert rig.braked() and rig.read(0x60FE, 1) & 1
    assert rig.read(0x603F) == 0x8700


def test_sync_loss_leaves_frames_that_are_not_syncs_alone(rig: DriveRig) -> None:
    """The fault takes the drive's SYNCs away; a remote or 29-bit frame at ID 0x080 is not a
    SYNC (the drive ignores it), so the injector does not count it as a SYNC it dropped."""
    injector = FaultInjector(rig.drive, [Fault(FaultKind.SYNC_LOSS, duration_s=10.0)])
    rig.send(0x080, b"", is_remote_frame=True)
    rig.send(0x080, b"", is_extended_id=True)
    rig.service()
    assert injector.counts["rx sync_loss"] == 0
    rig.send(0x080)
    rig.service()
    assert injector.counts["rx sync_loss"] == 1


def test_heartbeat_loss_faults_and_reset_succeeds_once_it_is_back(rig: DriveRig) -> None:
    target = _holding(rig)
    FaultInjector(rig.drive, [Fault(FaultKind.HEARTBEAT_LOSS, duration_s=0.6)])
    frames = rig.step(400, rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, target))
    assert rig.emcy(frames) == [(0x8130, 0x11)]
    assert _state(rig) is PowerState.FAULT
    rig.step(2, rpdo=rig.rpdo2(CMD_FAULT_RESET, target))
    assert _state(rig) is PowerState.FAULT  # still no heartbeat
    rig.step(300, rpdo=rig.rpdo2(0, target))
    frames = rig.step(2, rpdo=rig.rpdo2(CMD_FAULT_RESET, target))
    assert _state(rig) is PowerState.SWITCH_ON_DISABLED
    assert rig.emcy(frames) == [(0x0000, 0x00)]


def test_encoder_noise_shows_in_the_position_without_a_fault(rig: DriveRig) -> None:
    target = _holding(rig)
    FaultInjector(rig.drive, [Fault(FaultKind.ENCODER_NOISE, noise_inc=200.0)], seed=5)
    frames = rig.step(500, rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, target))
    positions = [struct.unpack_from("<i", d, 2)[0] for d in rig.of(TPDO1_1, frames)]
    assert 120 < statistics.pstdev(positions) < 300
    assert rig.emcy(frames) == []
    assert abs(rig.drive.model.position_m - 0.3) < 1e-5


def test_encoder_glitch_is_an_encoder_fault(rig: DriveRig) -> None:
    target = _holding(rig)
    FaultInjector(rig.drive, [Fault(FaultKind.ENCODER_GLITCH, glitch_inc=5_000_000,
                                    duration_s=0.002)])
    frames = rig.step(100, rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, target))
    assert rig.emcy(frames)[0] == (0x7305, 0x81)
    assert rig.state() is PowerState.FAULT


def test_overheat_warns_then_faults_and_reset_waits_for_cooling(rig: DriveRig) -> None:
    target = _holding(rig)
    injector = FaultInjector(rig.drive, [Fault(FaultKind.OVERHEAT, i2t_load=0.95)])
    rig.step(5, rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, target))
    assert rig.statusword() & SW_WARNING and _state(rig) is PowerState.OPERATION_ENABLED
    injector.inject(Fault(FaultKind.OVERHEAT, start_s=0.005, i2t_load=1.05))
    frames = rig.step(100, rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, target))
    assert rig.emcy(frames) == [(0x2310, 0x03)]
    assert _state(rig) is PowerState.FAULT
    rig.step(2, rpdo=rig.rpdo2(CMD_FAULT_RESET, target))
    assert _state(rig) is PowerState.FAULT  # still hot
    injector.inject(Fault(FaultKind.OVERHEAT, start_s=0.110, i2t_load=0.5))
    rig.step(5, rpdo=rig.rpdo2(0, target))
    rig.step(2, rpdo=rig.rpdo2(CMD_FAULT_RESET, target))
    assert _state(rig) is PowerState.SWITCH_ON_DISABLED
    assert not rig.statusword() & SW_WARNING


def test_tool_jam_holds_the_torque_limit_then_motor_blocked_stops_it(channel: str) -> None:
    config = replace(main_drive_config(cutting=CuttingLoad(seed=1)), start_position_m=0.1)
    rig = DriveRig(channel, config, master_heartbeat_ms=100)
    try:
        rig.configure()
        injector = FaultInjector(rig.drive, [Fault(FaultKind.TOOL_JAM, at_position_mm=180.0,
                                                   extra_force_n=300_000.0)])
        rig.enable(9)
        jammed_at = None
        for _ in range(3000):
            frames = rig.step(rpdo=rig.rpdo3(CMD_ENABLE_OPERATION, 20_000_000))  # 100 mm/s
            if jammed_at is None and injector.active:
                jammed_at = rig.cycles
            if jammed_at is not None and rig.cycles == jammed_at + 100:
                assert rig.statusword() & SW_INTERNAL_LIMIT  # at the torque limit
            if rig.emcy(frames):
                break
        assert jammed_at is not None
        assert rig.emcy(frames) == [(0x7121, 0x03)]
        assert 500 <= rig.cycles - jammed_at <= 600
        rig.step(300)
        assert rig.state() is PowerState.FAULT and rig.braked()
        assert 0.180 < rig.drive.model.position_m < 0.185  # stopped at the jam
        assert rig.drive.model.peak_cutting_force_n < 320_000.0
    finally:
        rig.close()


def test_error_passive_warns_with_emcy_8120_and_clears(rig: DriveRig) -> None:
    rig.nmt(NmtCommand.START)
    FaultInjector(rig.drive, [Fault(FaultKind.ERROR_PASSIVE, start_s=0.002, duration_s=0.05)])
    frames = rig.step(10)
    assert rig.emcy(frames) == [(0x8120, 0x11)]
    assert rig.statusword() & SW_WARNING
    frames = rig.step(50)
    assert rig.emcy(frames) == [(0x0000, 0x00)]
    assert not rig.statusword() & SW_WARNING
    assert rig.state() is PowerState.SWITCH_ON_DISABLED


def test_bus_off_silences_the_drive_and_recovers_with_emcy_8140(rig: DriveRig) -> None:
    target = _holding(rig)
    FaultInjector(rig.drive, [Fault(FaultKind.BUS_OFF, start_s=0.0, duration_s=0.3)])
    frames = rig.step(290, rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, target))
    assert frames == []
    assert rig.state() is PowerState.FAULT and rig.braked()
    frames = rig.step(20, rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, target))
    assert rig.emcy(frames) == [(0x8140, 0x11)]
    assert _state(rig) is PowerState.FAULT
    assert rig.read(0x603F) == 0x8140


def test_bus_off_stops_the_node_when_0x1029_asks(rig: DriveRig) -> None:
    rig.write_ok(0x1029, 1, 2, 1)  # communication error: enter stopped
    target = _holding(rig)
    FaultInjector(rig.drive, [Fault(FaultKind.BUS_OFF, start_s=0.0, duration_s=0.3)])
    rig.step(310, rpdo=rig.rpdo2(CMD_ENABLE_OPERATION, target))
    assert rig.drive.nmt_state is NmtState.STOPPED
    assert rig.of(HEARTBEAT_1, rig.step(100))[-1] == bytes([NmtState.STOPPED])


def test_fault_at_a_ram_position(rig: DriveRig) -> None:
    rig.enable(9)
    injector = FaultInjector(rig.drive, [Fault(FaultKind.SYNC_LOSS, at_position_mm=305.0)])
    rig.step(100, rpdo=rig.rpdo3(CMD_ENABLE_OPERATION, 4_000_000))  # up at 20 mm/s
    assert injector.active == []
    frames = rig.step(300, rpdo=rig.rpdo3(CMD_ENABLE_OPERATION, 4_000_000))
    assert injector.active and (0x8700, 0x11) in rig.emcy(frames)
    assert 0.305 < rig.drive.model.position_m < 0.306


def test_tool_jam_needs_a_cutting_load(rig: DriveRig) -> None:
    injector = FaultInjector(rig.drive)
    with pytest.raises(Exception, match="cutting load"):
        injector.inject(Fault(FaultKind.TOOL_JAM, extra_force_n=1e5))


def test_detach_gives_the_drive_its_bus_back(rig: DriveRig) -> None:
    bus = rig.drive.bus
    injector = FaultInjector(rig.drive, [Fault(FaultKind.DROP)])
    injector.detach()
    assert rig.drive.bus is bus and rig.drive.injector is None
    assert rig.read(0x1000) == 0x00020192


def test_i2t_folds_a_long_demand_back_to_the_s1_torque_instead_of_tripping(
        channel: str) -> None:
    # a fast-heating motor (τ 5 s) reversing at ±120 mm/s every 150 ms: the speed loop asks
    # for the peak torque in every reversal, ≈ 1.5 × the S1 torque RMS
    config = main_drive_config()
    motor = replace(config.axis.motor, thermal_time_constant_s=5.0)
    config = replace(config, axis=replace(config.axis, motor=motor), start_position_m=0.3)
    rig = DriveRig(channel, config, master_heartbeat_ms=100)
    try:
        rig.configure()
        rig.enable(9)
        drive, s1_nm = rig.drive, motor.continuous_torque_nm(0.0)
        peak_nm = folded_nm = 0.0
        highest_i2t, folded_cycles, warned, reversals = 0.0, 0, False, 0
        frames: list[can.Message] = []
        for half_period in range(60):  # 9 s
            velocity_inc_s = 24_000_000 if half_period % 2 == 0 else -24_000_000
            for _ in range(150):
                folded = drive.supervisor.foldback  # the limit of the period about to run
                frames += rig.step(rpdo=rig.rpdo3(CMD_ENABLE_OPERATION, velocity_inc_s))
                torque_nm = abs(drive.model.motor_torque_nm)
                highest_i2t = max(highest_i2t, drive.model.i2t_load)
                warned = warned or bool(rig.statusword() & SW_WARNING)
                if folded and drive.supervisor.foldback:
                    folded_cycles += 1
                    folded_nm = max(folded_nm, torque_nm)
                else:
                    peak_nm = max(peak_nm, torque_nm)
            reversals += (drive.model.motor_speed_rad_s > 0) == (velocity_inc_s > 0)
        assert peak_nm > 2.5 * s1_nm  # the peak envelope before the I²t limit
        assert highest_i2t >= config.i2t_foldback and warned
        assert folded_cycles > 1000
        # folded back to S1 (75 N·m below 1783 rpm); the current loop's lag (0.16 ms) leaves
        # 0.2 % of the step from the peak after the first folded period
        assert s1_nm - 1.0 < folded_nm <= s1_nm + 0.5
        assert highest_i2t < config.i2t_fault
        assert rig.emcy(frames) == []  # no I²t fault: the drive limits instead
        assert rig.state() is PowerState.OPERATION_ENABLED
        assert reversals == 60  # and the axis still follows every reversal
    finally:
        rig.close()
