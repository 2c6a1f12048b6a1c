"""The objects a machine description may map into PDOs, by name.

A PDO of the machine description lists objects by these names (``"statusword"``,
``"position_actual"``); the codec's NamedTuple of that frame has fields of the same names, so
the firmware reads ``feedback.position_actual``. An object outside this table is written as
``"0xIIII:SS/bits"`` (signed unless ``u`` follows the bits: ``"0x2100:00/8u"``) and gets the
field and signal name ``obj_iiii_ss`` (lower-case hex).

``quantity`` says how a value converts to SI through the axis's factor group: ``position``
(increments to m), ``velocity`` (increments/s to m/s), ``torque`` (per-mille of rated torque to
N·m), or None.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Final, Literal

from dbc.errors import ContractError

__all__ = ["OBJECTS", "CanObject", "Quantity", "object_by_name", "object_for"]

Quantity = Literal["position", "velocity", "torque"]


@dataclass(frozen=True)
class CanObject:
    """One mappable object.

    Attributes:
        name: field name in decoded frames and in the machine description.
        index: object index.
        subindex: object sub-index.
        bits: size in the PDO.
        signed: a signed integer.
        signal: the DBC signal name.
        unit: the DBC unit (drive units).
        quantity: SI conversion through the factor group, or None.
        comment: what the object is, for the DBC's comments.
        choices: named values, for the DBC's value tables.
    """

    name: str
    index: int
    subindex: int
    bits: int
    signed: bool
    signal: str
    unit: str
    quantity: Quantity | None
    comment: str
    choices: tuple[tuple[int, str], ...] = ()

    @property
    def entry(self) -> int:
        """The PDO mapping entry (index << 16 | subindex << 8 | bits)."""
        return self.index << 16 | self.subindex << 8 | self.bits

    @property
    def key(self) -> str:
        """``0x6064:00``."""
        return f"0x{self.index:04X}:{self.subindex:02X}"


_MODES: Final = ((-1, "none"), (1, "profile_position"), (3, "profile_velocity"),
                 (4, "profile_torque"), (6, "homing"), (8, "csp"), (9, "csv"), (10, "cst"))

OBJECTS: Final[tuple[CanObject, ...]] = (
    CanObject("controlword", 0x6040, 0, 16, False, "Controlword", "bitfield", None,
              "controlword (CiA 402 state machine)"),
    CanObject("statusword", 0x6041, 0, 16, False, "Statusword", "bitfield", None,
              "statusword (CiA 402 state machine)"),
    CanObject("modes_of_operation", 0x6060, 0, 8, True, "ModesOfOperation", "mode", None,
              "modes of operation", _MODES),
    CanObject("modes_display", 0x6061, 0, 8, True, "ModesDisplay", "mode", None,
              "modes of operation display", _MODES),
    CanObject("position_actual", 0x6064, 0, 32, True, "PositionActual", "inc", "position",
              "position actual value"),
    CanObject("velocity_actual", 0x606C, 0, 32, True, "VelocityActual", "inc/s", "velocity",
              "velocity actual value"),
    CanObject("target_torque", 0x6071, 0, 16, True, "TargetTorque", "permille", "torque",
              "target torque (CST), per-mille of the rated torque 0x6076"),
    CanObject("torque_actual", 0x6077, 0, 16, True, "TorqueActual", "permille", "torque",
              "torque actual value, per-mille of the rated torque 0x6076"),
    CanObject("target_position", 0x607A, 0, 32, True, "TargetPosition", "inc", "position",
              "target position (CSP)"),
    CanObject("following_error_actual", 0x60F4, 0, 32, True, "FollowingErrorActual", "inc",
              "position", "following error actual value"),
    CanObject("digital_inputs", 0x60FD, 0, 32, False, "DigitalInputs", "bitfield", None,
              "digital inputs: bit0 negative limit switch, bit1 positive limit switch, "
              "bit2 home switch, bit3 interlock, bits 16-31 manufacturer-specific"),
    CanObject("digital_outputs", 0x60FE, 1, 32, False, "DigitalOutputs", "bitfield", None,
              "digital outputs, physical outputs (gated by the bit mask 0x60FE:02)"),
    CanObject("target_velocity", 0x60FF, 0, 32, True, "TargetVelocity", "inc/s", "velocity",
              "target velocity (CSV)"),
    CanObject("error_code", 0x603F, 0, 16, False, "ErrorCode", "code", None,
              "error code of the last drive error (CiA 402)"),
    CanObject("thermal_load", 0x2100, 0, 8, False, "ThermalLoad", "%", None,
              "motor I2t load in percent of the I2t limit (manufacturer object of the "
              "emulated drive)"),
)
"""Every object the firmware and the tools know by name."""

_BY_NAME: Final = {obj.name: obj for obj in OBJECTS}
_BY_KEY: Final = {(obj.index, obj.subindex): obj for obj in OBJECTS}
_RAW = re.compile(r"^0x([0-9A-Fa-f]{4}):([0-9A-Fa-f]{2})/(8|16|32)(u?)$")


def object_by_name(name: str) -> CanObject:
    """The object ``name`` (a table name or ``"0xIIII:SS/bits"``).

    Raises:
        ContractError: neither a known name nor a raw entry.
    """
    found = _BY_NAME.get(name)
    if found is not None:
        return found
    match = _RAW.match(name)
    if match is None:
        known = ", ".join(_BY_NAME)
        raise ContractError(f"unknown object {name!r}: one of {known}, or \"0xIIII:SS/bits\"")
    index, subindex, bits = int(match.group(1), 16), int(match.group(2), 16), int(match.group(3))
    known_object = _BY_KEY.get((index, subindex))
    if known_object is not None and known_object.bits == bits:
        return known_object
    field = f"obj_{index:04x}_{subindex:02x}"  # the codec's field name of this signal too
    return CanObject(field, index, subindex, bits, not match.group(4), field, "raw", None,
                     f"object 0x{index:04X}:{subindex:02X} (no known meaning)")


def object_for(index: int, subindex: int) -> CanObject | None:
    """The known object at ``index:subindex``, or None."""
    return _BY_KEY.get((index, subindex))
