"""The CiA 402 power state machine of the drive (device side), as pure logic.

The drive feeds it controlword writes and fault events; it answers the state, the statusword
state bits and whether the power stage is on. Motion during quick stop and fault reaction is
the drive's business; it reports completion with :meth:`Cia402Device.reaction_complete`.
"""

from __future__ import annotations

from collections.abc import Callable

from dbc.cia402 import CW_FAULT_RESET, STATE_BITS, Command, PowerState, decode_command

POWERED_STATES = frozenset(
    {PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE, PowerState.FAULT_REACTION_ACTIVE}
)
"""States in which the power stage drives the motor (brake released)."""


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


_S, _C = PowerState, Command
TRANSITIONS: dict[tuple[PowerState, Command], PowerState] = {
    (_S.SWITCH_ON_DISABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 2
    (_S.READY_TO_SWITCH_ON, _C.SWITCH_ON): _S.SWITCHED_ON,  # 3
    (_S.READY_TO_SWITCH_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 3 + 4
    (_S.READY_TO_SWITCH_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 7
    (_S.SWITCHED_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 4
    (_S.SWITCHED_ON, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 6
    (_S.SWITCHED_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 10
    (_S.OPERATION_ENABLED, _C.SWITCH_ON): _S.SWITCHED_ON,  # 5
    (_S.OPERATION_ENABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 8
    (_S.OPERATION_ENABLED, _C.QUICK_STOP): _S.QUICK_STOP_ACTIVE,  # 11
}
"""Transitions 2-11 of CiA 402 by (state, command); disable voltage (7, 9, 10, 12) and
transition 16 are rules of their own (:func:`_next_state`)."""
_DISABLE_FROM = frozenset({_S.SWITCH_ON_DISABLED, _S.READY_TO_SWITCH_ON, _S.SWITCHED_ON,
                           _S.OPERATION_ENABLED, _S.QUICK_STOP_ACTIVE})


def _next_state(state: PowerState, command: Command, quick_stop_stays: bool) -> PowerState:
    """The state after ``command`` in ``state`` (transitions 2-12 and 16)."""
    if command is Command.DISABLE_VOLTAGE and state in _DISABLE_FROM:  # 7, 9, 10, 12
        return PowerState.SWITCH_ON_DISABLED
    if (state is PowerState.QUICK_STOP_ACTIVE and command is Command.ENABLE_OPERATION
            and quick_stop_stays):
        return PowerState.OPERATION_ENABLED  # 16
    return TRANSITIONS.get((state, command), state)
