"""The CiA 402 power state machine of the drive (device side), as pure logic.

The drive feeds it controlword writes and fault events; it answers the state, the statusword
state bits and whether the power stage is on. Motion during quick stop and fault reaction is
the drive's business; it reports completion with :meth:`Cia402Device.reaction_complete`.
"""

from __future__ import annotations

from collections.abc import Callable

from dbc.cia402 import (
    CW_ENABLE_OPERATION,
    CW_ENABLE_VOLTAGE,
    CW_FAULT_RESET,
    CW_QUICK_STOP,
    CW_SWITCH_ON,
    STATE_BITS,
    PowerState,
)

POWERED_STATES = frozenset(
    {PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE, PowerState.FAULT_REACTION_ACTIVE}
)
"""States in which the power stage drives the motor (brake released)."""


def decode_command(controlword: int) -> str:
    """Name the device-control command in a controlword (bits 0-3 and 7)."""
    if controlword & CW_FAULT_RESET:
        return "fault reset"
    if not controlword & CW_ENABLE_VOLTAGE:
        return "disable voltage"
    if not controlword & CW_QUICK_STOP:
        return "quick stop"
    if not controlword & CW_SWITCH_ON:
        return "shutdown"
    if controlword & CW_ENABLE_OPERATION:
        return "enable operation"
    return "switch on"


class Cia402Device:
    """Device-side power state machine with every transition of CiA 402.

    Args:
        reset_allowed: asked on a fault-reset edge in FAULT; transition 15 happens only when
            it answers True (the cause of the fault is gone). None allows every reset.
    """

    def __init__(self, reset_allowed: Callable[[], bool] | None = None) -> None:
        self.state = PowerState.NOT_READY_TO_SWITCH_ON
        self._fault_reset_prev = False
        self.quick_stop_stays = False
        self._reset_allowed = reset_allowed
        self._bits_state = self.state
        self._bits = STATE_BITS[self.state]

    def initialise(self) -> None:
        """Transition 1: self-test done, NOT READY TO SWITCH ON -> SWITCH ON DISABLED."""
        if self.state is PowerState.NOT_READY_TO_SWITCH_ON:
            self.state = PowerState.SWITCH_ON_DISABLED

    def state_bits(self) -> int:
        """Statusword bits 0-6 of the current state."""
        state = self.state
        if state is not self._bits_state:
            self._bits_state = state
            self._bits = STATE_BITS[state]
        return self._bits

    def apply_controlword(self, controlword: int) -> PowerState:
        """Apply a controlword; return the new state."""
        reset_edge = bool(controlword & CW_FAULT_RESET) and not self._fault_reset_prev
        self._fault_reset_prev = bool(controlword & CW_FAULT_RESET)
        state = self.state
        if state is PowerState.FAULT:
            if reset_edge and (self._reset_allowed is None or self._reset_allowed()):
                self.state = PowerState.SWITCH_ON_DISABLED  # transition 15
            return self.state
        if state in (PowerState.FAULT_REACTION_ACTIVE, PowerState.NOT_READY_TO_SWITCH_ON):
            return state
        command = decode_command(controlword & ~CW_FAULT_RESET)
        self.state = _next_state(state, command, self.quick_stop_stays)
        return self.state

    def fault(self) -> None:
        """Transition 13: a fault occurred (ignored while already faulted)."""
        if self.state not in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE):
            self.state = PowerState.FAULT_REACTION_ACTIVE

    def quick_stop(self) -> None:
        """A quick stop the drive commands itself (transition 11 from operation enabled)."""
        if self.state is PowerState.OPERATION_ENABLED:
            self.state = PowerState.QUICK_STOP_ACTIVE

    def disable_voltage(self) -> None:
        """A disable voltage the drive commands itself (transitions 7, 9, 10, 12)."""
        if self.state in (PowerState.READY_TO_SWITCH_ON, PowerState.SWITCHED_ON,
                          PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE):
            self.state = PowerState.SWITCH_ON_DISABLED

    def reaction_complete(self) -> None:
        """The drive finished stopping: transition 14 (fault) or 12 (quick stop)."""
        if self.state is PowerState.FAULT_REACTION_ACTIVE:
            self.state = PowerState.FAULT
        elif self.state is PowerState.QUICK_STOP_ACTIVE and not self.quick_stop_stays:
            self.state = PowerState.SWITCH_ON_DISABLED

    def reset(self) -> None:
        """Back to power-on (NMT reset node)."""
        self.state = PowerState.NOT_READY_TO_SWITCH_ON
        self._fault_reset_prev = False


def _next_state(state: PowerState, command: str, quick_stop_stays: bool) -> PowerState:
    """The transition table of CiA 402 (transitions 2-12 and 16)."""
    s = PowerState
    if command == "disable voltage":  # 7, 9, 10, 12
        return s.SWITCH_ON_DISABLED
    if state is s.SWITCH_ON_DISABLED:
        return s.READY_TO_SWITCH_ON if command == "shutdown" else state  # 2
    if state is s.READY_TO_SWITCH_ON:
        if command == "quick stop":
            return s.SWITCH_ON_DISABLED  # 7
        if command == "switch on":
            return s.SWITCHED_ON  # 3
        if command == "enable operation":
            return s.OPERATION_ENABLED  # 3 + 4
        return state
    if state is s.SWITCHED_ON:
        if command == "shutdown":
            return s.READY_TO_SWITCH_ON  # 6
        if command == "quick stop":
            return s.SWITCH_ON_DISABLED  # 10
        if command == "enable operation":
            return s.OPERATION_ENABLED  # 4
        return state
    if state is s.OPERATION_ENABLED:
        if command == "shutdown":
            return s.READY_TO_SWITCH_ON  # 8
        if command == "switch on":
            return s.SWITCHED_ON  # 5
        if command == "quick stop":
            return s.QUICK_STOP_ACTIVE  # 11
        return state
    if state is s.QUICK_STOP_ACTIVE:
        if command == "enable operation" and quick_stop_stays:
            return s.OPERATION_ENABLED  # 16
        return state
    return state
