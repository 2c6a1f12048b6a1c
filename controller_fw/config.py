"""Firmware configuration: the bus, the drives it expects and what it writes to them."""

from __future__ import annotations

from dataclasses import dataclass, field

from controller_fw.control.asmpid import AsmpidParams
from controller_fw.errors import ConfigError
from controller_fw.trajectory import StrokeSpec

DEVICE_TYPE_SERVO = 0x00020192
VENDOR_ID = 0x42524348


@dataclass(frozen=True)
class SdoWrite:
    """One object the master writes during configuration, DCF style."""

    index: int
    subindex: int
    value: int
    size: int


def default_main_writes() -> tuple[SdoWrite, ...]:
    """Configuration of the main drive: CST, limits, cycle period, heartbeats, quick stop."""
    return (
        SdoWrite(0x6060, 0, 10, 1),  # modes of operation: cyclic synchronous torque
        SdoWrite(0x1006, 0, 1000, 4),  # communication cycle period, µs
        SdoWrite(0x1017, 0, 100, 2),  # producer heartbeat, ms
        SdoWrite(0x1016, 1, (0x7F << 16) | 200, 4),  # consume the master's heartbeat, 200 ms
        SdoWrite(0x605A, 0, 2, 2),  # quick stop: quick-stop ramp, then switch on disabled
        SdoWrite(0x6085, 0, 200_000_000, 4),  # quick-stop deceleration, inc/s² (1 m/s² ram)
    )


@dataclass(frozen=True)
class FirmwareConfig:
    """Everything the firmware needs to run the main-axis stroke.

    Attributes:
        period_ns: control and SYNC period.
        main_node_id: node-ID of the main drive.
        device_type: expected 0x1000 of every drive.
        vendor_id: expected 0x1018:1, None to accept any.
        main_product_code: expected 0x1018:2 of the main drive, None to accept any.
        boot_timeout_cycles: cycles to wait for a boot-up message.
        sdo_timeout_cycles: cycles to wait for one SDO answer.
        enable_timeout_cycles: cycles for the CiA 402 enable sequence.
        feedback_loss_cycles: consecutive cycles without TPDO1 that stop the machine.
        main_writes: SDO configuration of the main drive.
        stroke: the stroke to run.
        asmpid: ASMPID parameters of the main axis.
        heartbeat_period_ms: the master's own heartbeat.
        telemetry: publish CTRL_STATUS / CTRL_ASMPID frames.
        drive_efficiency: gear and screw efficiency for the force estimate (0.95·0.9).
        moving_mass_kg: ram, tool and workpiece, for the force estimate.
    """

    period_ns: int = 1_000_000
    main_node_id: int = 1
    device_type: int = DEVICE_TYPE_SERVO
    vendor_id: int | None = VENDOR_ID
    main_product_code: int | None = None
    boot_timeout_cycles: int = 2000
    sdo_timeout_cycles: int = 100
    enable_timeout_cycles: int = 500
    feedback_loss_cycles: int = 10
    main_writes: tuple[SdoWrite, ...] = field(default_factory=default_main_writes)
    stroke: StrokeSpec = field(default_factory=StrokeSpec)
    asmpid: AsmpidParams = field(default_factory=AsmpidParams)
    heartbeat_period_ms: int = 100
    telemetry: bool = True
    drive_efficiency: float = 0.855
    moving_mass_kg: float = 936.6

    def __post_init__(self) -> None:
        if self.period_ns <= 0:
            raise ConfigError(f"period_ns must be > 0, got {self.period_ns}")
        if not 1 <= self.main_node_id <= 127:
            raise ConfigError(f"main_node_id must be 1..127, got {self.main_node_id}")
        for name in ("boot_timeout_cycles", "sdo_timeout_cycles", "enable_timeout_cycles",
                     "feedback_loss_cycles", "heartbeat_period_ms"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")

    @property
    def period_s(self) -> float:
        """Control period in seconds."""
        return self.period_ns / 1e9
