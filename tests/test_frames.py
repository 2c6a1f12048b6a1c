"""The frames the control loops send: the same messages python-can's constructor gives."""

from __future__ import annotations

import can
import pytest

import transports.frames as frames_module
from transports.frames import MESSAGE_SLOTS, data_frame

PAYLOADS = [b"", b"\x01", bytes(range(8)), bytearray(b"\xff\x00\x7f")]


def _attributes(msg: can.Message) -> dict[str, object]:
    return {name: getattr(msg, name) for name in MESSAGE_SLOTS if name != "__weakref__"}


@pytest.mark.parametrize("slots_known", [True, False])
@pytest.mark.parametrize("data", PAYLOADS)
def test_a_data_frame_is_the_message_the_constructor_builds(
        monkeypatch: pytest.MonkeyPatch, slots_known: bool, data: bytes) -> None:
    monkeypatch.setattr(frames_module, "SLOTS_KNOWN", slots_known)
    msg = data_frame(0x181, data)
    reference = can.Message(arbitration_id=0x181, is_extended_id=False, data=data)
    assert type(msg) is can.Message
    assert _attributes(msg) == _attributes(reference)
    assert type(msg.data) is bytearray
    assert (msg.data is data) is (reference.data is data)  # bytes copied, a bytearray kept
    assert msg.equals(reference)
    assert str(msg) == str(reference)


def test_this_python_can_message_has_the_slots_data_frame_fills_in() -> None:
    """Else every frame would go through the constructor (correct, slower): a new python-can
    that adds an attribute needs MESSAGE_SLOTS updated, with data_frame setting it."""
    assert frozenset(can.Message.__slots__) == MESSAGE_SLOTS
    assert frames_module.SLOTS_KNOWN
