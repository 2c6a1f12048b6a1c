"""Meaning of emergency error codes (CiA 301 table 21, CiA 402 annex) and of the error register.

Part of the bus contract: the firmware, the dashboard and the tools name codes from here.
"""

from __future__ import annotations

from typing import Final

#: Error codes of CiA 301 and the CiA 402 drive profile, and the emulated drive's own.
EMCY_MEANINGS: Final[dict[int, str]] = {
    0x0000: "error reset or no error",
    0x1000: "generic error",
    0x2000: "current",
    0x2100: "current, device input side",
    0x2200: "current inside the device",
    0x2300: "current, device output side",
    0x2310: "continuous over-current (I²t)",
    0x2320: "short circuit / earth leakage",
    0x2330: "earth leakage",
    0x2340: "short circuit",
    0x3000: "voltage",
    0x3100: "mains voltage",
    0x3200: "voltage inside the device",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x3300: "output voltage",
    0x4000: "temperature",
    0x4100: "ambient temperature",
    0x4200: "device temperature",
    0x4210: "excess temperature device",
    0x4300: "drive temperature",
    0x4310: "excess temperature drive",
    0x4400: "supply temperature",
    0x5000: "device hardware",
    0x5400: "power section",
    0x6000: "device software",
    0x6100: "internal software",
    0x6200: "user software",
    0x6300: "data set",
    0x6320: "parameter error",
    0x7000: "additional modules",
    0x7100: "power",
    0x7120: "motor",
    0x7121: "motor blocked",
    0x7300: "sensor",
    0x7305: "incremental sensor 1 fault",
    0x7500: "communication",
    0x8000: "monitoring",
    0x8100: "communication",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "life guard or heartbeat error",
    0x8140: "recovered from bus off",
    0x8150: "CAN-ID collision",
    0x8200: "protocol error",
    0x8210: "PDO not processed due to length error",
    0x8220: "PDO length exceeded",
    0x8240: "unexpected SYNC data length",
    0x8250: "RPDO timeout",
    0x8300: "torque control",
    0x8311: "excess torque",
    0x8400: "velocity control (over-speed)",
    0x8500: "position control",
    0x8600: "positioning control",
    0x8611: "following error",
    0x8612: "reference limit",
    0x8700: "sync controller",
    0x9000: "external error",
    0xF000: "additional functions",
    0xFF00: "device specific",
    0xFF01: "end stop hit (device specific)",
}

#: Error register 0x1001 bits (CiA 301).
ERROR_REGISTER_BITS: Final = (
    (0x01, "generic"),
    (0x02, "current"),
    (0x04, "voltage"),
    (0x08, "temperature"),
    (0x10, "communication"),
    (0x20, "profile"),
    (0x80, "manufacturer"),
)


def emcy_meaning(code: int) -> str:
    """What an error code means: its own entry, else its class (``"monitoring (0x8FFF)"``)."""
    meaning = EMCY_MEANINGS.get(code)
    if meaning is not None:
        return meaning
    for mask in (0xFFF0, 0xFF00, 0xF000):
        meaning = EMCY_MEANINGS.get(code & mask)
        if meaning is not None:
            return f"{meaning} (0x{code:04X})"
    return f"unknown error code 0x{code:04X}"


def error_register_text(register: int) -> str:
    """The set bits of an error register, comma-separated; ``"none"`` if it is 0."""
    names = [name for bit, name in ERROR_REGISTER_BITS if register & bit]
    return ", ".join(names) or "none"
