"""The firmware's error root, and its tree::

    FirmwareError      root of every error the controller firmware raises
     ├── ConfigError   a configuration value is missing, of the wrong type or out of range
     └── BootError     a drive could not be brought up (missing node, wrong identity, SDO abort)
"""


class FirmwareError(Exception):
    """Root of every error the controller firmware raises."""


class ConfigError(FirmwareError):
    """A configuration value is missing, of the wrong type or out of range."""


class BootError(FirmwareError):
    """A drive could not be brought up (missing node, wrong identity, SDO abort)."""
