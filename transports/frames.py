"""The one way this project makes the data frames it sends in its control loops."""

from __future__ import annotations

from typing import Final

import can

MESSAGE_SLOTS: Final = frozenset({
    "__weakref__", "arbitration_id", "bitrate_switch", "channel", "data", "dlc",
    "error_state_indicator", "is_error_frame", "is_extended_id", "is_fd", "is_remote_frame",
    "is_rx", "timestamp"})
"""The attributes of python-can's :class:`can.Message` that :func:`data_frame` sets itself."""
SLOTS_KNOWN: Final = frozenset(can.Message.__slots__) == MESSAGE_SLOTS
"""This python-can's Message has just those attributes: :func:`data_frame` fills them in
directly, without the constructor's handling of every argument; with any other it calls the
constructor."""

_new = object.__new__


def data_frame(cob_id: int, data: bytes | bytearray) -> can.Message:
    """A classical data frame with an 11-bit ID (not checked: callers send known IDs): the
    same message, attribute for attribute, as ``can.Message(arbitration_id=cob_id,
    is_extended_id=False, data=data)``."""
    if not SLOTS_KNOWN:
        # positional: timestamp, arbitration_id, is_extended_id, is_remote_frame,
        # is_error_frame, channel, dlc, data (a third faster than keywords)
        return can.Message(0.0, cob_id, False, False, False, None, None, data)
    msg: can.Message = _new(can.Message)
    msg.timestamp = 0.0
    msg.arbitration_id = cob_id
    msg.is_extended_id = False
    msg.is_remote_frame = False
    msg.is_error_frame = False
    msg.channel = None
    msg.is_fd = False
    msg.is_rx = True
    msg.bitrate_switch = False
    msg.error_state_indicator = False
    msg.data = payload = data if type(data) is bytearray else bytearray(data)  # as __init__
    msg.dlc = len(payload)
    return msg


def is_classical_data_frame(msg: can.Message) -> bool:
    """An 11-bit classical data frame: the only kind a CANopen node takes (error, remote,
    29-bit and CAN FD frames are not CANopen messages, whatever their ID)."""
    return not (msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd)
