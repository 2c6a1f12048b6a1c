# mypy: disable-error-code="no-untyped-call"
"""Conformance against an independent master: python canopen's Network, RemoteNode, BaseNode402.

Both emulated drives run in real time on python-can's ``virtual`` bus (threads, wall clock);
canopen's notifier thread, SYNC producer and SDO client talk to them like to real drives.
Every wait is canopen's own (SDO responses, TPDO reception, boot-up, EMCY), each bounded.
"""

from __future__ import annotations

import json
import struct
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import can
import canopen
import pytest
from canopen.network import PeriodicMessageTask
from canopen.sdo.exceptions import SdoAbortedError
from drive_thread import DriveThreads

from dbc.cia301 import FunctionCode, NmtState, SdoAbortCode, cob_id
from dbc.eds import eds_path, product
from drive_emulator.config import (
    LIFT_PRODUCT_CODE,
    MAIN_PRODUCT_CODE,
    lift_drive_config,
    main_drive_config,
)

SYNC_PERIOD_S = 0.01
HEARTBEAT_PERIOD_S = 0.05
MAIN, LIFT = 1, 2
PRODUCT_CODES = {MAIN: MAIN_PRODUCT_CODE, LIFT: LIFT_PRODUCT_CODE}
HEARTBEAT_MS = 100  # what the master writes to 0x1017 (factory: 0, none)
NO_CHANGE_ON_ERROR = 1  # 0x1029:1 as the firmware writes it (factory: 0, pre-operational)
SYNC_LOSS_FACTOR = 50.0
"""The drives' SYNC watchdog, in SYNC periods: half a second, since the master, the drives and
their plants share this process's threads in wall time, and a host busy with other work may
hold one up for several periods (the watchdog itself is tested in lockstep)."""
MASTER_NODE_ID = 0x7F
MASTER_HEARTBEAT_ID = cob_id(FunctionCode.HEARTBEAT, MASTER_NODE_ID)
OPERATIONAL_BEAT = bytes([NmtState.OPERATIONAL])
MAIN_SDO_TX = cob_id(FunctionCode.SDO_TX, MAIN)
MAIN_EMCY = cob_id(FunctionCode.EMCY, MAIN)


class FrameLog(can.Listener):
    """Every frame the master's bus saw."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self.frames.append(msg)

    def of(self, cob_id: int) -> list[bytes]:
        with self._lock:
            return [bytes(m.data) for m in self.frames if m.arbitration_id == cob_id]


@dataclass
class Master:
    network: canopen.Network
    nodes: dict[int, canopen.BaseNode402]
    log: FrameLog
    drives: DriveThreads
    heartbeat: PeriodicMessageTask | None


@pytest.fixture(scope="module")
def parameter_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where the drives keep their stored parameters (0x1010): a fresh temporary directory."""
    return tmp_path_factory.mktemp("parameters")


@pytest.fixture(scope="module")
def master(parameter_dir: Path) -> Iterator[Master]:
    channel = f"conformance-{uuid.uuid4().hex}"
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel)
    log = FrameLog()
    assert network.notifier is not None
    network.notifier.add_listener(log)
    nodes = {node_id: canopen.BaseNode402(node_id, str(eds_path(code)))
             for node_id, code in PRODUCT_CODES.items()}
    for node in nodes.values():
        network.add_node(node)
    configs = [replace(main_drive_config(), sync_loss_factor=SYNC_LOSS_FACTOR,
                       parameter_file=parameter_dir / "node1.json"),
               replace(lift_drive_config(), start_position_m=0.35,
                       sync_loss_factor=SYNC_LOSS_FACTOR,
                       parameter_file=parameter_dir / "node2.json")]
    drives = DriveThreads(configs, "virtual", channel)
    heartbeat = network.send_periodic(MASTER_HEARTBEAT_ID, OPERATIONAL_BEAT, HEARTBEAT_PERIOD_S)
    network.sync.start(SYNC_PERIOD_S)
    world = Master(network, nodes, log, drives, heartbeat)
    try:
        yield world
    finally:
        network.sync.stop()
        if world.heartbeat is not None:
            world.heartbeat.stop()
        drives.stop()
        network.disconnect()


def _reset(node: canopen.BaseNode402) -> None:
    """NMT reset node and wait for the boot-up (the lock keeps it from slipping past)."""
    with node.nmt.state_update:
        node.nmt.state = "RESET"
        node.nmt.wait_for_bootup(2.0)
    assert node.nmt.state == "PRE-OPERATIONAL"


def _prepare(node: canopen.BaseNode402) -> None:
    """Reset, configure the SYNC watchdog, the heartbeat, the error behaviour and the PDOs
    over SDO, start the node and set up the 402 state machine."""
    _reset(node)
    node.sdo[0x1006].raw = int(SYNC_PERIOD_S * 1e6)
    node.sdo[0x1017].raw = HEARTBEAT_MS
    node.sdo[0x1029][1].raw = NO_CHANGE_ON_ERROR
    node.tpdo.read()
    node.rpdo.read()
    rpdo1, rpdo2, tpdo1, tpdo2 = node.rpdo[1], node.rpdo[2], node.tpdo[1], node.tpdo[2]
    rpdo1.clear()
    rpdo1.add_variable(0x6040)
    rpdo1.add_variable(0x6060)
    rpdo1.add_variable(0x6071)
    rpdo1.trans_type = 255
    rpdo1.enabled = True
    rpdo2.clear()
    rpdo2.add_variable(0x607A)
    rpdo2.add_variable(0x60FF)
    rpdo2.trans_type = 255
    rpdo2.enabled = True
    tpdo1.clear()
    tpdo1.add_variable(0x6041)
    tpdo1.add_variable(0x6061)
    tpdo1.add_variable(0x6064)
    tpdo1.trans_type = 1
    tpdo1.enabled = True
    tpdo2.clear()
    tpdo2.add_variable(0x606C)
    tpdo2.add_variable(0x6077)
    tpdo2.trans_type = 1
    tpdo2.enabled = True
    node.rpdo.save()
    node.tpdo.save()
    node.nmt.state = "OPERATIONAL"
    node.setup_402_state_machine(read_pdos=False)
    assert node.tpdo[1].wait_for_reception(1.0) is not None


def _statusword(node: canopen.BaseNode402) -> int:
    return int(node.check_statusword(timeout=1.0))


def _value(node: canopen.BaseNode402, pdo: int, name: str) -> int:
    node.tpdo[pdo].wait_for_reception(1.0)
    return int(node.tpdo[pdo][name].raw)


def _transmit(node: canopen.BaseNode402, pdo: int, **values: int) -> None:
    for name, value in values.items():
        node.rpdo[pdo][name.replace("_", " ")].raw = value
    node.rpdo[pdo].transmit()


def test_boot_identity_device_type_and_sdo_aborts(master: Master) -> None:
    for node_id, code in PRODUCT_CODES.items():
        node = master.nodes[node_id]
        _reset(node)
        boot_up = master.log.of(cob_id(FunctionCode.HEARTBEAT, node_id))[-1]
        assert boot_up == bytes([NmtState.INITIALISING])
        assert node.sdo[0x1000].raw == 0x00020192
        assert node.sdo[0x1018][1].raw == 0x42524348
        assert node.sdo[0x1018][2].raw == code
        assert node.sdo.upload(0x1008, 0) == product(code).name.encode()  # segmented
        assert node.sdo[0x6072].raw == product(code).max_torque_permille
        assert node.sdo[0x6502].raw == 0x3A0
    lift = master.nodes[LIFT]
    assert (lift.sdo[0x6092][1].raw, lift.sdo[0x6076].raw) == (20_000, 22_000)
    main = master.nodes[MAIN]
    with pytest.raises(SdoAbortedError) as refused:
        main.sdo[0x6041].raw = 0
    assert refused.value.code == 0x06010002
    with pytest.raises(SdoAbortedError) as missing:
        main.sdo.upload(0x6123, 0)
    assert missing.value.code == 0x06020000
    answers = master.log.of(MAIN_SDO_TX)
    assert struct.pack("<BHBI", 0x80, 0x6041, 0, 0x06010002) in answers


def test_pdo_remap_and_nmt_start(master: Master) -> None:
    node = master.nodes[MAIN]
    _prepare(node)
    assert node.sdo[0x1A00][0].raw == 3
    assert node.sdo[0x1A00][2].raw == 0x60610008
    assert node.sdo[0x1400][2].raw == 255
    tpdo1 = master.log.of(cob_id(FunctionCode.TPDO1, MAIN))[-1]
    assert len(tpdo1) == 7  # statusword, mode display, position
    assert node.nmt.wait_for_heartbeat(1.0) == "OPERATIONAL"
    node.tpdo.read()  # canopen reads the mapping back over SDO
    assert [var.index for var in node.tpdo[1]] == [0x6041, 0x6061, 0x6064]


def test_state_machine_transitions(master: Master) -> None:
    node = master.nodes[MAIN]
    _prepare(node)
    node.sdo[0x605A].raw = 6  # quick-stop ramp, then stay in quick stop active
    assert node.state == "SWITCH ON DISABLED"
    for target in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED", "SWITCHED ON",
                   "OPERATION ENABLED", "READY TO SWITCH ON", "SWITCH ON DISABLED",
                   "OPERATION ENABLED", "QUICK STOP ACTIVE", "OPERATION ENABLED",
                   "QUICK STOP ACTIVE", "SWITCH ON DISABLED"):
        node.state = target  # transitions 2, 3, 4, 5, 4, 8, 7, 2-4, 11, 16, 11, 12
        assert node.state == target
    assert _statusword(node) & 0x6F == 0x40


def test_cst_mode(master: Master) -> None:
    node = master.nodes[MAIN]
    _prepare(node)
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"
    node.state = "OPERATION ENABLED"
    _transmit(node, 1, Target_torque=114)  # about what holds the ram
    for _ in range(15):
        _statusword(node)
    assert _value(node, 2, "Torque actual value") == pytest.approx(114, abs=2)
    assert _statusword(node) & (1 << 12)
    node.state = "SWITCH ON DISABLED"


def test_csv_mode(master: Master) -> None:
    node = master.nodes[MAIN]
    _prepare(node)
    node.op_mode = "CYCLIC SYNCHRONOUS VELOCITY"
    node.state = "OPERATION ENABLED"
    _transmit(node, 2, Target_velocity=1_000_000, Target_position=0)  # 5 mm/s
    for _ in range(30):
        _statusword(node)
    assert _value(node, 2, "Velocity actual value") == pytest.approx(1_000_000, rel=0.02)
    _transmit(node, 2, Target_velocity=0, Target_position=0)
    node.state = "SWITCH ON DISABLED"


def test_csp_mode_on_the_lift(master: Master) -> None:
    node = master.nodes[LIFT]
    _prepare(node)
    node.op_mode = "CYCLIC SYNCHRONOUS POSITION"
    start = _value(node, 1, "Position actual value")
    _transmit(node, 2, Target_position=start, Target_velocity=0)
    node.state = "OPERATION ENABLED"
    target = start
    for _ in range(60):  # 5 mm up in 0.6 s, one setpoint per SYNC
        target += 250_000 // 60
        _transmit(node, 2, Target_position=target, Target_velocity=0)
        _statusword(node)
    for _ in range(20):
        _statusword(node)
    assert node.emcy.log == [] or node.emcy.log[-1].code == 0, node.emcy.log
    assert _value(node, 1, "Position actual value") == pytest.approx(target, abs=200)
    statusword = _statusword(node)
    assert statusword & (1 << 12) and not statusword & (1 << 13)
    node.state = "SWITCH ON DISABLED"


def test_homing_modes(master: Master) -> None:
    node = master.nodes[MAIN]
    _prepare(node)
    node.sdo[0x607C].raw = 5000
    node.sdo[0x6098].raw = 37
    assert node.homing(timeout=3.0)
    assert _value(node, 1, "Position actual value") == pytest.approx(5000, abs=1000)
    node.sdo[0x607C].raw = 0
    node.sdo[0x6098].raw = 21  # home switch: the edge at 10 mm above the bottom
    node.controlword = 0x0F  # bit 4 low, so that homing() makes a new rising edge
    _statusword(node)
    assert node.homing(timeout=10.0)
    assert _value(node, 1, "Position actual value") == pytest.approx(0, abs=3000)
    assert node.is_homed()
    node.state = "SWITCH ON DISABLED"


def _wait_for_emcy(node: canopen.BaseNode402, code: int, seen: int,
                   timeout_s: float) -> canopen.emcy.EmcyError | None:
    """The first EMCY ``code`` logged after the first ``seen`` entries (canopen's
    ``emcy.wait`` misses one that arrives right after another)."""
    consumer = node.emcy
    deadline = time.monotonic() + timeout_s
    with consumer.emcy_received:
        while True:
            found = next((e for e in consumer.log[seen:] if e.code == code), None)
            remaining = deadline - time.monotonic()
            if found is not None or remaining <= 0:
                return found
            consumer.emcy_received.wait(remaining)


def test_fault_is_signalled_refused_while_present_and_reset(master: Master) -> None:
    node = master.nodes[MAIN]
    _prepare(node)
    node.sdo[0x1016][1].raw = (MASTER_NODE_ID << 16) | 300
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    _transmit(node, 1, Target_torque=114)
    node.state = "OPERATION ENABLED"
    for _ in range(10):
        _statusword(node)
    assert master.heartbeat is not None
    seen = len(node.emcy.log)
    master.heartbeat.stop()
    master.heartbeat = None
    emcy = _wait_for_emcy(node, 0x8130, seen, timeout_s=3.0)
    assert emcy is not None and emcy.register == 0x11
    for _ in range(30):
        if node.is_faulted():
            break
        _statusword(node)
    assert node.state == "FAULT"
    assert node.sdo[0x603F].raw == 0x8130
    assert node.sdo[0x1003][1].raw == 0x8130
    assert master.log.of(MAIN_EMCY)[-1] == bytes([0x30, 0x81, 0x11, 0, 0, 0, 0, 0])
    node.controlword = 0x80
    _statusword(node)
    assert node.state == "FAULT"  # the master is still silent
    master.heartbeat = master.network.send_periodic(MASTER_HEARTBEAT_ID, OPERATIONAL_BEAT,
                                                    HEARTBEAT_PERIOD_S)
    node.nmt.wait_for_heartbeat(1.0)
    node.controlword = 0x00
    node.reset_from_fault()
    assert node.state == "OPERATION ENABLED"
    assert master.log.of(MAIN_EMCY)[-1] == bytes(8)  # EMCY 0x0000, error register 0
    assert node.emcy.active == []
    node.state = "SWITCH ON DISABLED"


def test_store_parameters_survives_reset_node_and_restore_brings_the_defaults_back(
        master: Master, parameter_dir: Path) -> None:
    node = master.nodes[LIFT]
    _reset(node)
    default = node.sdo[0x6085].raw
    node.sdo[0x6085].raw = 123_456
    node.sdo[0x1017].raw = 40
    node.store()  # 0x1010:1 = "save"
    stored = json.loads((parameter_dir / "node2.json").read_text(encoding="utf-8"))
    assert stored["objects"]["0x6085:0"] == 123_456
    node.sdo[0x6085].raw = 999
    _reset(node)
    assert node.sdo[0x6085].raw == 123_456
    assert node.sdo[0x1017].raw == 40
    assert node.sdo[0x1010][1].raw == 1  # saves on command
    node.restore()  # 0x1011:1 = "load": the defaults at the next reset
    assert node.sdo[0x6085].raw == 123_456
    _reset(node)
    assert node.sdo[0x6085].raw == default
    assert node.sdo[0x1017].raw == 0  # the factory value: no heartbeat
    with pytest.raises(SdoAbortedError) as refused:
        node.sdo.download(0x1010, 1, b"keep")
    assert refused.value.code == SdoAbortCode.STORE


def test_block_upload_of_the_device_name(master: Master) -> None:
    node = master.nodes[MAIN]
    _reset(node)
    with node.sdo.open(0x1008, 0, "rb", block_transfer=True) as stream:
        assert stream.read() == product(MAIN_PRODUCT_CODE).name.encode()
    answers = master.log.of(MAIN_SDO_TX)
    assert bytes.fromhex("c608100017000000") in answers  # block upload, CRC, 23 bytes
    assert b"\x84ve\0\0\0\0\0" in answers  # the last of four segments


def test_block_download_of_the_quick_stop_deceleration(master: Master) -> None:
    node = master.nodes[MAIN]
    _reset(node)
    default = node.sdo[0x6085].raw
    with node.sdo.open(0x6085, 0, "wb", size=4, block_transfer=True) as stream:
        stream.write(struct.pack("<I", 250_000_000))
    assert node.sdo[0x6085].raw == 250_000_000
    answers = master.log.of(MAIN_SDO_TX)
    assert bytes.fromhex("a4856000" "7f000000") in answers  # initiate: CRC, blksize 127
    assert bytes.fromhex("a100000000000000") in answers  # end: the CRC was right
    node.sdo[0x6085].raw = default
