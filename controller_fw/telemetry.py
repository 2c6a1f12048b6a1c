"""The firmware's own frames: machine status and controller internals for the dashboard."""

from __future__ import annotations

from typing import TYPE_CHECKING

from controller_fw.control.base import clamp
from controller_fw.status import Phase
from dbc import Contract
from transports.frames import data_frame

if TYPE_CHECKING:
    from controller_fw.firmware import Firmware

CYCLE_STEPS = {
    "clamp": 2, "lift_down": 3, "engage": 4, "cut": 5, "retrieve": 6, "return": 7,
    "unclamp": 8, "lift_up": 9, "settle": 4, "top_dwell": 6, "bottom_dwell": 8,
}
STEP_HOMING, STEP_FAULT, STEP_PAUSED, STEP_ESTOP = 1, 10, 11, 12


class Telemetry:
    """Encodes CTRL_STATUS and CTRL_ASMPID at their DBC cycle times."""

    def __init__(self, contract: Contract, firmware: Firmware) -> None:
        self.firmware = firmware
        self.status_codec = contract.codec("CTRL_STATUS")
        self.asmpid_codec = contract.codec("CTRL_ASMPID")
        self.status_every = max(contract.cycle_time_ms("CTRL_STATUS"), 1)
        self.asmpid_every = max(contract.cycle_time_ms("CTRL_ASMPID"), 1)

    def publish(self, cycle: int) -> None:
        """Send the frames due in this cycle."""
        fw = self.firmware
        if cycle % self.status_every == 0:
            data = self.status_codec.encode((
                self.cycle_step(), fw.sequencer.cycles_completed % 65536,
                clamp(round(fw.output.error_mm, 4), -3.2768, 3.2767),
                clamp(round(fw.cutting_force_estimate_kn(), 2), -327.68, 327.67), 0,
            ))
            self._send(self.status_codec.frame_id, data)
        if cycle % self.asmpid_every == 0 and fw.controller.name == "asmpid":
            internals = fw.controller.internals()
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
            return 0
        if fw.sequencer.feed_rate == 0.0:
            return STEP_PAUSED
        return CYCLE_STEPS.get(fw.sequencer.step.name, 0)

    def _send(self, cob_id: int, data: bytes) -> None:
        self.firmware.bus.send(data_frame(cob_id, data))
