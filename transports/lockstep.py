"""``lockstep``: an in-process CAN bus that queues frames and stamps virtual time.

python-can's ``virtual`` interface deep-copies every frame for every receiver, which costs
more than the whole control cycle. This bus appends the sender's :class:`can.Message` object to
each receiver's queue instead: frames are shared, not copied, so receivers must treat them as
read-only (every part of this project does).

Every bus opened on a channel shares that channel's :class:`~transports.clock.VirtualClock`;
whoever drives the lockstep run advances it, and each frame is stamped with the virtual time at
which it was sent. Everything runs in one thread, so a receive never waits: an empty queue
answers at once, and a blocking ``recv()`` (no timeout) on an empty queue raises instead of
hanging forever.

Filters (``can_filters``, :meth:`~can.BusABC.set_filters`) act as a CAN controller's
acceptance filters: a frame a receiver's filters refuse is never queued to it, so a receiver
that filters pays nothing for the traffic it does not want. Each sender keeps the receivers
of every standard ID it sent (a route), recomputed whenever a bus joins or leaves the channel
or changes its filters. ``set_filters`` also drops the
queued frames the new filters refuse, so a receiver sees exactly what python-can's software
filtering would give it.

Open it like any other bus::

    bus = can.Bus(interface="lockstep", channel="bench-1")
"""

from __future__ import annotations

from collections import deque
from typing import Any

import can

from transports.acceptance import AcceptanceFilter
from transports.clock import NS_PER_S, VirtualClock
from transports.errors import LockstepError

DEFAULT_MAX_QUEUE_FRAMES = 1_000_000


class _Port:
    """What a frame touches of one bus: its receive queue, the routes of the IDs it sends, its
    channel. A class of its own so that the compiled build reaches it natively each frame
    (:class:`LockstepBus` derives from python-can's ``BusABC``, whose attributes compiled
    code looks up by name)."""

    def __init__(self, medium: _Channel, max_queue_frames: int) -> None:
        self.medium = medium
        self.channel_name = medium.name
        self.queue: deque[can.Message] = deque()
        self.max_queue_frames = max_queue_frames
        self.frames_dropped = 0
        self.routes: dict[int, tuple[_Port, ...]] = {}
        """The receivers of each standard ID this bus sent, while the channel is unchanged."""
        self.is_open = True


class _Channel:
    """The shared medium of one lockstep channel: its buses and its virtual clock."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.clock = VirtualClock()
        self.buses: list[LockstepBus] = []
        self.frames_sent = 0

    def routes_changed(self) -> None:
        """A bus joined or left the channel or changed its filters: every sender's routes
        are recomputed on its next frame."""
        for bus in self.buses:
            bus._port.routes.clear()


_channels: dict[str, _Channel] = {}


def channel_clock(channel: str) -> VirtualClock:
    """Return the virtual clock of an open lockstep channel.

    Raises:
        LockstepError: no bus is open on ``channel``.
    """
    try:
        return _channels[channel].clock
    except KeyError:
        raise LockstepError(f"no lockstep bus is open on channel {channel!r}") from None


def free_channel(base: str) -> str:
    """``base`` if no lockstep bus uses it, else the first free ``base-2``, ``base-3``, ...

    Names picked this way are the same from run to run, so logs that record the channel
    stay byte-identical.
    """
    if base not in _channels:
        return base
    number = 2
    while f"{base}-{number}" in _channels:
        number += 1
    return f"{base}-{number}"


class LockstepBus(can.BusABC):
    """A python-can bus whose frames go to the other buses of the same channel in process."""

    def __init__(
        self,
        channel: Any = "lockstep",
        can_filters: can.typechecking.CanFilters | None = None,
        receive_own_messages: bool = False,
        max_queue_frames: int = DEFAULT_MAX_QUEUE_FRAMES,
        **kwargs: object,
    ) -> None:
        """Open a bus on ``channel`` (any non-empty string names a channel).

        Args:
            channel: channel name; buses with the same name see each other's frames.
            can_filters: python-can filters, applied in software.
            receive_own_messages: also queue this bus's own frames to itself.
            max_queue_frames: frames kept for a receiver that does not read; more are
                counted in :attr:`frames_dropped` and discarded.
            **kwargs: other python-can configuration (bitrate, ...), accepted and ignored.
        """
        if not isinstance(channel, str) or not channel:
            raise ValueError(f"lockstep channel must be a non-empty string, got {channel!r}")
        if max_queue_frames < 1:
            raise ValueError(f"max_queue_frames must be >= 1, got {max_queue_frames}")
        self.channel_info = f"lockstep channel {channel!r}"
        medium = _channels.get(channel)
        if medium is None:
            medium = _channels[channel] = _Channel(channel)
        self._medium: _Channel = medium
        self._port = _Port(medium, max_queue_frames)
        self._acceptance: AcceptanceFilter | None = None
        self._receive_own = receive_own_messages
        medium.buses.append(self)
        medium.routes_changed()
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    @property
    def clock(self) -> VirtualClock:
        """The channel's virtual clock (shared by every bus on the channel)."""
        return self._medium.clock

    @property
    def pending(self) -> int:
        """Frames queued for this bus and not yet received."""
        return len(self._port.queue)

    @property
    def frames_dropped(self) -> int:
        """Frames discarded because this bus's queue held ``max_queue_frames`` already."""
        return self._port.frames_dropped

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Stamp ``msg`` with the channel's virtual time and queue it to every other bus."""
        port = self._port
        if not port.is_open:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        medium = port.medium
        msg.timestamp = medium.clock._now_ns / NS_PER_S
        msg.channel = port.channel_name
        medium.frames_sent += 1
        receivers: tuple[_Port, ...] | None
        if msg.is_extended_id or msg.is_error_frame:
            receivers = self._receivers(msg)
        else:  # a standard ID: the filters' answer depends on the ID alone
            receivers = port.routes.get(msg.arbitration_id)
            if receivers is None:
                receivers = self._route(msg)
        for receiver in receivers:
            queue = receiver.queue
            if len(queue) < receiver.max_queue_frames:
                queue.append(msg)
            else:
                receiver.frames_dropped += 1

    def _receivers(self, msg: can.Message) -> tuple[_Port, ...]:
        """The ports of the buses whose filters take ``msg``, in the order they joined the
        channel."""
        return tuple(bus._port for bus in self._medium.buses
                     if (bus is not self or self._receive_own)
                     and (bus._acceptance is None or bus._acceptance.accepts(msg)))

    def _route(self, msg: can.Message) -> tuple[_Port, ...]:
        """The receivers of ``msg``'s standard ID, kept for the next frame with that ID."""
        receivers = self._port.routes[msg.arbitration_id] = self._receivers(msg)
        return receivers

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Return the next queued frame (every one passed the filters), or None at once.

        Same contract as :meth:`can.BusABC.recv`, without its wall-clock bookkeeping (no
        receive here ever waits): a ``timeout`` of None on an empty queue raises
        :class:`LockstepError`, since nothing else can run while this thread waits.
        """
        queue = self._port.queue
        if queue:
            return queue.popleft()
        msg, _ = self._recv_internal(timeout)
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        queue = self._port.queue
        if queue:
            return queue.popleft(), True
        if timeout is None:
            raise LockstepError(
                f"blocking recv() on empty {self.channel_info}: nothing else runs while this "
                "thread waits; pass a timeout"
            )
        return None, False

    def drain(self) -> list[can.Message]:
        """Every queued frame at once, oldest first; the queue is left empty (for the one
        who drives a lockstep run, where ``recv`` per frame costs a call each)."""
        queue = self._port.queue
        frames = list(queue)
        queue.clear()
        return frames

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        """Filters set: frames they refuse are no longer queued, nor kept if queued."""
        acceptance = self._acceptance = AcceptanceFilter(self, filters) if filters else None
        port = self._port
        if acceptance is not None and port.queue:
            port.queue = deque(msg for msg in port.queue if acceptance.accepts(msg))
        self._medium.routes_changed()

    def shutdown(self) -> None:
        """Leave the channel; the channel disappears with its last bus."""
        if self._is_shutdown:
            return
        super().shutdown()
        self._port.is_open = False
        medium = self._medium
        medium.buses.remove(self)
        medium.routes_changed()
        if not medium.buses and _channels.get(medium.name) is medium:
            del _channels[medium.name]
        self._port.queue.clear()

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        return [{"interface": "lockstep", "channel": name} for name in _channels]

