"""The drive's CiA 402 power state machine, transition by transition."""

from __future__ import annotations

import pytest

from dbc.cia402 import (
    CMD_DISABLE_VOLTAGE,
    CMD_ENABLE_OPERATION,
    CMD_FAULT_RESET,
    CMD_QUICK_STOP,
    CMD_SHUTDOWN,
    CMD_SWITCH_ON,
    CW_HALT,
    STATE_BITS,
    SW_REMOTE,
    SW_VOLTAGE_ENABLED,
    Command,
    PowerState,
    decode_command,
    state_from_statusword,
)
from drive_emulator.cia402 import Cia402Device

S = PowerState


def _device_in(state: PowerState) -> Cia402Device:
    device = Cia402Device()
    device.initialise()
    path = {
        S.SWITCH_ON_DISABLED: [],
        S.READY_TO_SWITCH_ON: [CMD_SHUTDOWN],
        S.SWITCHED_ON: [CMD_SHUTDOWN, CMD_SWITCH_ON],
        S.OPERATION_ENABLED: [CMD_SHUTDOWN, CMD_SWITCH_ON, CMD_ENABLE_OPERATION],
        S.QUICK_STOP_ACTIVE: [CMD_SHUTDOWN, CMD_SWITCH_ON, CMD_ENABLE_OPERATION,
                              CMD_QUICK_STOP],
    }[state]
    for command in path:
        device.apply_controlword(command)
    assert device.state is state
    return device


@pytest.mark.parametrize(
    ("start", "command", "end"),
    [
        (S.SWITCH_ON_DISABLED, CMD_SHUTDOWN, S.READY_TO_SWITCH_ON),  # 2
        (S.READY_TO_SWITCH_ON, CMD_SWITCH_ON, S.SWITCHED_ON),  # 3
        (S.READY_TO_SWITCH_ON, CMD_ENABLE_OPERATION, S.OPERATION_ENABLED),  # 3 + 4
        (S.SWITCHED_ON, CMD_ENABLE_OPERATION, S.OPERATION_ENABLED),  # 4
        (S.OPERATION_ENABLED, CMD_SWITCH_ON, S.SWITCHED_ON),  # 5
        (S.SWITCHED_ON, CMD_SHUTDOWN, S.READY_TO_SWITCH_ON),  # 6
        (S.READY_TO_SWITCH_ON, CMD_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),  # 7
        (S.READY_TO_SWITCH_ON, CMD_QUICK_STOP, S.SWITCH_ON_DISABLED),  # 7
        (S.OPERATION_ENABLED, CMD_SHUTDOWN, S.READY_TO_SWITCH_ON),  # 8
        (S.OPERATION_ENABLED, CMD_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),  # 9
        (S.SWITCHED_ON, CMD_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),  # 10
        (S.SWITCHED_ON, CMD_QUICK_STOP, S.SWITCH_ON_DISABLED),  # 10
        (S.OPERATION_ENABLED, CMD_QUICK_STOP, S.QUICK_STOP_ACTIVE),  # 11
        (S.QUICK_STOP_ACTIVE, CMD_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),  # 12
        (S.SWITCH_ON_DISABLED, CMD_SWITCH_ON, S.SWITCH_ON_DISABLED),  # no transition
        (S.QUICK_STOP_ACTIVE, CMD_ENABLE_OPERATION, S.QUICK_STOP_ACTIVE),  # 16 not allowed
    ],
)
def test_transition(start: PowerState, command: int, end: PowerState) -> None:
    device = _device_in(start)
    assert device.apply_controlword(command) is end


def test_quick_stop_can_return_to_operation_when_the_option_keeps_it() -> None:
    device = _device_in(S.QUICK_STOP_ACTIVE)
    device.quick_stop_stays = True
    assert device.apply_controlword(CMD_ENABLE_OPERATION) is S.OPERATION_ENABLED  # 16


def test_quick_stop_completion_goes_to_switch_on_disabled() -> None:
    device = _device_in(S.QUICK_STOP_ACTIVE)
    device.reaction_complete()
    assert device.state is S.SWITCH_ON_DISABLED  # 12


def test_fault_reaction_then_fault_then_reset_on_rising_edge_only() -> None:
    device = _device_in(S.OPERATION_ENABLED)
    device.fault()
    assert _state(device) is S.FAULT_REACTION_ACTIVE  # 13
    assert device.apply_controlword(CMD_ENABLE_OPERATION) is S.FAULT_REACTION_ACTIVE
    device.reaction_complete()
    assert _state(device) is S.FAULT  # 14
    assert device.apply_controlword(CMD_FAULT_RESET) is S.SWITCH_ON_DISABLED  # 15
    device.fault()
    device.reaction_complete()
    # Bit 7 is still high from the last reset: no new rising edge, no reset.
    assert device.apply_controlword(CMD_FAULT_RESET) is S.FAULT
    device.apply_controlword(0)
    assert device.apply_controlword(CMD_FAULT_RESET) is S.SWITCH_ON_DISABLED


def _state(device: Cia402Device) -> PowerState:
    return device.state


def test_not_ready_until_initialised() -> None:
    device = Cia402Device()
    assert device.apply_controlword(CMD_SHUTDOWN) is S.NOT_READY_TO_SWITCH_ON
    device.initialise()
    assert _state(device) is S.SWITCH_ON_DISABLED  # 1


@pytest.mark.parametrize("state", list(PowerState))
def test_statusword_decodes_back_to_its_state(state: PowerState) -> None:
    word = STATE_BITS[state] | SW_REMOTE | (1 << 10)
    assert state_from_statusword(word) is state
    assert state_from_statusword(word ^ SW_VOLTAGE_ENABLED) is state


@pytest.mark.parametrize("command", list(Command))
def test_each_command_is_the_controlword_that_gives_it(command: Command) -> None:
    assert decode_command(int(command)) is command
    assert decode_command(int(command) | CW_HALT) is command  # bit 8 is not a command bit
