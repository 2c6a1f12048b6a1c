"""The emulator's error root."""


class EmulatorError(Exception):
    """Root of every error the drive emulator raises."""


class DriveConfigError(EmulatorError):
    """A drive configuration value is wrong; the message names it."""


class FaultConfigError(EmulatorError):
    """A fault description is wrong; the message names the fault and the key."""
