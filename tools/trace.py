"""Per-cycle trace of a bench run: what the firmware saw and what the plant really did."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from controller_fw.firmware import Firmware
from drive_emulator.drive import ServoDrive

Array = npt.NDArray[np.float64]

STEP_CODES = {
    "": 0, "settle": 1, "cut": 2, "top_dwell": 3, "return": 4, "bottom_dwell": 5, "clamp": 6,
    "lift_down": 7, "engage": 8, "retrieve": 9, "unclamp": 10, "lift_up": 11,
}
"""Codes of the sequencer's step names in the ``phase`` column."""

COLUMNS = (
    "t_s",
    "phase",
    "ref_position_mm",
    "ref_velocity_mm_s",
    "position_mm",
    "error_mm",
    "torque_command_permille",
    "ram_position_mm",
    "ram_velocity_mm_s",
    "cutting_force_n",
    "motor_torque_nm",
    "motor_speed_rad_s",
    "s_mm_s",
    "kp",
    "ki",
    "kd",
    "lift_ref_position_mm",
    "lift_position_mm",
    "lift_velocity_mm_s",
    "lift_motor_torque_nm",
    "cycle_index",
)


@dataclass
class Trace:
    """Columns of equal length, one row per control cycle."""

    capacity: int
    data: Array = field(init=False)
    rows: int = 0

    def __post_init__(self) -> None:
        self.data = np.zeros((len(COLUMNS), self.capacity))
        self._plant: tuple[float, ...] = (0.0,) * 8

    def column(self, name: str) -> Array:
        """One column, trimmed to the rows recorded."""
        return self.data[COLUMNS.index(name), : self.rows]

    def sample_plant(self, main: ServoDrive, lift: ServoDrive | None) -> None:
        """Keep the plants' state at SYNC, when the firmware's feedback is sampled."""
        model = main.model
        lift_model = lift.model if lift is not None else None
        self._plant = (
            model.position_m * 1e3,
            model.velocity_m_s * 1e3,
            model.peak_cutting_force_n,
            model.motor_torque_nm,
            model.motor_speed_rad_s,
            lift_model.position_m * 1e3 if lift_model is not None else 0.0,
            lift_model.velocity_m_s * 1e3 if lift_model is not None else 0.0,
            lift_model.motor_torque_nm if lift_model is not None else 0.0,
        )

    def record(self, t_s: float, firmware: Firmware) -> None:
        """Append one cycle: the firmware's values and the plants' at the cycle's SYNC."""
        if self.rows >= self.capacity:
            return
        seq = firmware.sequencer
        ref = seq.main
        internals = firmware.controller.internals()
        (ram_mm, ram_v, force_n, torque_nm, speed_rad_s,
         lift_mm, lift_v, lift_torque_nm) = self._plant
        row = self.data[:, self.rows]
        row[:] = (
            t_s,
            STEP_CODES.get(seq.step.name, 0),
            ref.position_m * 1e3,
            ref.velocity_m_s * 1e3,
            firmware.position_mm,
            firmware.output.error_mm,
            firmware.output.torque_permille,
            ram_mm,
            ram_v,
            force_n,
            torque_nm,
            speed_rad_s,
            internals.get("s_mm_s", 0.0),
            internals.get("kp", 0.0),
            internals.get("ki", 0.0),
            internals.get("kd", 0.0),
            seq.lift.position_m * 1e3 if lift_mm else 0.0,
            lift_mm,
            lift_v,
            lift_torque_nm,
            seq.cycles_completed,
        )
        self.rows += 1

    def save_npz(self, path: str) -> None:
        """Write the trace as a compressed numpy archive, one array per column."""
        columns: dict[str, Any] = {name: self.column(name) for name in COLUMNS}
        np.savez_compressed(path, **columns)
