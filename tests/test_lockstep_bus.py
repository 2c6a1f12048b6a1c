"""The lockstep bus: plugin, broadcast, virtual timestamps, no copies, no hangs."""

from __future__ import annotations

import can
import pytest

from transports.lockstep import LockstepBus, LockstepError, channel_clock, free_channel


def _frame(cob_id: int = 0x181, data: bytes = b"\x01\x02") -> can.Message:
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=False)


def test_opened_by_name_through_the_plugin_mechanism(channel: str) -> None:
    with can.Bus(interface="lockstep", channel=channel) as bus:
        assert isinstance(bus, LockstepBus)


def test_frames_reach_every_other_bus_but_not_the_sender(channel: str) -> None:
    a, b, c = (LockstepBus(channel=channel) for _ in range(3))
    try:
        a.send(_frame())
        assert b.recv(0.0) is not None
        assert c.recv(0.0) is not None
        assert a.recv(0.0) is None
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_receive_own_messages(channel: str) -> None:
    with LockstepBus(channel=channel, receive_own_messages=True) as bus:
        bus.send(_frame())
        assert bus.recv(0.0) is not None


def test_frames_are_shared_not_copied_and_stamped_with_virtual_time(channel: str) -> None:
    with LockstepBus(channel=channel) as a, LockstepBus(channel=channel) as b:
        a.clock.advance_ns(2_500_000)
        sent = _frame()
        a.send(sent)
        received = b.recv(0.0)
        assert received is sent
        assert received.timestamp == pytest.approx(0.0025)
        assert received.channel == channel
        assert channel_clock(channel) is a.clock is b.clock


def test_order_is_kept_and_empty_queue_answers_at_once(channel: str) -> None:
    with LockstepBus(channel=channel) as a, LockstepBus(channel=channel) as b:
        for cob_id in range(0x180, 0x190):
            a.send(_frame(cob_id))
        received = [b.recv(0.0) for _ in range(16)]
        assert [m.arbitration_id for m in received if m] == list(range(0x180, 0x190))
        assert b.recv(0.0) is None
        assert b.recv(5.0) is None


def test_blocking_recv_on_empty_queue_raises_instead_of_hanging(channel: str) -> None:
    with LockstepBus(channel=channel) as bus, pytest.raises(LockstepError, match="blocking"):
        bus.recv()


def test_filters_apply(channel: str) -> None:
    with LockstepBus(channel=channel) as a, LockstepBus(
        channel=channel, can_filters=[{"can_id": 0x181, "can_mask": 0x7FF}]
    ) as b:
        a.send(_frame(0x182))
        a.send(_frame(0x181))
        got = b.recv(0.0)
        assert got is not None and got.arbitration_id == 0x181
        assert b.recv(0.0) is None


def test_a_receiver_that_never_reads_drops_and_counts(channel: str) -> None:
    with LockstepBus(channel=channel) as a, LockstepBus(channel=channel, max_queue_frames=3) as b:
        for _ in range(5):
            a.send(_frame())
        assert b.pending == 3
        assert b.frames_dropped == 2


def test_channel_disappears_with_its_last_bus(channel: str) -> None:
    bus = LockstepBus(channel=channel)
    bus.shutdown()
    bus.shutdown()
    with pytest.raises(LockstepError, match=channel):
        channel_clock(channel)
    with pytest.raises(can.CanOperationError):
        bus.send(_frame())


def test_bad_channel_is_refused() -> None:
    with pytest.raises(ValueError, match="non-empty string"):
        LockstepBus(channel="")


def test_free_channel_names_are_reproducible(channel: str) -> None:
    assert free_channel(channel) == channel
    with LockstepBus(channel=channel), LockstepBus(channel=f"{channel}-2"):
        assert free_channel(channel) == f"{channel}-3"
    assert free_channel(channel) == channel
