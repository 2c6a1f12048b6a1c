"""The service thread's plumbing: each drive's view of the shared bus, its clock, its figures.

:class:`DriveView` is one drive's bus: the frames the service thread read for it, and sends
that the other drives see too (as on a shared bus); :class:`ServiceClock` is the drives' clock,
which the thread pins to the moment it services them to (a round's, or a SYNC's time on the
bus while they answer it); :class:`ServiceStats` says how regularly the drives were serviced.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import can

from transports.acceptance import AcceptanceFilter
from transports.clock import Histogram, WallClock

COB_TPDO_FIRST, COB_TPDO_LAST = 0x181, 0x4FF


class ServiceClock:
    """The drives' clock: the wall clock, or a moment the service thread pins it to."""

    def __init__(self, wall: WallClock) -> None:
        self.wall = wall
        self.pinned_ns: int | None = None
        self._last_ns = wall.now_ns()

    def now_ns(self) -> int:
        """The pinned moment or the present; never earlier than a time already read."""
        now_ns = self.pinned_ns if self.pinned_ns is not None else self.wall.now_ns()
        self._last_ns = max(self._last_ns, now_ns)
        return self._last_ns


class DriveView(can.BusABC):
    """One drive's view of the shared bus: frames queued by the service thread.

    While the drive answers a SYNC, :attr:`answer_by_ns` is the latest moment its TPDOs may
    go out: one that would go later (the thread was held up meanwhile) is dropped and counted
    in :attr:`late_answers`, as a real drive, which never answers a SYNC a period late, would
    simply have missed it; sent, it would be taken for the answer to a later SYNC.
    """

    def __init__(self, bus: can.BusABC, node_id: int, clock: WallClock) -> None:
        self._bus = bus
        self._clock = clock
        self._frames: deque[can.Message] = deque()
        self._acceptance: AcceptanceFilter | None = None
        self.peers: list[DriveView] = []
        self.answer_by_ns: int | None = None
        self.late_answers = 0
        super().__init__(channel=bus.channel_info)
        self.channel_info = f"node {node_id} view of {bus.channel_info}"

    def put(self, msg: can.Message) -> None:
        """Queue a frame for this drive, if its acceptance filters let it through."""
        acceptance = self._acceptance
        if acceptance is None or acceptance.accepts(msg):
            self._frames.append(msg)

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        self._acceptance = AcceptanceFilter(self, filters) if filters else None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send on the real bus; the other drives on it see the frame too."""
        answer_by_ns = self.answer_by_ns
        if (answer_by_ns is not None and COB_TPDO_FIRST <= msg.arbitration_id <= COB_TPDO_LAST
                and self._clock.now_ns() > answer_by_ns):
            self.late_answers += 1
            return
        self._bus.send(msg, timeout)
        for peer in self.peers:
            peer.put(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame queued for this drive (filtered when queued), or None at once:
        the service thread fills the view, so waiting here could never see another."""
        frames = self._frames
        return frames.popleft() if frames else None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        frames = self._frames
        return (frames.popleft() if frames else None), True  # filtered when queued

    def shutdown(self) -> None:
        """Forget the queued frames; the real bus stays open (it belongs to the caller)."""
        self._frames.clear()
        super().shutdown()


@dataclass
class ServiceStats:
    """How regularly the drives were serviced and how fast they answered SYNC.

    Attributes:
        services: service rounds (both drives each).
        frames: frames read from the bus.
        max_gap_ns: longest time between two rounds.
        gaps_over_1ms: rounds that came more than 1 ms after the previous one.
        sync_receive: SYNC on the bus (its timestamp) to read by the thread, µs.
        sync_answer: SYNC read to every drive serviced (their TPDOs sent), µs.
        stale_syncs: SYNCs not passed on because a later one was already waiting (the thread
            was held up): the drives answer the latest SYNC only, as they would have missed
            the others.
        late_samples: SYNCs at which a drive's plant had already run more than half a substep
            past the SYNC's time, so that its TPDOs carry samples that much late: the plants
            wait for each expected SYNC, so only one earlier than expected, or one read after
            the wait for it was given up, that a round had serviced the drives past first.
        max_sample_late_ns: the latest of those samples, after its SYNC's time.
        sync_waits_given_up: expected SYNCs the plants stopped waiting for (none was read by
            0.8 ms after its expected time: SYNC lost or stopped, or sent or read that late),
            running on with the wall clock.
        spin_ns: time spent polling the bus without sleeping around the expected SYNCs
            (``EmulatorConfig.sync_spin_ns``), ns.
    """

    services: int = 0
    frames: int = 0
    max_gap_ns: int = 0
    gaps_over_1ms: int = 0
    stale_syncs: int = 0
    late_samples: int = 0
    max_sample_late_ns: int = 0
    sync_waits_given_up: int = 0
    spin_ns: int = 0
    sync_receive: Histogram = field(default_factory=Histogram)
    sync_answer: Histogram = field(default_factory=Histogram)
