"""The firmware's error root."""


class FirmwareError(Exception):
    """Root of every error the controller firmware raises."""


class ConfigError(FirmwareError):
    """A configuration value is missing, of the wrong type or out of range."""


class BootError(FirmwareError):
    """A drive could not be brought up (missing node, wrong identity, SDO abort)."""
