"""Error handling of the drive: EMCY producer, error register, error history (CiA 301/402).

Every error the drive detects is *raised* here with its CiA code. It is sent once as an EMCY
frame (code, error register 0x1001, five zero bytes), pushed into the pre-defined error field
0x1003 (newest at sub-index 1) and kept *active* until it goes away:

* a warning (``latch=False``) goes away when its cause does (:meth:`ErrorHandler.cause_gone`);
* a fault (``latch=True``) also needs a fault reset, which succeeds only once every latched
  cause is gone (:meth:`ErrorHandler.reset`); 0x603F holds the latest fault's code until then.

Whenever an error goes away, an EMCY with code 0x0000 and the remaining error register follows.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

from dbc.cia301 import SdoAbortCode
from drive_emulator.objects import (
    ObjectStore,
    SdoAbort,
    Value,
    as_int,
)

# Error register bits (0x1001).
ERR_REG_GENERIC, ERR_REG_CURRENT, ERR_REG_VOLTAGE, ERR_REG_TEMPERATURE = 0x01, 0x02, 0x04, 0x08
ERR_REG_COMMUNICATION, ERR_REG_PROFILE, ERR_REG_MANUFACTURER = 0x10, 0x20, 0x80

EMCY_ERROR_RESET: Final = 0x0000
EMCY_I2T: Final = 0x2310
EMCY_MOTOR_BLOCKED: Final = 0x7121
EMCY_ENCODER: Final = 0x7305
EMCY_CAN_ERROR_PASSIVE: Final = 0x8120
EMCY_HEARTBEAT: Final = 0x8130
EMCY_BUS_OFF_RECOVERED: Final = 0x8140
EMCY_PDO_LENGTH: Final = 0x8210
EMCY_SYNC_LENGTH: Final = 0x8240
EMCY_RPDO_TIMEOUT: Final = 0x8250
EMCY_OVERSPEED: Final = 0x8400
EMCY_FOLLOWING_ERROR: Final = 0x8611
EMCY_SYNC_LOST: Final = 0x8700

ERROR_CODES: dict[int, tuple[str, int]] = {
    EMCY_ERROR_RESET: ("error reset or no error", 0),
    EMCY_I2T: ("continuous over-current (I²t)", ERR_REG_CURRENT),
    0x4310: ("excess temperature drive", ERR_REG_TEMPERATURE),
    EMCY_MOTOR_BLOCKED: ("motor blocked", ERR_REG_CURRENT),
    EMCY_ENCODER: ("incremental sensor 1 fault", ERR_REG_MANUFACTURER),
    EMCY_CAN_ERROR_PASSIVE: ("CAN in error passive mode", ERR_REG_COMMUNICATION),
    EMCY_HEARTBEAT: ("heartbeat of the NMT master lost", ERR_REG_COMMUNICATION),
    EMCY_BUS_OFF_RECOVERED: ("recovered from bus off", ERR_REG_COMMUNICATION),
    EMCY_PDO_LENGTH: ("PDO not processed due to length error", ERR_REG_COMMUNICATION),
    EMCY_SYNC_LENGTH: ("unexpected SYNC data length", ERR_REG_COMMUNICATION),
    EMCY_RPDO_TIMEOUT: ("RPDO timeout", ERR_REG_COMMUNICATION),
    EMCY_OVERSPEED: ("over-speed", ERR_REG_PROFILE),
    EMCY_FOLLOWING_ERROR: ("following error", ERR_REG_PROFILE),
    EMCY_SYNC_LOST: ("sync controller: SYNC lost", ERR_REG_COMMUNICATION),
    0xFF01: ("end stop hit", ERR_REG_MANUFACTURER),
}
"""Every code the drive raises: meaning and the error-register bit it sets besides bit 0."""

HISTORY_DEPTH = 8
_EMCY = struct.Struct("<HB5x")


@dataclass
class ActiveError:
    """One error that has not gone away yet."""

    code: int
    reason: str
    latched: bool
    present: bool = True


class ErrorHandler:
    """The drive's errors: what is active, 0x1001, 0x1003, 0x603F and the EMCY frames.

    Args:
        store: the object store holding 0x1003.
        send: sends one EMCY payload (the drive decides whether it may transmit).
        now_ns: the drive's clock.
    """

    def __init__(self, store: ObjectStore, send: Callable[[bytes], None],
                 now_ns: Callable[[], int]) -> None:
        self.store = store
        self._send = send
        self._now_ns = now_ns
        self.active: dict[int, ActiveError] = {}
        self.error_code = 0
        self.register = 0
        self.log: list[tuple[int, int]] = []
        store.writers[(0x1003, 0)] = self._write_history_count

    # ------------------------------------------------------------------------------ raise
    def raise_error(self, code: int, reason: str, latch: bool, present: bool = True,
                    emit: bool = True) -> bool:
        """Raise ``code``; False when it is already active (nothing is sent again).

        Args:
            code: CiA 301/402 error code.
            reason: what happened, for logs and tests.
            latch: a fault (kept until reset) rather than a warning.
            present: the cause persists (False for one-off events such as a following error
                that triggered its fault reaction).
            emit: send the EMCY now (False while the drive cannot transmit).
        """
        entry = self.active.get(code)
        if entry is not None:
            entry.present = entry.present or present
            entry.latched = entry.latched or latch
            return False
        self.active[code] = ActiveError(code, reason, latch, present)
        if latch:
            self.error_code = code
        self._update_register()
        self._push_history(code)
        if emit:
            self.emit(code)
        return True

    def cause_gone(self, code: int) -> None:
        """The cause of ``code`` disappeared; a warning clears, a fault awaits its reset."""
        entry = self.active.get(code)
        if entry is None or not entry.present:
            return
        entry.present = False
        if not entry.latched:
            del self.active[code]
            self._update_register()
            self.emit(EMCY_ERROR_RESET)

    def is_present(self, code: int) -> bool:
        """``code`` is active and its cause persists."""
        entry = self.active.get(code)
        return entry is not None and entry.present

    # ------------------------------------------------------------------------------ reset
    def reset_allowed(self) -> bool:
        """A fault reset may succeed: no latched error's cause persists."""
        return not any(e.latched and e.present for e in self.active.values())

    def reset(self) -> bool:
        """Fault reset: clear the latched errors whose causes are gone; False if one persists."""
        if not self.reset_allowed():
            return False
        cleared = [code for code, e in self.active.items() if e.latched]
        for code in cleared:
            del self.active[code]
        self.error_code = 0
        if cleared:
            self._update_register()
            self.emit(EMCY_ERROR_RESET)
        return True

    def clear_all(self) -> None:
        """Power-on state: nothing active, nothing sent."""
        self.active.clear()
        self.error_code = 0
        self.register = 0

    # ---------------------------------------------------------------------------- history
    def _push_history(self, code: int) -> None:
        store = self.store
        count = as_int(store.values[(0x1003, 0)])
        for sub in range(min(count, HISTORY_DEPTH - 1), 0, -1):
            store.values[(0x1003, sub + 1)] = store.values[(0x1003, sub)]
        store.values[(0x1003, 1)] = code
        store.values[(0x1003, 0)] = min(count + 1, HISTORY_DEPTH)

    def _write_history_count(self, value: Value) -> None:
        if value != 0:
            raise SdoAbort(SdoAbortCode.VALUE_RANGE, "0x1003:0 accepts only 0 (clear the history)")
        for sub in range(1, HISTORY_DEPTH + 1):
            self.store.values[(0x1003, sub)] = 0

    # ------------------------------------------------------------------------------- EMCY
    def _update_register(self) -> None:
        register = 0
        for code in self.active:
            register |= ERR_REG_GENERIC | ERROR_CODES.get(code, ("", 0))[1]
        self.register = register

    def emit(self, code: int) -> None:
        """Send the EMCY of ``code`` with the present error register, and log it."""
        self.log.append((self._now_ns(), code))
        self._send(_EMCY.pack(code, self.register))
