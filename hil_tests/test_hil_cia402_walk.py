"""Every transition of the CiA 402 power state machine, walked by controlword over the bus.

The test is the drive's only master (no firmware on the bus). After NMT reset node the
drive is in switch on disabled (transitions 0 and 1 are its own); then every transition from
2 to 16 is made by writing the controlword (0x6040) over SDO and the statusword (0x6041)
is read back after each until it shows the state the transition leads to. The fault
(13, 14) is the loss of the master's heartbeat, which the drive watches once 0x1016 says
so (its error code 0x603F says why); the fault reset (15) needs the heartbeat back. The axis
is enabled in cyclic synchronous velocity with a target velocity of zero (its speed loop
holds it), and the quick stop option 0x605A = 6 (quick-stop ramp, then stay in quick stop
active) makes 12 and 16 reachable; NMT reset node at the end takes the drive back to its
stored parameters.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from dbc.cia402 import (
    CMD_DISABLE_VOLTAGE,
    CMD_ENABLE_OPERATION,
    CMD_FAULT_RESET,
    CMD_QUICK_STOP,
    CMD_SHUTDOWN,
    CMD_SWITCH_ON,
    MODE_CSV,
    PowerState,
    state_from_statusword,
)
from hil_tests.drive_master import DriveMaster, open_master
from hil_tests.rig import RigSpec
from rig.lockstep import BenchOptions

STATE_TIMEOUT_S = 2.0  # a brake's release or engage delay and a stop ramp fit in it
HEARTBEAT_LOSS = 0x8130
QUICK_STOP_STAY = 6  # 0x605A: stop on the quick-stop ramp, stay in quick stop active
HEARTBEAT_TIMEOUT_MS = 300

SOD = PowerState.SWITCH_ON_DISABLED
RTSO = PowerState.READY_TO_SWITCH_ON
SO = PowerState.SWITCHED_ON
OE = PowerState.OPERATION_ENABLED
QSA = PowerState.QUICK_STOP_ACTIVE
FAULT = PowerState.FAULT

# (transition, controlword, the state it leads to): every controlled transition, in an order
# that walks each from the state before it.
WALK = (
    (2, CMD_SHUTDOWN, RTSO), (7, CMD_DISABLE_VOLTAGE, SOD),
    (2, CMD_SHUTDOWN, RTSO), (3, CMD_SWITCH_ON, SO), (10, CMD_DISABLE_VOLTAGE, SOD),
    (2, CMD_SHUTDOWN, RTSO), (3, CMD_SWITCH_ON, SO), (6, CMD_SHUTDOWN, RTSO),
    (3, CMD_SWITCH_ON, SO), (4, CMD_ENABLE_OPERATION, OE), (5, CMD_SWITCH_ON, SO),
    (4, CMD_ENABLE_OPERATION, OE), (8, CMD_SHUTDOWN, RTSO),
    (3, CMD_SWITCH_ON, SO), (4, CMD_ENABLE_OPERATION, OE), (9, CMD_DISABLE_VOLTAGE, SOD),
    (2, CMD_SHUTDOWN, RTSO), (3, CMD_SWITCH_ON, SO), (4, CMD_ENABLE_OPERATION, OE),
    (11, CMD_QUICK_STOP, QSA), (16, CMD_ENABLE_OPERATION, OE),
    (11, CMD_QUICK_STOP, QSA), (12, CMD_DISABLE_VOLTAGE, SOD),
    (2, CMD_SHUTDOWN, RTSO), (3, CMD_SWITCH_ON, SO), (4, CMD_ENABLE_OPERATION, OE),
)


@pytest.fixture
def master(rig_spec: RigSpec) -> Iterator[DriveMaster]:
    """The drives of the rig, with the test as their only master."""
    master = open_master(rig_spec, BenchOptions(machine_cycle=True))
    try:
        yield master
    finally:
        master.close()


def _state(master: DriveMaster, node: int) -> PowerState:
    return state_from_statusword(master.read(node, 0x6041))


def _until(master: DriveMaster, node: int, wanted: PowerState, timeout_s: float) -> PowerState:
    """Read the statusword until it shows ``wanted`` or the bus time is up; the last state."""
    periods = round(timeout_s / master.period_s)
    state = _state(master, node)
    for _ in range(periods):
        if state is wanted:
            break
        master.poll()
        state = _state(master, node)
    return state


def _command(master: DriveMaster, node: int, controlword: int) -> None:
    master.write(node, 0x6040, 0, controlword, 2)


def _walk(master: DriveMaster, node: int,
          steps: tuple[tuple[int, int, PowerState], ...]) -> list[int]:
    walked = []
    for transition, controlword, wanted in steps:
        _command(master, node, controlword)
        state = _until(master, node, wanted, STATE_TIMEOUT_S)
        assert state is wanted, (f"node {node}: transition {transition} (controlword "
                                 f"0x{controlword:04X}) led to {state.value}, not "
                                 f"{wanted.value}")
        walked.append(transition)
    return walked


def _beat(master: DriveMaster) -> None:
    """Start the master's heartbeat and let two of its periods pass."""
    master.set_heartbeat(True)
    for _ in range(round(2 * master.machine.bus.controller_heartbeat_ms / 1e3
                         / master.period_s)):
        master.poll()


def test_every_power_state_transition_by_controlword(master: DriveMaster, node: int) -> None:
    master.reset_node(node)
    assert _until(master, node, SOD, STATE_TIMEOUT_S) is SOD  # 0 and 1: the drive's own
    master.write(node, 0x6060, 0, MODE_CSV, 1)
    master.write(node, 0x60FF, 0, 0, 4)
    master.write(node, 0x605A, 0, QUICK_STOP_STAY, 2)
    walked = _walk(master, node, WALK)

    # 13 and 14: a fault while enabled (the master's heartbeat stops), then fault
    master.write(node, 0x1016, 1, master.node_id << 16 | HEARTBEAT_TIMEOUT_MS, 4)
    _beat(master)  # the drive watches the heartbeat from the first one it receives
    master.set_heartbeat(False)
    assert _until(master, node, FAULT, STATE_TIMEOUT_S) is FAULT, (
        f"node {node}: no fault within {STATE_TIMEOUT_S:g} s of the heartbeat stopping")
    error_code = master.read(node, 0x603F)  # the drive's own record of why (CiA 402)
    assert error_code == HEARTBEAT_LOSS, (
        f"node {node}: fault with error code 0x{error_code:04X}, not the heartbeat loss "
        f"0x{HEARTBEAT_LOSS:04X}")
    walked += [13, 14]

    # a fault reset while the cause is present leaves the drive in fault
    _command(master, node, CMD_DISABLE_VOLTAGE)
    _command(master, node, CMD_FAULT_RESET)
    assert _until(master, node, SOD, 0.2) is FAULT
    # 15: with the heartbeat back, a fault reset (a rising edge of bit 7)
    _beat(master)
    _command(master, node, CMD_DISABLE_VOLTAGE)
    _command(master, node, CMD_FAULT_RESET)
    assert _until(master, node, SOD, STATE_TIMEOUT_S) is SOD, (
        f"node {node}: fault reset with the heartbeat back did not lead to switch on disabled")
    walked.append(15)

    master.write(node, 0x1016, 1, 0, 4)  # no heartbeat watched
    master.set_heartbeat(False)
    master.reset_node(node)  # stored parameters back
    assert sorted(set(walked)) == list(range(2, 17))
