"""The one way this project makes the data frames it sends in its control loops."""

from __future__ import annotations

import can


def data_frame(cob_id: int, data: bytes) -> can.Message:
    """A classical data frame with an 11-bit ID (not checked: callers send known IDs)."""
    # positional: timestamp, arbitration_id, is_extended_id, is_remote_frame,
    # is_error_frame, channel, dlc, data (a third faster than keywords)
    return can.Message(0.0, cob_id, False, False, False, None, None, data)


def is_classical_data_frame(msg: can.Message) -> bool:
    """An 11-bit classical data frame: the only kind a CANopen node takes (error, remote,
    29-bit and CAN FD frames are not CANopen messages, whatever their ID)."""
    return not (msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd)
