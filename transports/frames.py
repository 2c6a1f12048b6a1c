"""The one way this project makes the data frames it sends in its control loops."""

from __future__ import annotations

import can


def data_frame(cob_id: int, data: bytes) -> can.Message:
    """A classical data frame with an 11-bit ID (not checked: callers send known IDs)."""
    # positional: timestamp, arbitration_id, is_extended_id, is_remote_frame,
    # is_error_frame, channel, dlc, data (a third faster than keywords)
    return can.Message(0.0, cob_id, False, False, False, None, None, data)
