"""Digital inputs (0x60FD) and outputs (0x60FE) of the drive, and the machine devices on them.

Inputs: bit 0 negative limit switch, bit 1 positive limit switch, bit 2 home switch (from the
load position and the switch positions of the configuration), bit 16 workpiece-clamp sensor.
Outputs (0x60FE:1, gated by the bit mask 0x60FE:2): bit 0 "set brake" (the master can apply
the brake, never release it; the drive's own brake command is ORed in), bit 16 clamp valve.
The clamp sensor follows the valve after the configured delay.
"""

from __future__ import annotations

from collections.abc import Callable

from drive_emulator.config import DriveConfig
from drive_emulator.plant import AxisModel

DI_NEGATIVE_LIMIT = 1 << 0
DI_POSITIVE_LIMIT = 1 << 1
DI_HOME_SWITCH = 1 << 2
DI_CLAMP_CLOSED = 1 << 16
DO_SET_BRAKE = 1 << 0
DO_CLAMP_VALVE = 1 << 16


class DigitalIo:
    """Switches, brake output and workpiece clamp of one drive.

    Args:
        config: switch positions and the clamp delay.
        model: the plant (for the load position).
        now_ns: the drive's clock.
        brake_command: the drive's own brake command (True: apply).
    """

    def __init__(self, config: DriveConfig, model: AxisModel, now_ns: Callable[[], int],
                 brake_command: Callable[[], bool]) -> None:
        self._model = model
        self._now_ns = now_ns
        self._brake_command = brake_command
        self._negative_m = config.negative_limit_switch_m
        self._positive_m = config.positive_limit_switch_m
        self._home_m = config.home_switch_m
        self._home_above = config.home_switch_active_above
        self._clamp_delay_ns = config.clamp_delay_ms * 1_000_000
        self.reset()

    def reset(self) -> None:
        """Power-on: outputs off, clamp open."""
        self.requested = 0
        self.mask = DO_SET_BRAKE | DO_CLAMP_VALVE
        self.brake_forced = False  # the master applies the brake through 0x60FE:1 bit 0
        self._valve = False
        self._sensor = False
        self._valve_changed_ns = -(1 << 62)

    # ----------------------------------------------------------------------------- inputs
    def negative_limit(self) -> bool:
        """The negative limit switch is on."""
        return self._model.position_m <= self._negative_m

    def positive_limit(self) -> bool:
        """The positive limit switch is on."""
        return self._model.position_m >= self._positive_m

    def home_switch(self) -> bool:
        """The home switch is on."""
        position_m = self._model.position_m
        return position_m > self._home_m if self._home_above else position_m < self._home_m

    def clamp_closed(self) -> bool:
        """The workpiece-clamp sensor reports the clamp closed."""
        if self._now_ns() - self._valve_changed_ns >= self._clamp_delay_ns:
            self._sensor = self._valve
        return self._sensor

    def inputs(self) -> int:
        """0x60FD."""
        position_m = self._model.position_m
        bits = 0
        if position_m <= self._negative_m:
            bits |= DI_NEGATIVE_LIMIT
        if position_m >= self._positive_m:
            bits |= DI_POSITIVE_LIMIT
        if self.home_switch():
            bits |= DI_HOME_SWITCH
        if self.clamp_closed():
            bits |= DI_CLAMP_CLOSED
        return bits

    # ---------------------------------------------------------------------------- outputs
    def write_outputs(self, requested: int) -> None:
        """The master's 0x60FE:1 (through SDO or RPDO)."""
        self.requested = requested & 0xFFFF_FFFF
        self.brake_forced = bool(self.requested & self.mask & DO_SET_BRAKE)
        valve = bool(self.requested & self.mask & DO_CLAMP_VALVE)
        if valve != self._valve:
            self.clamp_closed()  # settle the sensor on the old valve state first
            self._valve = valve
            self._valve_changed_ns = self._now_ns()

    def write_mask(self, mask: int) -> None:
        """0x60FE:2: the outputs the master may drive."""
        self.mask = mask & 0xFFFF_FFFF
        self.write_outputs(self.requested)

    def outputs(self) -> int:
        """0x60FE:1 as the outputs are: brake (drive or master) and clamp valve."""
        bits = DO_CLAMP_VALVE if self._valve else 0
        if self._brake_command() or self.brake_forced:
            bits |= DO_SET_BRAKE
        return bits | (self.requested & ~(DO_SET_BRAKE | DO_CLAMP_VALVE) & self.mask)
