"""Bring-up, seen only on the bus: boot, identity, configuration, NMT, CiA 402, homing.

Each per-node test runs for every axis of the rig's machine description (``node``).
"""

from __future__ import annotations

import struct
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import can
import pytest

from bus_observer.model import BusModel
from bus_observer.views import DriveView
from dbc import MachineDescription, contract_for
from dbc.cia301 import (
    COB_ID_INVALID,
    FunctionCode,
    NmtCommand,
    NmtState,
    SdoAbortCode,
    SdoClientCommand,
    SdoServerCommand,
    cob_id,
)
from dbc.cia402 import PowerState, state_from_statusword
from dbc.codec import FrameCodec
from hil_tests.rig import STARVED, Rig, bring_up_s, close_unfinished
from rig.lockstep import BenchOptions


def _running(rig: Rig) -> bool:
    step = rig.model.step
    return step is not None and step in {s.code for s in rig.machine.cycle.steps}


@dataclass
class Boot:
    """What the bus showed from the firmware's first NMT reset node until the machine cycle
    started (before it, drives on an external rig still show what the previous session left).
    """

    machine: MachineDescription
    first_frames: list[can.Message]
    drives: dict[int, DriveView]

    def feedback(self, node: int) -> FrameCodec:
        """The codec of the node's cyclic feedback TPDO."""
        axis = self.machine.axis_of_node(node)
        assert axis is not None and axis.feedback_pdo is not None
        return contract_for(self.machine).pdo(f"TPDO{axis.feedback_pdo.number}", node)

    def since_boot_up(self, node: int) -> list[can.Message]:
        """The frames after the node's boot-up that followed the reset (a PDO the drive sent
        before it took the reset is not part of this bring-up)."""
        boot_up = _index(self, cob_id(FunctionCode.HEARTBEAT, node),
                         bytes([NmtState.INITIALISING]))
        return self.first_frames[boot_up + 1:]

    def feedback_words(self, node: int) -> list[int]:
        """The statuswords of the node's cyclic feedback since its boot-up."""
        codec = self.feedback(node)
        return [codec.decode(m.data).statusword for m in self.since_boot_up(node)
                if m.arbitration_id == codec.frame_id and len(m.data) == codec.length]


_BOOT: dict[str, Boot | str] = {}
ATTEMPTS = 3  # a bring-up this process did not see whole (it lost frames) runs again
pytestmark = pytest.mark.timeout(ATTEMPTS * bring_up_s() + 60)  # each may home from anywhere


@pytest.fixture
def booted(open_rig: Callable[..., Rig]) -> Boot:
    """One bring-up per module (the realtime rig takes real time), shared by its tests."""
    for attempt in range(1, ATTEMPTS + 1):
        if "boot" in _BOOT:
            break
        rig = open_rig(BenchOptions(machine_cycle=True, cycles=1))
        if not rig.run_until(_running, timeout_s=rig.bring_up_s()):
            unfinished = close_unfinished(rig, attempt, ATTEMPTS)
            if unfinished is None:
                continue
            _BOOT["boot"] = (f"{unfinished.prefix}the machine cycle never started "
                             f"({unfinished.why})\n{unfinished.report}")
            break
        lost = rig.lost_frames()
        if lost:  # every test here reads the whole bring-up: a gap would fail it wrongly
            if attempt < ATTEMPTS:
                warnings.warn(f"attempt {attempt} of {ATTEMPTS}: this process lost {lost} "
                              "frames of the bring-up (its receive queue was full); "
                              "running it again", stacklevel=1)
                rig.close()
                continue
            _BOOT["boot"] = (f"{STARVED}this process lost frames of the bring-up in each of "
                             f"{ATTEMPTS} attempts (its receive queue was full; {lost} "
                             "in the last)")
            break
        nodes = [axis.node_id for axis in rig.machine.axes]
        frames = list(rig.first_frames)
        reset = next((i for i, m in enumerate(frames) if m.arbitration_id == FunctionCode.NMT
                      and m.data[:1] == bytes([NmtCommand.RESET_NODE])), None)
        assert reset is not None, "the firmware sent no NMT reset node"
        at_start = BusModel(rig.contract)  # the drives as the cycle started, not as the
        at_start.feed_all(frames)  # test sees them later (a busy host may stop them meanwhile)
        snapshot = at_start.snapshot()
        _BOOT["boot"] = Boot(rig.machine, frames[reset:], {n: snapshot.drive(n) for n in nodes})
    boot = _BOOT["boot"]
    if isinstance(boot, str) and boot.startswith(STARVED):
        pytest.skip(boot.splitlines()[0])
    if isinstance(boot, str):
        pytest.fail(boot)
    return boot


def _frames(boot: Boot, cob_id: int) -> list[can.Message]:
    return [m for m in boot.first_frames if m.arbitration_id == cob_id]


def _index(boot: Boot, cob_id: int, data: bytes, after: int = -1) -> int:
    for i, msg in enumerate(boot.first_frames):
        if i > after and msg.arbitration_id == cob_id and bytes(msg.data) == data:
            return i
    raise AssertionError(f"no frame {cob_id:03X}#{data.hex()} on the bus")


def test_reset_node_then_boot_up(booted: Boot, node: int) -> None:
    reset = _index(booted, FunctionCode.NMT, bytes([NmtCommand.RESET_NODE, node]))
    _index(booted, cob_id(FunctionCode.HEARTBEAT, node), bytes([NmtState.INITIALISING]),
           after=reset)  # raises if no boot-up follows


def test_device_type_and_identity_are_read_and_right(booted: Boot, node: int) -> None:
    answers = {}
    for msg in _frames(booted, cob_id(FunctionCode.SDO_TX, node)):
        command, index, sub = struct.unpack_from("<BHB", msg.data)
        if command >> 5 == SdoServerCommand.INITIATE_UPLOAD:  # expedited upload response
            answers[(index, sub)] = struct.unpack_from("<I", msg.data, 4)[0]
    axis = booted.machine.axis_of_node(node)
    assert axis is not None
    identity = axis.identity
    assert answers[(0x1000, 0)] == identity.device_type
    if identity.vendor_id is not None:
        assert answers[(0x1018, 1)] == identity.vendor_id
    if identity.product_code is not None:
        assert answers[(0x1018, 2)] == identity.product_code


def test_every_configuration_write_is_acknowledged(booted: Boot, node: int) -> None:
    requests = [m for m in _frames(booted, cob_id(FunctionCode.SDO_RX, node))
                if m.data[0] >> 5 == SdoClientCommand.INITIATE_DOWNLOAD]
    answers = _frames(booted, cob_id(FunctionCode.SDO_TX, node))
    assert requests, "no SDO download during configuration"
    aborted = [m for m in answers if m.data[0] >> 5 == SdoServerCommand.ABORT]
    tolerated = [m for m in aborted if struct.unpack_from("<I", m.data, 4)[0] in (
        SdoAbortCode.NO_OBJECT, SdoAbortCode.NO_SUBINDEX)]  # disabling a PDO it does not have
    assert aborted == tolerated, "an SDO transfer was aborted"
    acknowledged = {bytes(m.data[1:4]) for m in answers
                    if m.data[0] >> 5 == SdoServerCommand.INITIATE_DOWNLOAD}
    refused = {bytes(m.data[1:4]) for m in tolerated}
    assert {bytes(m.data[1:4]) for m in requests} <= acknowledged | refused


def test_every_pdo_is_configured_then_read_back(booted: Boot, node: int) -> None:
    """The CiA 301 procedure for each PDO of the description, then its read-back."""
    axis = booted.machine.axis_of_node(node)
    assert axis is not None
    requests = [(m.data[0] >> 5, int.from_bytes(m.data[1:3], "little"), m.data[3],
                 int.from_bytes(m.data[4:8], "little"))
                for m in _frames(booted, cob_id(FunctionCode.SDO_RX, node))]
    for transmit, pdos in ((True, axis.tpdos), (False, axis.rpdos)):
        for pdo in pdos:
            comm = (0x1800 if transmit else 0x1400) + pdo.number - 1
            mapping = comm + 0x200
            writes = [(index, sub, value) for command, index, sub, value in requests
                      if command == SdoClientCommand.INITIATE_DOWNLOAD
                      and index in (comm, mapping)]
            cob = pdo.frame_cob_id(transmit, node)
            entries = [(mapping, sub, obj.entry) for sub, obj in enumerate(pdo.mapped, 1)]
            procedure = [(comm, 1, cob | COB_ID_INVALID), (mapping, 0, 0), *entries,
                         (mapping, 0, len(pdo.mapped)), (comm, 1, cob)]
            assert [w for w in writes if w in procedure] == procedure, f"PDO {comm:04X}"
            reads = {(index, sub) for command, index, sub, _ in requests
                     if command == SdoClientCommand.INITIATE_UPLOAD}
            assert {(i, s) for i, s, _ in procedure} <= reads


def test_nmt_start_makes_the_drive_operational(booted: Boot, node: int) -> None:
    start = _index(booted, FunctionCode.NMT, bytes([NmtCommand.START, node]))
    beats = [m.data[0] for m in _frames(booted, cob_id(FunctionCode.HEARTBEAT, node))]
    assert NmtState.OPERATIONAL in beats
    feedback = booted.feedback(node)
    frames = booted.first_frames
    boot_up = len(frames) - len(booted.since_boot_up(node))
    first_tpdo = next(i for i, m in enumerate(frames)
                      if i >= boot_up and m.arbitration_id == feedback.frame_id)
    assert first_tpdo > start
    assert booted.drives[node].nmt == "operational"


def test_cia402_states_are_walked_in_order_to_operation_enabled(booted: Boot, node: int) -> None:
    states = [state_from_statusword(word) for word in booted.feedback_words(node)]
    walked = [s for i, s in enumerate(states) if i == 0 or states[i - 1] is not s]
    assert walked[:4] == [PowerState.SWITCH_ON_DISABLED, PowerState.READY_TO_SWITCH_ON,
                          PowerState.SWITCHED_ON, PowerState.OPERATION_ENABLED]
    assert booted.drives[node].state == "operation enabled"


def test_homing_is_attained_before_the_cycle(booted: Boot, node: int) -> None:
    axis = booted.machine.axis_of_node(node)
    assert axis is not None
    words = booted.feedback_words(node)
    attained = [w for w in words if w & (1 << 12) and w & (1 << 10) and not w & (1 << 13)]
    if axis.homing is not None:
        assert attained, "statusword never showed homing attained (bits 12 and 10)"
    if axis.tpdo_with("modes_display") is not None:
        assert booted.drives[node].mode == axis.mode.upper()
