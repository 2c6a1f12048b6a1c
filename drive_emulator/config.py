"""Configuration of one emulated drive and the factory defaults of both axes.

A :class:`DriveConfig` holds physical values (m, m/s, ms, ...); the drive turns the
node-specific ones into its object dictionary at power-on (:meth:`DriveConfig.object_values`),
in the drive's own units through its factor group, so one EDS serves both axes.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path

from dbc.eds import PRODUCTS, product
from dbc.errors import ContractError
from drive_emulator.errors import DriveConfigError
from drive_emulator.plant import AxisParams, CuttingLoad, lift_axis_params, main_axis_params

MAIN_PRODUCT_CODE, LIFT_PRODUCT_CODE = PRODUCTS[0].code, PRODUCTS[1].code  # SD14, SD4
ENCODER_INCREMENTS_PER_REV = 1_000_000  # 0x608F:1 / 0x608F:2 of both drives

ObjectKey = tuple[int, int]


@dataclass(frozen=True)
class DriveConfig:
    """What distinguishes one drive: node, product, ratings, factor group, switches, plant.

    The drive starts from its product's EDS (the factory state: identity, PDO mappings,
    communication), then takes the values this configuration commissions for its axis
    (:meth:`object_values`: motor data, factor group, limits, homing speeds), then any stored
    parameters (0x1010).

    Attributes:
        node_id: CANopen node-ID, 1..127.
        axis: the plant parameters of the axis the drive moves.
        product_code: the drive's product (``dbc.eds.PRODUCTS``): its EDS and 0x1018:2.
        rated_torque_mnm: 0x6076, the reference of per-mille torques.
        max_torque_permille: 0x6072 default.
        gear_motor_revs: 0x6091:1 (per one shaft revolution).
        feed_um_per_rev: 0x6092:1 (per one shaft revolution).
        serial_number: 0x1018:4.
        power_on_values: further (index, sub-index, value) the drive starts with, after its
            commissioning (another vendor's factory PDO mapping, for example).
        cutting: the cutting load on the axis (main axis only).
        start_position_m: load position at power-on.
        substep_s: plant integration step.
        speed_loop_bandwidth_hz: bandwidth of the drive's internal speed loop.
        position_loop_gain_1_s: proportional gain of the internal position loop (CSP, holds).
        i2t_warning: I²t load (1 = continuous rating reached) that sets the warning bit;
            an I²t fault can be reset only below it, and a foldback ends below it.
        i2t_foldback: I²t load at which the drive folds its torque limit back to the motor's
            continuous (S1) torque at the present speed, until the load is below
            ``i2t_warning`` again; at ``i2t_fault`` or above: no foldback.
        i2t_fault: I²t load that faults the drive (EMCY 0x2310).
        software_limits_m: 0x607D:1 / 0x607D:2 defaults, load positions.
        negative_limit_switch_m: load position at and below which 0x60FD bit 0 is on.
        positive_limit_switch_m: load position at and above which 0x60FD bit 1 is on.
        home_switch_m: edge of the home switch (0x60FD bit 2), load position.
        home_switch_active_above: the home switch is on above its edge (a positive home
            switch, homing methods 19/20), else below it (negative, methods 21/22).
        following_error_window_m: 0x6065 default.
        following_error_timeout_ms: 0x6066 default.
        quick_stop_deceleration_m_s2: 0x6085 default (load side).
        slow_down_deceleration_m_s2: 0x6084 default, the slow-down ramp (load side).
        homing_search_speed_m_s: 0x6099:1 default.
        homing_zero_speed_m_s: 0x6099:2 default.
        homing_acceleration_m_s2: 0x609A default.
        max_motor_speed_rpm: 0x6080 default.
        brake_release_delay_ms: after enable, the drive holds the axis this long before it
            follows the command (the brake opens meanwhile).
        brake_engage_delay_ms: on disable, the drive holds the axis with torque this long
            after commanding the brake before it switches the power stage off.
        clamp_delay_ms: the workpiece-clamp sensor (0x60FD bit 16) follows the clamp valve
            (0x60FE:1 bit 16) after this delay.
        sync_loss_factor: SYNC missing for this many 0x1006 periods is SYNC loss.
        sdo_timeout_ms: a segmented or block SDO transfer idle this long is aborted (0x05040000).
        control_cycle_us: the drive's internal cycle when no SYNC paces it.
        overspeed_factor: motor speed above this times 0x6080 faults (EMCY 0x8400).
        stall_time_ms: at the torque limit and standing still this long faults
            (EMCY 0x7121, motor blocked).
        encoder_jump_factor: a position step between two cycles larger than this times the
            travel at 0x6080 is an encoder fault (EMCY 0x7305).
        parameter_file: where 0x1010 keeps the stored parameters (JSON, see
            :mod:`drive_emulator.parameters`); None keeps them in memory only, so they survive
            NMT resets but not a restart.
    """

    node_id: int
    axis: AxisParams
    product_code: int
    rated_torque_mnm: int
    max_torque_permille: int
    gear_motor_revs: int
    feed_um_per_rev: int
    serial_number: int = 1
    power_on_values: tuple[tuple[int, int, int], ...] = ()
    cutting: CuttingLoad | None = None
    start_position_m: float = 0.0
    substep_s: float = 1e-4
    speed_loop_bandwidth_hz: float = 40.0
    position_loop_gain_1_s: float = 60.0
    i2t_warning: float = 0.9
    i2t_foldback: float = 0.95
    i2t_fault: float = 1.0
    software_limits_m: tuple[float, float] = (-0.002, 1.237)
    negative_limit_switch_m: float = -0.0035
    positive_limit_switch_m: float = 1.2385
    home_switch_m: float = 0.010
    home_switch_active_above: bool = False
    following_error_window_m: float = 0.001
    following_error_timeout_ms: int = 10
    quick_stop_deceleration_m_s2: float = 2.0
    slow_down_deceleration_m_s2: float = 1.0
    homing_search_speed_m_s: float = 0.020
    homing_zero_speed_m_s: float = 0.002
    homing_acceleration_m_s2: float = 1.0
    max_motor_speed_rpm: int = 3000
    brake_release_delay_ms: int = 60
    brake_engage_delay_ms: int = 40
    clamp_delay_ms: int = 150
    sync_loss_factor: float = 3.0
    sdo_timeout_ms: int = 1000
    control_cycle_us: int = 1000
    overspeed_factor: float = 1.1
    stall_time_ms: int = 500
    encoder_jump_factor: float = 2.0
    parameter_file: Path | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.node_id <= 127:
            raise DriveConfigError(f"node_id must be 1..127, got {self.node_id}")
        try:
            product(self.product_code)
        except ContractError as exc:
            raise DriveConfigError(f"product_code: {exc}") from None
        for name in ("rated_torque_mnm", "max_torque_permille", "gear_motor_revs",
                     "feed_um_per_rev", "max_motor_speed_rpm", "sdo_timeout_ms",
                     "control_cycle_us", "following_error_timeout_ms", "stall_time_ms"):
            if getattr(self, name) <= 0:
                raise DriveConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("speed_loop_bandwidth_hz", "position_loop_gain_1_s",
                     "following_error_window_m", "quick_stop_deceleration_m_s2",
                     "slow_down_deceleration_m_s2", "homing_search_speed_m_s",
                     "homing_zero_speed_m_s", "homing_acceleration_m_s2", "i2t_warning",
                     "encoder_jump_factor"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise DriveConfigError(f"{name} must be a finite number > 0, got {value!r}")
        for name in ("brake_release_delay_ms", "brake_engage_delay_ms", "clamp_delay_ms"):
            if getattr(self, name) < 0:
                raise DriveConfigError(f"{name} must be >= 0 ms, got {getattr(self, name)}")
        if not self.i2t_fault > self.i2t_warning:
            raise DriveConfigError(
                f"i2t_fault ({self.i2t_fault}) must be above i2t_warning ({self.i2t_warning})"
            )
        if not self.i2t_foldback > self.i2t_warning:
            raise DriveConfigError(f"i2t_foldback ({self.i2t_foldback}) must be above "
                                   f"i2t_warning ({self.i2t_warning})")
        if not self.sync_loss_factor >= 1.5:
            raise DriveConfigError(f"sync_loss_factor must be >= 1.5, got {self.sync_loss_factor}")
        if not self.overspeed_factor > 1.0:
            raise DriveConfigError(f"overspeed_factor must be > 1, got {self.overspeed_factor}")
        if not 0 < self.substep_s <= 1e-4:
            raise DriveConfigError(f"substep_s must be in (0, 1e-4] s, got {self.substep_s}")
        if round(1e-3 / self.substep_s) * self.substep_s != 1e-3:
            raise DriveConfigError(f"substep_s {self.substep_s} must divide 1 ms")
        self._check_positions()

    def _check_positions(self) -> None:
        low, high = self.software_limits_m
        order = [
            ("axis.travel_min_m", self.axis.travel_min_m),
            ("negative_limit_switch_m", self.negative_limit_switch_m),
            ("software_limits_m[0]", low),
            ("software_limits_m[1]", high),
            ("positive_limit_switch_m", self.positive_limit_switch_m),
            ("axis.travel_max_m", self.axis.travel_max_m),
        ]
        for (name_a, a), (name_b, b) in itertools.pairwise(order):
            if not a < b:
                raise DriveConfigError(f"{name_a} ({a} m) must be below {name_b} ({b} m)")
        if not self.negative_limit_switch_m < self.home_switch_m < self.positive_limit_switch_m:
            raise DriveConfigError(
                f"home_switch_m ({self.home_switch_m} m) must lie between the limit switches"
            )
        if not low <= self.start_position_m <= high:
            raise DriveConfigError(
                f"start_position_m ({self.start_position_m} m) must lie within "
                f"software_limits_m {self.software_limits_m}"
            )

    @property
    def increments_per_m(self) -> float:
        """Position increments per metre of load travel, through the factor group."""
        return ENCODER_INCREMENTS_PER_REV * self.gear_motor_revs / (self.feed_um_per_rev * 1e-6)

    def object_values(self) -> dict[ObjectKey, int]:
        """The objects commissioned for this drive's axis, in the drive's units, and its
        further power-on values."""
        inc = self.increments_per_m
        low, high = self.software_limits_m
        return {
            (0x1018, 4): self.serial_number,
            (0x6076, 0): self.rated_torque_mnm,
            (0x6072, 0): self.max_torque_permille,
            (0x608F, 1): ENCODER_INCREMENTS_PER_REV,
            (0x608F, 2): 1,
            (0x6091, 1): self.gear_motor_revs,
            (0x6091, 2): 1,
            (0x6092, 1): self.feed_um_per_rev,
            (0x6092, 2): 1,
            (0x607D, 1): round(low * inc),
            (0x607D, 2): round(high * inc),
            (0x6065, 0): round(self.following_error_window_m * inc),
            (0x6066, 0): self.following_error_timeout_ms,
            (0x6080, 0): self.max_motor_speed_rpm,
            (0x6084, 0): round(self.slow_down_deceleration_m_s2 * inc),
            (0x6085, 0): round(self.quick_stop_deceleration_m_s2 * inc),
            (0x6099, 1): round(self.homing_search_speed_m_s * inc),
            (0x6099, 2): round(self.homing_zero_speed_m_s * inc),
            (0x609A, 0): round(self.homing_acceleration_m_s2 * inc),
            **{(index, sub): value for index, sub, value in self.power_on_values},
        }


def main_drive_config(cutting: CuttingLoad | None = None, node_id: int = 1) -> DriveConfig:
    """The 14 kW main-axis drive: 75 N·m rated (0x6076, S1 up to 1783 rpm, 14 kW above),
    215 N·m peak, 5:1 gear, 25 mm lead.

    Switches (E): limit switches 3.5 mm outside the 0..1235 mm stroke, inside the stop blocks
    at -5 / 1240 mm; software limits 2 mm outside the stroke; a home cam on the bottom 10 mm.
    """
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
    """The 4 kW lift-axis drive: 22 N·m rated, 45 N·m peak, direct drive, 20 mm lead.

    Switches (E): limit switches 3.5 mm outside the 0..700 mm stroke, inside the stop blocks
    at -5 / 705 mm; software limits 2 mm outside the stroke; a home cam on the top 10 mm
    (the lift parks up).
    """
    axis = lift_axis_params()
    return DriveConfig(
        node_id=node_id,
        axis=axis,
        product_code=LIFT_PRODUCT_CODE,
        rated_torque_mnm=round(axis.motor.rated_torque_nm * 1000),
        max_torque_permille=round(axis.motor.peak_torque_nm / axis.motor.rated_torque_nm * 1000),
        gear_motor_revs=round(axis.gear_ratio),
        feed_um_per_rev=round(axis.lead_m * 1e6),
        software_limits_m=(-0.002, 0.702),
        positive_limit_switch_m=0.7035,
        home_switch_m=0.690,
        home_switch_active_above=True,
        following_error_window_m=0.002,
        quick_stop_deceleration_m_s2=4.0,
        slow_down_deceleration_m_s2=2.0,
    )
