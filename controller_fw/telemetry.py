"""The firmware's own frames: machine status and controller internals for the dashboard."""

from __future__ import annotations

from typing import TYPE_CHECKING

import can

from dbc import Contract

if TYPE_CHECKING:
    from controller_fw.firmware import Firmware

CYCLE_STEPS = {"cut": 5, "return": 7, "top_dwell": 6, "settle": 0, "bottom_dwell": 0}
STEP_FAULT = 10


def _fit(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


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
            step = STEP_FAULT if fw.status.fault else (
                CYCLE_STEPS.get(fw.sample.phase, 0) if fw.sample else 0
            )
            data = self.status_codec.encode((
                step, 0, _fit(round(fw.output.error_mm, 4), -3.2768, 3.2767),
                _fit(round(fw.cutting_force_estimate_kn(), 2), -327.68, 327.67), 0,
            ))
            self._send(self.status_codec.frame_id, data)
        if cycle % self.asmpid_every == 0:
            internals = fw.controller.internals()
            data = self.asmpid_codec.encode((
                _fit(round(internals.get("s_mm_s", 0.0), 2), -327.68, 327.67),
                _fit(round(internals.get("kp", 0.0), 2), 0.0, 655.35),
                _fit(round(internals.get("ki", 0.0), 1), 0.0, 6553.5),
                _fit(round(internals.get("kd", 0.0), 4), 0.0, 6.5535),
            ))
            self._send(self.asmpid_codec.frame_id, data)

    def _send(self, cob_id: int, data: bytes) -> None:
        self.firmware.bus.send(can.Message(arbitration_id=cob_id, data=data,
                                           is_extended_id=False, check=False))
