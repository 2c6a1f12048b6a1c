"""The frames of a run, kept as (timestamp, ID, data), and their comparison frame by frame:
how the lean paths' tests prove them equal to the reference paths."""

from __future__ import annotations

import can

Frame = tuple[float, int, bytes]


class FrameLog(can.Listener):
    """Every frame it is given, as (timestamp, arbitration ID, data)."""

    def __init__(self) -> None:
        self.frames: list[Frame] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))


def assert_same_frames(lean: list[Frame], reference: list[Frame]) -> None:
    """The two runs put the same frames on the bus: the first that differs is named, then a
    difference in length."""
    for index, (a, b) in enumerate(zip(lean, reference, strict=False)):
        assert a == b, f"frame {index}: lean {a} vs reference {b}"
    assert len(lean) == len(reference)
