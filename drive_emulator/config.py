"""Configuration of one emulated drive and the factory defaults of both axes."""

from __future__ import annotations

from dataclasses import dataclass

from drive_emulator.errors import DriveConfigError
from drive_emulator.plant import AxisParams, CuttingLoad, lift_axis_params, main_axis_params

MAIN_PRODUCT_CODE = 0x0014_0001
LIFT_PRODUCT_CODE = 0x0004_0001


@dataclass(frozen=True)
class DriveConfig:
    """What distinguishes one drive: node, identity, ratings, factor group and its plant.

    Attributes:
        node_id: CANopen node-ID, 1..127.
        axis: the plant parameters of the axis the drive moves.
        product_code: 0x1018:2.
        serial_number: 0x1018:4.
        rated_torque_mnm: 0x6076, the reference of per-mille torques.
        max_torque_permille: 0x6072 default.
        gear_motor_revs: 0x6091:1 (per one shaft revolution).
        feed_um_per_rev: 0x6092:1 (per one shaft revolution).
        cutting: the cutting load on the axis (main axis only).
        start_position_m: load position at power-on.
        substep_s: plant integration step.
        speed_loop_bandwidth_hz: bandwidth of the drive's internal speed loop.
        i2t_warning: I²t load (1 = continuous rating reached) that sets the warning bit.
    """

    node_id: int
    axis: AxisParams
    product_code: int
    rated_torque_mnm: int
    max_torque_permille: int
    gear_motor_revs: int
    feed_um_per_rev: int
    serial_number: int = 1
    cutting: CuttingLoad | None = None
    start_position_m: float = 0.0
    substep_s: float = 1e-4
    speed_loop_bandwidth_hz: float = 40.0
    i2t_warning: float = 0.9

    def __post_init__(self) -> None:
        if not 1 <= self.node_id <= 127:
            raise DriveConfigError(f"node_id must be 1..127, got {self.node_id}")
        for name in ("rated_torque_mnm", "max_torque_permille", "gear_motor_revs",
                     "feed_um_per_rev"):
            if getattr(self, name) <= 0:
                raise DriveConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.substep_s <= 1e-4:
            raise DriveConfigError(f"substep_s must be in (0, 1e-4] s, got {self.substep_s}")
        if round(1e-3 / self.substep_s) * self.substep_s != 1e-3:
            raise DriveConfigError(f"substep_s {self.substep_s} must divide 1 ms")


def main_drive_config(cutting: CuttingLoad | None = None, node_id: int = 1) -> DriveConfig:
    """The 14 kW main-axis drive: 75 N·m rated, 215 N·m peak, 5:1 gear, 25 mm lead."""
    axis = main_axis_params()
    return DriveConfig(
        node_id=node_id,
        axis=axis,
        product_code=MAIN_PRODUCT_CODE,
        rated_torque_mnm=round(axis.motor.rated_torque_nm * 1000),
        max_torque_permille=round(axis.motor.peak_torque_nm / axis.motor.rated_torque_nm * 1000),
        gear_motor_revs=round(axis.gear_ratio),
        feed_um_per_rev=round(axis.lead_m * 1e6),
        cutting=cutting,
    )


def lift_drive_config(node_id: int = 2) -> DriveConfig:
    """The 4 kW lift-axis drive: 22 N·m rated, 45 N·m peak, direct drive, 20 mm lead."""
    axis = lift_axis_params()
    return DriveConfig(
        node_id=node_id,
        axis=axis,
        product_code=LIFT_PRODUCT_CODE,
        rated_torque_mnm=round(axis.motor.rated_torque_nm * 1000),
        max_torque_permille=round(axis.motor.peak_torque_nm / axis.motor.rated_torque_nm * 1000),
        gear_motor_revs=round(axis.gear_ratio),
        feed_um_per_rev=round(axis.lead_m * 1e6),
    )
