"""The firmware's own frames: machine status and controller internals for the dashboard."""

from __future__ import annotations

from typing import TYPE_CHECKING

from controller_fw.control.base import clamp
from controller_fw.status import Phase
from dbc import Contract
from dbc.machine import STEP_ESTOP, STEP_FAULT, STEP_HOMING, STEP_IDLE, STEP_PAUSED
from transports.frames import data_frame

if TYPE_CHECKING:
    from controller_fw.firmware import Firmware


def every_cycles(cycle_time_ms: int, period_s: float) -> int:
    """How many control periods a frame of ``cycle_time_ms`` waits between sends (>= 1)."""
    return max(round(cycle_time_ms / 1e3 / period_s), 1)


class Telemetry:
    """Encodes CTRL_STATUS and CTRL_ASMPID at their DBC cycle times."""

    def __init__(self, contract: Contract, firmware: Firmware, period_s: float) -> None:
        self.firmware = firmware
        self.status_codec = contract.codec("CTRL_STATUS")
        self.asmpid_codec = contract.codec("CTRL_ASMPID")
        self.status_every = every_cycles(contract.cycle_time_ms("CTRL_STATUS"), period_s)
        self.asmpid_every = every_cycles(contract.cycle_time_ms("CTRL_ASMPID"), period_s)

    def publish(self, cycle: int) -> None:
        """Send the frames due in this cycle."""
        fw = self.firmware
        loop = fw.cutting
        if cycle % self.status_every == 0:
            error_mm = loop.output.error_mm if loop is not None else 0.0
            data = self.status_codec.encode((
                self.cycle_step(), fw.sequencer.cycles_completed % 65536,
                clamp(round(error_mm, 4), -3.2768, 3.2767),
                clamp(round(fw.cutting_force_estimate_kn(), 2), -327.68, 327.67), 0,
            ))
            self._send(self.status_codec.frame_id, data)
        controller = loop.controller if loop is not None else None
        if cycle % self.asmpid_every == 0 and controller is not None and (
                controller.name == "asmpid"):
            internals = controller.internals()
            data = self.asmpid_codec.encode((
                clamp(round(internals.get("s_mm_s", 0.0), 2), -327.68, 327.67),
                clamp(round(internals.get("kp", 0.0), 2), 0.0, 655.35),
                clamp(round(internals.get("ki", 0.0), 1), 0.0, 6553.5),
                clamp(round(internals.get("kd", 0.0), 4), 0.0, 6.5535),
            ))
            self._send(self.asmpid_codec.frame_id, data)

    def cycle_step(self) -> int:
        """The CTRL_STATUS CycleStep code of the present state."""
        fw = self.firmware
        phase = fw.status.phase
        if phase is Phase.FAULT:
            return STEP_FAULT
        if phase is Phase.ESTOP:
            return STEP_ESTOP
        if phase is Phase.HOMING:
            return STEP_HOMING
        if phase is not Phase.RUN:
            return STEP_IDLE
        if fw.sequencer.feed_rate == 0.0:
            return STEP_PAUSED
        return fw.sequencer.step.code

    def _send(self, cob_id: int, data: bytes) -> None:
        self.firmware.bus.send(data_frame(cob_id, data))
