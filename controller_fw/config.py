"""Firmware configuration: how the controller runs the machine the description defines.

The machine itself (axes, node-IDs, identities, modes, limits, homing, PDOs, SYNC period,
heartbeats, the cycle) is the machine description (:mod:`dbc.machine`); this is what the
firmware adds: its timeouts, its supervision thresholds, its position controller, its force
estimate and how many cycles to run. Every setting is a field of a frozen dataclass with a
documented default; values are checked when the dataclass is built (every number finite and
within its range, :class:`~controller_fw.control.base.Range`), and the error names the field.
``controller_fw.config_file`` loads the same structure from TOML.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from controller_fw.control import ControllerConfig
from controller_fw.control.asmpid import AsmpidParams
from controller_fw.control.base import Range, check_ranges
from controller_fw.errors import ConfigError

SUPERVISION_RANGES = {
    "torque_saturation_s": Range(0.0, 3600.0, low_open=True),
    "standstill_speed_m_s": Range(0.0, 1.0, low_open=True),
}
"""The range of each number of :class:`SupervisionConfig` (its counts are > 0)."""

FIRMWARE_RANGES = {
    "drive_efficiency": Range(0.0, 1.0, low_open=True),
    "moving_mass_kg": Range(0.0, 1e6),
    "friction_torque_nm": Range(0.0, 1e4),
    "force_filter_s": Range(0.0, 10.0, low_open=True),
}
"""The range of each number of :class:`FirmwareConfig` (an efficiency is at most 1; a
mass up to 1000 t, a friction torque up to 10 kN·m, a filter up to 10 s)."""


@dataclass(frozen=True)
class SupervisionConfig:
    """Limits the firmware watches every cycle (the axes' own are in the description).

    Attributes:
        feedback_loss_cycles: consecutive cycles without a drive's cyclic TPDO that stop the
            machine.
        following_error_cycles: cycles above an axis's following-error limit that stop it.
        overspeed_cycles: cycles in a row above an axis's speed limit that stop it (the speed
            is a difference of two sampled positions: one sample's timing error alone must
            not; the drive's own over-speed fault still acts at once).
        pdo_length_errors: TPDOs in a row whose length differs from their mapping that stop
            the machine (each one is counted and named; at bring-up the first refuses the
            drive).
        torque_saturation_s: a torque command saturated this long stops the machine.
        standstill_speed_m_s: below this an axis counts as stopped.
    """

    feedback_loss_cycles: int = 10
    pdo_length_errors: int = 3
    following_error_cycles: int = 5
    overspeed_cycles: int = 3
    torque_saturation_s: float = 0.3
    standstill_speed_m_s: float = 0.0005

    def __post_init__(self) -> None:
        for name in ("feedback_loss_cycles", "following_error_cycles", "overspeed_cycles",
                     "pdo_length_errors"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"supervision.{name} must be > 0, got {getattr(self, name)}")
        check_ranges(self, SUPERVISION_RANGES, "supervision.")


@dataclass(frozen=True)
class FirmwareConfig:
    """How the firmware brings the machine up and runs its cycle.

    Attributes:
        boot_timeout_cycles: cycles to wait for a boot-up message or the first TPDO.
        sdo_timeout_cycles: cycles to wait for one SDO answer.
        enable_timeout_cycles: cycles for the CiA 402 enable sequence.
        homing_timeout_cycles: cycles for homing the axes (long enough to home from the far
            end of the stroke at the search speed: 1235 mm at 20 mm/s is 62 s).
        telemetry: publish CTRL_STATUS / CTRL_ASMPID frames.
        drive_efficiency: gear and screw efficiency of the cutting axis for the force
            estimate (0.95·0.9).
        moving_mass_kg: ram, tool and workpiece, for the force estimate.
        friction_torque_nm: the cutting axis motor's Coulomb friction, taken off the force
            estimate.
        force_filter_s: time constant of the force estimate's low-pass (the force is
            published every 10 ms, its tooth ripple is at 10 Hz).
        cycles: machine cycles to run after start-up (0 = until stopped).
        supervision: what is watched and when it stops the machine.
        controller: the position controller of every torque-mode (CST) axis and the
            parameters of each law.
    """

    boot_timeout_cycles: int = 2000
    sdo_timeout_cycles: int = 100
    enable_timeout_cycles: int = 500
    homing_timeout_cycles: int = 90_000
    telemetry: bool = True
    drive_efficiency: float = 0.855
    moving_mass_kg: float = 936.6
    friction_torque_nm: float = 1.5
    force_filter_s: float = 0.020
    cycles: int = 1
    supervision: SupervisionConfig = field(default_factory=SupervisionConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)

    def __post_init__(self) -> None:
        for name in ("boot_timeout_cycles", "sdo_timeout_cycles", "enable_timeout_cycles",
                     "homing_timeout_cycles"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.cycles < 0:
            raise ConfigError(f"cycles must be >= 0, got {self.cycles}")
        check_ranges(self, FIRMWARE_RANGES)

    @property
    def asmpid(self) -> AsmpidParams:
        """ASMPID parameters (``controller.asmpid``)."""
        return self.controller.asmpid
