"""The power stage and the holding brake, with the brake's release and engage delays.

On enable the power stage switches on and holds the axis while the brake opens; the drive
follows its command only after the release delay. On disable the brake is commanded at once
and the power stage keeps holding the axis with torque for the engage delay, then switches off.
The plant's brake acts while the stage is off or still releasing; the brake output (0x60FE:1
bit 0, "set brake") is on while the stage is off or engaging.
"""

from __future__ import annotations

from enum import Enum


class Stage(Enum):
    """Where the power stage and brake are."""

    OFF = "off"
    RELEASING = "releasing"
    ON = "on"
    ENGAGING = "engaging"


class PowerStage:
    """Power stage on/off sequencing around the holding brake.

    Args:
        release_delay_ns: hold time after enable before the command is followed.
        engage_delay_ns: hold time after the brake command before the stage switches off.
    """

    def __init__(self, release_delay_ns: int, engage_delay_ns: int) -> None:
        self.release_delay_ns = release_delay_ns
        self.engage_delay_ns = engage_delay_ns
        self.stage = Stage.OFF
        self.since_ns = 0
        self.brake_applied = True
        self.brake_command = True

    def off(self) -> None:
        """Switch off at once (reset): brake applied."""
        self._enter(Stage.OFF, 0)

    def update(self, want_power: bool, now_ns: int) -> Stage:
        """Advance the sequence for one cycle; return the stage."""
        stage = self.stage
        if stage is Stage.ON:
            if not want_power:
                self._enter(Stage.ENGAGING, now_ns)
        elif stage is Stage.OFF:
            if want_power:
                self._enter(Stage.RELEASING, now_ns)
        elif stage is Stage.RELEASING:
            if not want_power:
                self._enter(Stage.ENGAGING, now_ns)
            elif now_ns - self.since_ns >= self.release_delay_ns:
                self._enter(Stage.ON, now_ns)
        elif now_ns - self.since_ns >= self.engage_delay_ns:  # ENGAGING
            self._enter(Stage.OFF, now_ns)
        return self.stage

    def _enter(self, stage: Stage, now_ns: int) -> None:
        self.stage = stage
        self.since_ns = now_ns
        self.brake_applied = stage is Stage.OFF or stage is Stage.RELEASING
        self.brake_command = stage is Stage.OFF or stage is Stage.ENGAGING

    @property
    def energised(self) -> bool:
        """The motor produces torque."""
        return self.stage is not Stage.OFF

    @property
    def follows(self) -> bool:
        """The drive follows its command (brake open, not disabling)."""
        return self.stage is Stage.ON
