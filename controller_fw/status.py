"""The firmware's phase and status, read by telemetry, tools and tests."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Final

MESSAGES_KEPT: Final = 1000
"""Messages a status keeps; later ones are counted (a flood of commands cannot fill memory)."""


class Phase(Enum):
    """Where the firmware is in bringing the machine up and running it."""

    BOOT = "boot"
    CONFIGURE = "configure"
    START = "start"
    ENABLE = "enable"
    HOMING = "homing"
    RUN = "run"
    DONE = "done"
    FAULT = "fault"
    ESTOP = "emergency stop"


@dataclass
class Status:
    """What the firmware reports about itself; read by telemetry, tools and tests."""

    phase: Phase = Phase.BOOT
    cycle: int = 0
    fault: str | None = None
    fault_ns: int | None = None
    messages: list[str] = field(default_factory=list)
    messages_left_out: int = 0
    sync_overruns: int = 0
    run_start_ns: int | None = None
    done_ns: int | None = None

    def note(self, text: str) -> None:
        """Keep ``text`` in :attr:`messages`; past :data:`MESSAGES_KEPT`, count it instead
        (the fault that stops the machine is always in :attr:`fault`)."""
        if len(self.messages) < MESSAGES_KEPT:
            self.messages.append(text)
        else:
            self.messages_left_out += 1
