"""CiA 402 statusword and controlword semantics, shared by the drive and the master."""

from __future__ import annotations

from enum import Enum, IntEnum
from typing import Final

# Statusword bits (6041h).
SW_READY_TO_SWITCH_ON: Final = 1 << 0
SW_SWITCHED_ON: Final = 1 << 1
SW_OPERATION_ENABLED: Final = 1 << 2
SW_FAULT: Final = 1 << 3
SW_VOLTAGE_ENABLED: Final = 1 << 4
SW_QUICK_STOP: Final = 1 << 5
SW_SWITCH_ON_DISABLED: Final = 1 << 6
SW_WARNING: Final = 1 << 7
SW_REMOTE: Final = 1 << 9
SW_TARGET_REACHED: Final = 1 << 10
SW_INTERNAL_LIMIT: Final = 1 << 11
SW_OP_MODE_12: Final = 1 << 12
SW_OP_MODE_13: Final = 1 << 13

# Controlword bits (6040h) and the device-control commands built from them.
CW_SWITCH_ON: Final = 1 << 0
CW_ENABLE_VOLTAGE: Final = 1 << 1
CW_QUICK_STOP: Final = 1 << 2
CW_ENABLE_OPERATION: Final = 1 << 3
CW_FAULT_RESET: Final = 1 << 7
CW_HALT: Final = 1 << 8
CMD_SHUTDOWN: Final = 0x0006
CMD_SWITCH_ON: Final = 0x0007
CMD_ENABLE_OPERATION: Final = 0x000F
CMD_DISABLE_VOLTAGE: Final = 0x0000
CMD_QUICK_STOP: Final = 0x0002
CMD_FAULT_RESET: Final = 0x0080



class Command(IntEnum):
    """The device-control commands of CiA 402 (controlword bits 0-3 and 7), each as the
    controlword that gives it (the ``CMD_*`` values)."""

    SHUTDOWN = CMD_SHUTDOWN
    SWITCH_ON = CMD_SWITCH_ON
    ENABLE_OPERATION = CMD_ENABLE_OPERATION
    DISABLE_VOLTAGE = CMD_DISABLE_VOLTAGE
    QUICK_STOP = CMD_QUICK_STOP
    FAULT_RESET = CMD_FAULT_RESET


def decode_command(controlword: int) -> Command:
    """The device-control command a controlword gives (CiA 402: bits 0-3 and 7)."""
    if controlword & CW_FAULT_RESET:
        return Command.FAULT_RESET
    if not controlword & CW_ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE
    if not controlword & CW_QUICK_STOP:
        return Command.QUICK_STOP
    if not controlword & CW_SWITCH_ON:
        return Command.SHUTDOWN
    if controlword & CW_ENABLE_OPERATION:
        return Command.ENABLE_OPERATION
    return Command.SWITCH_ON


# Modes of operation (6060h).
MODE_HOMING: Final = 6
MODE_CSP: Final = 8
MODE_CSV: Final = 9
MODE_CST: Final = 10


class PowerState(Enum):
    """The eight states of the CiA 402 power state machine."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


STATE_BITS: Final[dict[PowerState, int]] = {
    PowerState.NOT_READY_TO_SWITCH_ON: 0,
    PowerState.SWITCH_ON_DISABLED: SW_SWITCH_ON_DISABLED,
    PowerState.READY_TO_SWITCH_ON: SW_READY_TO_SWITCH_ON | SW_QUICK_STOP | SW_VOLTAGE_ENABLED,
    PowerState.SWITCHED_ON: SW_READY_TO_SWITCH_ON
    | SW_SWITCHED_ON
    | SW_QUICK_STOP
    | SW_VOLTAGE_ENABLED,
    PowerState.OPERATION_ENABLED: SW_READY_TO_SWITCH_ON
    | SW_SWITCHED_ON
    | SW_OPERATION_ENABLED
    | SW_QUICK_STOP
    | SW_VOLTAGE_ENABLED,
    PowerState.QUICK_STOP_ACTIVE: SW_READY_TO_SWITCH_ON
    | SW_SWITCHED_ON
    | SW_OPERATION_ENABLED
    | SW_VOLTAGE_ENABLED,
    PowerState.FAULT_REACTION_ACTIVE: SW_READY_TO_SWITCH_ON
    | SW_SWITCHED_ON
    | SW_OPERATION_ENABLED
    | SW_FAULT
    | SW_VOLTAGE_ENABLED,
    PowerState.FAULT: SW_FAULT,
}
"""Statusword bits 0-6 of each state (bit 4, voltage enabled, as the power stage has it)."""


def state_from_statusword(statusword: int) -> PowerState:
    """Decode the power state from a statusword (CiA 402 table 30, bit 4 ignored)."""
    low = statusword & 0x4F
    quick_stop = statusword & SW_QUICK_STOP
    if low & 0x4F == 0x08:
        return PowerState.FAULT
    if low & 0x4F == 0x0F:
        return PowerState.FAULT_REACTION_ACTIVE
    if low & 0x4F == 0x40:
        return PowerState.SWITCH_ON_DISABLED
    if low & 0x4F == 0x00:
        return PowerState.NOT_READY_TO_SWITCH_ON
    if low == 0x01 and quick_stop:
        return PowerState.READY_TO_SWITCH_ON
    if low == 0x03 and quick_stop:
        return PowerState.SWITCHED_ON
    if low == 0x07:
        return PowerState.OPERATION_ENABLED if quick_stop else PowerState.QUICK_STOP_ACTIVE
    return PowerState.NOT_READY_TO_SWITCH_ON
