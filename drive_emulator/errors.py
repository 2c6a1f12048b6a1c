"""The emulator's error root, and its tree::

    EmulatorError                 root of every error the drive emulator raises
     ├── DriveConfigError         a drive configuration value is wrong (drive_emulator.config)
     ├── FaultConfigError         a fault description is wrong (drive_emulator.fault_plan)
     ├── SdoAbort                 an SDO request refused with a CiA 301 abort code
     │                            (drive_emulator.objects; answered on the bus, never escapes)
     └── PlantError               the plant's errors (drive_emulator.plant.params)
          └── PlantParameterError, ValueError   a plant parameter or argument is invalid
"""


class EmulatorError(Exception):
    """Root of every error the drive emulator raises."""


class DriveConfigError(EmulatorError):
    """A drive configuration value is wrong; the message names it."""


class FaultConfigError(EmulatorError):
    """A fault description is wrong; the message names the fault and the key."""
