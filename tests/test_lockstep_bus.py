"""The lockstep bus: plugin, broadcast, virtual timestamps, no copies, no hangs."""

from __future__ import annotations

from typing import Any

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transports.errors import LockstepError
from transports.lockstep import LockstepBus, channel_clock, free_channel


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


_FILTER = st.fixed_dictionaries(
    {"can_id": st.integers(0, 0x1FFF_FFFF),
     "can_mask": st.sampled_from([0x7FF, 0x1FFF_FFFF, 0x700, 0x7F0, 0x0, 0x1FFF_F800])
                 | st.integers(0, 0x1FFF_FFFF)},
    optional={"extended": st.booleans()},
)
def _frames(filters: list[Any]) -> st.SearchStrategy[list[can.Message]]:
    """Frames whose IDs are often a filter's own (its low 11 bits, or all of it)."""
    near = [f["can_id"] & 0x7FF for f in filters] + [f["can_id"] for f in filters]
    standard = st.sampled_from([i & 0x7FF for i in near]) | st.integers(0, 0x7FF)
    extended = st.sampled_from(near) | st.integers(0, 0x1FFF_FFFF)
    return st.lists(st.one_of(
        st.builds(lambda i: can.Message(arbitration_id=i, is_extended_id=False), standard),
        st.builds(lambda i: can.Message(arbitration_id=i, is_extended_id=True), extended),
        st.just(can.Message(is_error_frame=True, is_extended_id=False)),
    ), min_size=1, max_size=12)


@settings(max_examples=400, deadline=None)
@given(data=st.data(), filters=st.lists(_FILTER, min_size=1, max_size=4))
def test_filters_pass_exactly_what_python_can_software_filtering_passes(
    data: st.DataObject, filters: list[Any]
) -> None:
    """python-can's ``virtual`` bus filters in software (BusABC.recv): the reference."""
    channel = free_channel("filters")
    with LockstepBus(channel=channel) as a, LockstepBus(channel=channel) as b, \
            can.Bus(interface="virtual", channel=channel) as va, \
            can.Bus(interface="virtual", channel=channel, can_filters=filters) as vb:
        b.set_filters(filters)
        frames = data.draw(_frames(filters))
        for msg in frames:
            a.send(msg)
            va.send(msg)
        expected = []
        for _ in frames:  # recv(0.0) gives up after one refused frame: one call per frame
            if (passed := vb.recv(0.0)) is not None:
                expected.append((passed.arbitration_id, passed.is_extended_id,
                                 passed.is_error_frame))
        got = []
        while (queued := b.recv(0.0)) is not None:
            got.append((queued.arbitration_id, queued.is_extended_id, queued.is_error_frame))
        assert got == expected


def test_new_filters_drop_the_queued_frames_they_refuse(channel: str) -> None:
    with LockstepBus(channel=channel) as a, LockstepBus(channel=channel) as b:
        for cob_id in (0x181, 0x182, 0x181):
            a.send(_frame(cob_id))
        b.set_filters([{"can_id": 0x181, "can_mask": 0x7FF, "extended": False}])
        assert [b.recv(0.0).arbitration_id for _ in range(2)] == [0x181, 0x181]  # type: ignore[union-attr]
        assert b.recv(0.0) is None
        b.set_filters(None)  # no filters: everything again
        a.send(_frame(0x182))
        assert b.recv(0.0) is not None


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


def test_routes_follow_filters_set_after_frames_of_that_id_were_sent(channel: str) -> None:
    with LockstepBus(channel=channel) as a, LockstepBus(channel=channel) as b:
        a.send(_frame(0x181))
        b.set_filters([{"can_id": 0x182, "can_mask": 0x7FF, "extended": False}])
        a.send(_frame(0x181))  # b's new filters refuse it: the route of 0x181 is new
        a.send(_frame(0x182))
        b.set_filters(None)
        a.send(_frame(0x181))
        assert [m.arbitration_id for m in b.drain()] == [0x182, 0x181]


def test_routes_follow_buses_that_join_and_leave(channel: str) -> None:
    with LockstepBus(channel=channel) as a, LockstepBus(channel=channel) as b:
        a.send(_frame(0x181))
        with LockstepBus(channel=channel) as late:
            a.send(_frame(0x181))
            assert late.pending == 1
        a.send(_frame(0x181))
        assert b.pending == 3
        assert late.pending == 0


def test_drain_takes_every_queued_frame_in_order_and_empties_the_queue(channel: str) -> None:
    with LockstepBus(channel=channel) as a, LockstepBus(channel=channel) as b:
        sent = [_frame(cob_id) for cob_id in (0x181, 0x80, 0x181)]
        for msg in sent:
            a.send(msg)
        drained = b.drain()
        assert len(drained) == len(sent)
        assert all(got is msg for got, msg in zip(drained, sent, strict=True))
        assert b.drain() == []
        assert b.recv(0.0) is None
