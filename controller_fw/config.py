"""Firmware configuration: the drives it expects, what it writes to them, the machine cycle.

Every setting is a field of a frozen dataclass with a documented default; values are checked
when the dataclass is built, and the error names the field. ``controller_fw.config_file``
loads the same structure from TOML.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from controller_fw.control import ControllerConfig
from controller_fw.control.asmpid import AsmpidParams
from controller_fw.errors import ConfigError
from controller_fw.trajectory import MotionLimits, StrokeSpec

DEVICE_TYPE_SERVO = 0x00020192
VENDOR_ID = 0x42524348
MODE_HOMING, MODE_CSP, MODE_CST = 6, 8, 10
RPDO_DEADLINE_MS = 10
"""RPDO deadline monitoring (0x14xx:5) of each drive's cyclic command: a drive that misses
its command for this long faults and stops on its own, even if the controller cannot reach it."""


@dataclass(frozen=True)
class SdoWrite:
    """One object the master writes during configuration, DCF style."""

    index: int
    subindex: int
    value: int
    size: int

    def __post_init__(self) -> None:
        if not 0 <= self.index <= 0xFFFF or not 0 <= self.subindex <= 0xFF:
            raise ConfigError(f"SDO write object 0x{self.index:X}:{self.subindex} is not valid")
        if self.size not in (1, 2, 4):
            raise ConfigError(f"SDO write size must be 1, 2 or 4 bytes, got {self.size}")


def _common_writes(quick_stop_decel_inc_s2: int) -> tuple[SdoWrite, ...]:
    return (
        SdoWrite(0x1006, 0, 1000, 4),  # communication cycle period, µs
        SdoWrite(0x1017, 0, 100, 2),  # producer heartbeat, ms
        SdoWrite(0x1016, 1, (0x7F << 16) | 300, 4),  # consume the master's heartbeat, 300 ms
        SdoWrite(0x605A, 0, 2, 2),  # quick stop: quick-stop ramp, then switch on disabled
        SdoWrite(0x6085, 0, quick_stop_decel_inc_s2, 4),  # quick-stop deceleration, inc/s²
    )


def default_main_writes() -> tuple[SdoWrite, ...]:
    """Main drive: cycle period, heartbeats, quick stop at 1 m/s² of ram (2e8 inc/s²).

    Home offset 0x607C: the home switch's edge is 10 mm above the bottom of the stroke
    (2,000,000 inc of 5 nm), so after homing the position reads machine coordinates.
    RPDO1 (the cyclic torque command) under deadline monitoring.
    """
    return (*_common_writes(200_000_000), SdoWrite(0x607C, 0, 2_000_000, 4),
            SdoWrite(0x1400, 5, RPDO_DEADLINE_MS, 2))


def default_lift_writes() -> tuple[SdoWrite, ...]:
    """Lift drive: as the main drive, quick stop at 2 m/s² of lift (1e8 inc/s²).

    Home offset 0x607C: the lift's home switch's edge is at 690 mm (34,500,000 inc of 20 nm).
    """
    return (*_common_writes(100_000_000), SdoWrite(0x607C, 0, 34_500_000, 4),
            SdoWrite(0x1401, 5, RPDO_DEADLINE_MS, 2))


@dataclass(frozen=True)
class AxisConfig:
    """One drive as the firmware expects and configures it.

    Attributes:
        name: axis name used in messages (``main``, ``lift``).
        node_id: CANopen node-ID.
        product_code: expected 0x1018:2, None to accept any.
        mode: operating mode after homing (10 CST for the main axis, 8 CSP for the lift).
        writes: SDO configuration written at boot.
        homing_method: CiA 402 homing method run at start-up (0x6098), None for an axis whose
            absolute position is already known (no homing). Default 21: the main axis's home
            switch, active below its edge; the lift's default is 19 (active above).
        soft_limits_m: commanded and measured positions must stay inside, m.
        max_speed_m_s: measured speed above this stops the machine, m/s.
        following_error_limit_m: tracking error above this for ``following_error_cycles``
            consecutive cycles stops the machine, m.
    """

    name: str
    node_id: int
    mode: int
    product_code: int | None = None
    writes: tuple[SdoWrite, ...] = ()
    homing_method: int | None = 21
    soft_limits_m: tuple[float, float] = (-0.003, 1.238)
    max_speed_m_s: float = 0.25
    following_error_limit_m: float = 0.001

    def __post_init__(self) -> None:
        if not 1 <= self.node_id <= 127:
            raise ConfigError(f"{self.name}.node_id must be 1..127, got {self.node_id}")
        if self.mode not in (MODE_CSP, MODE_CST):
            raise ConfigError(f"{self.name}.mode must be 8 (CSP) or 10 (CST), got {self.mode}")
        low, high = self.soft_limits_m
        if not low < high:
            raise ConfigError(f"{self.name}.soft_limits_m must be (low, high), got {low, high}")
        for name in ("max_speed_m_s", "following_error_limit_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{self.name}.{name} must be > 0, got {getattr(self, name)}")


def default_main_axis() -> AxisConfig:
    """The main axis: CST under the position controller, 1235 mm stroke."""
    return AxisConfig(name="main", node_id=1, mode=MODE_CST, writes=default_main_writes())


def default_lift_axis() -> AxisConfig:
    """The lift axis: CSP with the drive's own loops, 700 mm stroke."""
    return AxisConfig(
        name="lift", node_id=2, mode=MODE_CSP, writes=default_lift_writes(), homing_method=19,
        soft_limits_m=(-0.003, 0.703), max_speed_m_s=0.6, following_error_limit_m=0.002,
    )


@dataclass(frozen=True)
class MachineCycleConfig:
    """The broaching cycle of DESIGN §1 around the main stroke.

    Attributes:
        lift_park_m: lift position between cycles (broach up), m.
        lift_down_m: lift position with the broach through the part, m.
        lift_retrieve_m: lift position after retrieving the broach, m.
        lift: motion limits of every lift move.
        engage_s: time for the pulling head to engage the broach.
        clamp_timeout_s: the clamp sensor must follow the valve within this time.
        clamp_sensor: wait for the clamp sensor (0x60FD bit 16 of the main drive); without
            it the clamp and unclamp steps only wait ``clamp_dwell_s``.
        clamp_dwell_s: time the clamp and unclamp steps take at least.
    """

    lift_park_m: float = 0.700
    lift_down_m: float = 0.0
    lift_retrieve_m: float = 0.350
    lift: MotionLimits = field(default_factory=lambda: MotionLimits(0.5, 2.0, 20.0))
    engage_s: float = 0.5
    clamp_timeout_s: float = 1.0
    clamp_sensor: bool = True
    clamp_dwell_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("engage_s", "clamp_timeout_s", "clamp_dwell_s"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"cycle.{name} must be >= 0 s, got {getattr(self, name)}")


@dataclass(frozen=True)
class SupervisionConfig:
    """Limits the firmware watches every cycle.

    Attributes:
        heartbeat_timeout_ms: a drive whose heartbeat is missing this long is lost.
        feedback_loss_cycles: consecutive cycles without a drive's TPDO1 that stop the machine.
        following_error_cycles: cycles above an axis's following-error limit that stop it.
        overspeed_cycles: cycles in a row above an axis's speed limit that stop it (the speed
            is a difference of two sampled positions: one sample's timing error alone must
            not; the drive's own over-speed fault still acts at once).
        torque_saturation_s: the main torque command saturated this long stops the machine.
        standstill_speed_m_s: below this an axis counts as stopped.
    """

    heartbeat_timeout_ms: int = 300
    feedback_loss_cycles: int = 10
    following_error_cycles: int = 5
    overspeed_cycles: int = 3
    torque_saturation_s: float = 0.3
    standstill_speed_m_s: float = 0.0005

    def __post_init__(self) -> None:
        for name in ("heartbeat_timeout_ms", "feedback_loss_cycles", "following_error_cycles",
                     "overspeed_cycles", "torque_saturation_s", "standstill_speed_m_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"supervision.{name} must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class FirmwareConfig:
    """Everything the firmware needs to bring the machine up and run its cycle.

    Attributes:
        period_ns: control and SYNC period.
        device_type: expected 0x1000 of every drive.
        vendor_id: expected 0x1018:1, None to accept any.
        boot_timeout_cycles: cycles to wait for a boot-up message or the first TPDO.
        sdo_timeout_cycles: cycles to wait for one SDO answer.
        enable_timeout_cycles: cycles for the CiA 402 enable sequence.
        homing_timeout_cycles: cycles for homing an axis.
        heartbeat_period_ms: the master's own heartbeat.
        telemetry: publish CTRL_STATUS / CTRL_ASMPID frames.
        drive_efficiency: gear and screw efficiency for the force estimate (0.95·0.9).
        moving_mass_kg: ram, tool and workpiece, for the force estimate.
        friction_torque_nm: the main motor's Coulomb friction, taken off the force estimate.
        main: the main axis.
        lift: the lift axis; None runs the main stroke alone (no lift, no clamp).
        stroke: the main stroke.
        cycle: the machine cycle around it.
        cycles: machine cycles to run after start-up (0 = until stopped).
        supervision: what is watched and when it stops the machine.
        controller: the main axis's position controller and the parameters of each one.
    """

    period_ns: int = 1_000_000
    device_type: int = DEVICE_TYPE_SERVO
    vendor_id: int | None = VENDOR_ID
    boot_timeout_cycles: int = 2000
    sdo_timeout_cycles: int = 100
    enable_timeout_cycles: int = 500
    homing_timeout_cycles: int = 30_000
    heartbeat_period_ms: int = 100
    telemetry: bool = True
    drive_efficiency: float = 0.855
    moving_mass_kg: float = 936.6
    friction_torque_nm: float = 1.5
    main: AxisConfig = field(default_factory=default_main_axis)
    lift: AxisConfig | None = field(default_factory=default_lift_axis)
    stroke: StrokeSpec = field(default_factory=StrokeSpec)
    cycle: MachineCycleConfig = field(default_factory=MachineCycleConfig)
    cycles: int = 1
    supervision: SupervisionConfig = field(default_factory=SupervisionConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)

    def __post_init__(self) -> None:
        if self.period_ns <= 0:
            raise ConfigError(f"period_ns must be > 0, got {self.period_ns}")
        for name in ("boot_timeout_cycles", "sdo_timeout_cycles", "enable_timeout_cycles",
                     "homing_timeout_cycles", "heartbeat_period_ms"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.cycles < 0:
            raise ConfigError(f"cycles must be >= 0, got {self.cycles}")
        if self.lift is not None and self.lift.node_id == self.main.node_id:
            raise ConfigError(f"lift.node_id {self.lift.node_id} is the main axis's node-ID")

    @property
    def asmpid(self) -> AsmpidParams:
        """ASMPID parameters of the main axis (``controller.asmpid``)."""
        return self.controller.asmpid

    @property
    def period_s(self) -> float:
        """Control period in seconds."""
        return self.period_ns / 1e9

    @property
    def axes(self) -> tuple[AxisConfig, ...]:
        """The configured axes, main first."""
        return (self.main,) if self.lift is None else (self.main, self.lift)


RPDO_COMM_FIRST, RPDO_COMM_LAST = 0x1400, 0x15FF
RPDO_DEADLINE_SUBINDEX = 5  # the RPDO's event timer: its deadline in a receiving drive


def with_rpdo_deadline(config: FirmwareConfig, deadline_ms: int) -> FirmwareConfig:
    """``config`` with every RPDO deadline it writes to the drives (0x1400..0x15FF:5) set to
    ``deadline_ms``; RPDOs it leaves unmonitored stay so."""
    if not 1 <= deadline_ms <= 0xFFFF:
        raise ConfigError(f"RPDO deadline must be 1..65535 ms, got {deadline_ms}")

    def axis(cfg: AxisConfig) -> AxisConfig:
        writes = tuple(
            replace(write, value=deadline_ms)
            if RPDO_COMM_FIRST <= write.index <= RPDO_COMM_LAST
            and write.subindex == RPDO_DEADLINE_SUBINDEX else write
            for write in cfg.writes)
        return replace(cfg, writes=writes)

    return replace(config, main=axis(config.main),
                   lift=None if config.lift is None else axis(config.lift))
