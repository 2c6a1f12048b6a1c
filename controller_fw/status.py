"""The firmware's phase and status, read by telemetry, tools and tests."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum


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
    sync_overruns: int = 0
    run_start_ns: int | None = None
    done_ns: int | None = None
