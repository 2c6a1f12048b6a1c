"""The firmware against the wall clock: SYNC at absolute deadlines, across processes.

:class:`RealtimeRunner` runs :class:`~controller_fw.firmware.Firmware` with the one cycle
runner (:class:`~controller_fw.runner.CycleRunner`) under the wall wait policy,
:class:`WallWait`. Period ``k`` has its deadline at ``start + k·T``, never "after the feedback
arrived":

1. until ``spin_ns`` before the deadline the loop sleeps inside the bus's own receive (so the
   socket queue is drained while it waits), then it spins to the deadline;
2. :meth:`Firmware.sync` sends SYNC; the loop then waits for the cyclic TPDO of every drive
   it has heard from, until all are in or the compute offset after SYNC (the machine
   description's ``bus.compute_offset_us``, or ``tpdo_wait_ns``; never later than
   ``compute_reserve_ns`` before the next deadline), polling the bus without sleeping for
   the first ``tpdo_spin_ns`` of it (a sleeping thread takes the operating system's wake-up
   latency, tens of µs and more on a virtual machine, to see each TPDO), in the bus's
   receive after that;
3. :meth:`Firmware.cycle` reads the frames the loop collected and writes the commands.

The firmware sees the bus through a :class:`FrameBuffer`: frames the loop has already read,
sends passed straight through. A cyclic TPDO that comes after its cycle's cut-off is counted late
and not passed on: it was sampled at the previous SYNC, and the firmware, which dates every
sample by the SYNC it answers, would take it for the next one; the firmware holds its
command for the cycle that missed it, as for a lost frame.

The garbage collector stays out of the loop (start-up objects frozen, automatic collection
off, the youngest generation collected only in slack); the loop asks for SCHED_FIFO, CPU
affinity, locked memory and a CPU wake-up latency limit, noting in its report what was not
permitted.

Overrun policy: a SYNC that cannot go out within ``max_sync_late_ns`` of its deadline is
skipped (the loop waits for the next slot, so SYNCs stay on their grid and never come in a
burst) and counted as a missed deadline; so is a cycle whose commands went out after the
next deadline. Meanwhile the drives hold the last command they latched (CiA 402 synchronous
modes), and the firmware holds its last command when a TPDO is missing.
``max_consecutive_overruns`` missed deadlines in a row fault the firmware (quick stop of
every axis).
"""

from __future__ import annotations

import gc
import logging
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Final

import can

from controller_fw.config import FirmwareConfig
from controller_fw.firmware import Firmware
from controller_fw.runner import CycleRunner
from controller_fw.status import Phase
from controller_fw.timing import TimingStats
from dbc.machine import MachineDescription
from transports.clock import CpuLatencyRequest, RealtimeGrant, WallClock, enter_realtime

LOG = logging.getLogger(__name__)

MAX_DRAIN_FRAMES: Final = 1000
STOPPED_PHASES: Final = (Phase.FAULT, Phase.ESTOP)


@dataclass(frozen=True)
class RealtimeOptions:
    """How the firmware runs against the wall clock.

    Attributes:
        spin_ns: busy-wait this long before each deadline, after sleeping in the receive.
        max_sync_late_ns: a SYNC that cannot go out within this of its deadline is skipped
            (the loop waits for the next slot), so SYNCs stay on their grid.
        tpdo_wait_ns: run ``cycle()`` at the latest this long after SYNC (earlier once every
            expected cyclic TPDO is in); None: the machine description's compute offset.
        compute_reserve_ns: never wait for TPDOs closer than this to the next deadline.
        tpdo_spin_ns: poll the bus for the TPDOs without sleeping this long after SYNC (the
            loop's CPU time, up to that much per cycle, for a cycle that starts within µs of
            its last TPDO); then, or with 0, sleep in the bus's receive.
        max_consecutive_overruns: missed deadlines in a row that fault the firmware.
        priority: SCHED_FIFO priority to ask for; None stays SCHED_OTHER.
        cpus: CPUs to pin the loop's thread to; None leaves its affinity alone.
        cpu_latency_us: keep CPUs out of idle states slower than this to wake from while
            running (PM QoS); None leaves them alone.
        lock_memory: lock the process's memory in RAM (mlockall) so that nothing the loop
            touches is paged out.
        max_duration_ns: emergency stop after this long; None runs until done or stopped.
        done_linger_ns: keep cycling this long after the firmware reports DONE.
        stop_linger_ns: keep cycling this long after a fault or emergency stop, so the
            drives' quick stops run to standstill under SYNC.
        run_through_faults: keep the loop going after a fault or emergency stop until the
            duration or a stop request (timing measurements); else end ``stop_linger_ns`` after.
        timing_every_cycles: CTRL_TIMING period in cycles; 0 sends none.
        gc_threshold: collect the youngest generation once it holds this many objects...
        gc_slack_ns: ...and at least this long remains before the next deadline.
    """

    spin_ns: int = 200_000
    max_sync_late_ns: int = 500_000
    tpdo_wait_ns: int | None = None
    compute_reserve_ns: int = 250_000
    tpdo_spin_ns: int = 400_000
    max_consecutive_overruns: int = 10
    priority: int | None = 80
    cpus: tuple[int, ...] | None = None
    cpu_latency_us: int | None = 0
    lock_memory: bool = True
    max_duration_ns: int | None = None
    done_linger_ns: int = 50_000_000
    stop_linger_ns: int = 1_000_000_000
    run_through_faults: bool = False
    timing_every_cycles: int = 100
    gc_threshold: int = 5000
    gc_slack_ns: int = 400_000

    def __post_init__(self) -> None:
        for name in ("spin_ns", "max_sync_late_ns", "tpdo_wait_ns", "compute_reserve_ns",
                     "tpdo_spin_ns",
                     "done_linger_ns", "stop_linger_ns", "timing_every_cycles", "gc_slack_ns"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.max_consecutive_overruns < 1:
            raise ValueError("max_consecutive_overruns must be >= 1, "
                             f"got {self.max_consecutive_overruns}")
        if self.max_duration_ns is not None and self.max_duration_ns <= 0:
            raise ValueError(f"max_duration_ns must be > 0, got {self.max_duration_ns}")


@dataclass
class RealtimeReport:
    """What a real-time run measured and how it ended."""

    timing: dict[str, Any]
    grant: RealtimeGrant
    stopped_by: str
    start_ns: int
    end_ns: int
    gc_collections: int = 0
    gc_max_us: int = 0
    cpu_latency_limit_us: int | None = None
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready values."""
        return {
            "stopped_by": self.stopped_by,
            "start_monotonic_ns": self.start_ns,
            "end_monotonic_ns": self.end_ns,
            "wall_s": (self.end_ns - self.start_ns) / 1e9,
            "scheduling": self.grant.as_dict() | {
                "cpu_latency_limit_us": self.cpu_latency_limit_us},
            "gc_collections_in_loop": self.gc_collections,
            "gc_max_us": self.gc_max_us,
            "notes": self.notes,
            **self.timing,
        }


class FrameBuffer(can.BusABC):
    """The firmware's view of the bus: frames the loop has read already; sends pass through."""

    def __init__(self, bus: can.BusABC) -> None:
        self._bus = bus
        self._frames: deque[can.Message] = deque()
        super().__init__(channel=bus.channel_info)
        self.channel_info = f"buffered view of {bus.channel_info}"

    def put(self, msg: can.Message) -> None:
        """Queue a frame for the firmware."""
        self._frames.append(msg)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send on the real bus."""
        self._bus.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame the loop read for the firmware, or None at once (the loop fills the
        view between cycles, so waiting here could never see another); with filters set,
        :meth:`can.BusABC.recv`."""
        if self._filters is not None:
            return super().recv(timeout)
        frames = self._frames
        return frames.popleft() if frames else None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        frames = self._frames
        return (frames.popleft() if frames else None), False

    def shutdown(self) -> None:
        """Forget the queued frames; the real bus stays open (it belongs to the caller)."""
        self._frames.clear()
        super().shutdown()


class WallWait:
    """The wall-clock wait policy: sleep in the bus's receive, spin to the deadline, and after
    SYNC collect the drives' cyclic TPDOs for the firmware's view until all are in or the
    cut-off (a TPDO after it is counted late and not passed on)."""

    def __init__(self, bus: can.BusABC, view: FrameBuffer, clock: WallClock,
                 stats: TimingStats, tpdo_nodes: dict[int, int], options: RealtimeOptions) -> None:
        self.bus, self.view, self.clock, self.stats = bus, view, clock, stats
        self.max_late_ns = options.max_sync_late_ns
        self.reserve_ns = options.compute_reserve_ns
        self.spin_ns = options.spin_ns
        self.tpdo_spin_ns = options.tpdo_spin_ns
        self.cycle_start_ns = 0
        """When the wait for the last cycle's answers ended (its ``cycle()`` began)."""
        self._tpdo_nodes = tpdo_nodes
        self._heard: set[int] = set()
        self._expected: set[int] = set()
        self._on_time: set[int] = set()
        self._late: set[int] = set()
        self._after_cutoff = True

    def until(self, deadline_ns: int) -> int:
        """Take frames until ``spin_ns`` before the deadline, then spin to it."""
        self._pump_until(deadline_ns - self.spin_ns, until_complete=False)
        return self.clock.sleep_until_ns(deadline_ns, self.spin_ns)

    def feedback(self, deadline_ns: int, sync_ns: int, skipped: int, cutoff_ns: int) -> None:
        """Close the last cycle's TPDO count, record the SYNC, then take frames until every
        expected TPDO is in or the cut-off, then what is queued."""
        self._close_tpdo_cycle()
        self.stats.record_sync(deadline_ns, sync_ns, slots=1 + skipped)
        self._pump_until(cutoff_ns, until_complete=True,
                         poll_until_ns=sync_ns + self.tpdo_spin_ns)
        self._drain()
        self._after_cutoff = True
        self.cycle_start_ns = self.clock.now_ns()

    def _take(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
            return  # no drive's frame: the firmware takes classical 11-bit data frames only
        node = self._tpdo_nodes.get(msg.arbitration_id)
        if node is not None:
            self._heard.add(node)
            if not self._after_cutoff:
                self._on_time.add(node)
            elif node not in self._on_time:
                self._late.add(node)
                return  # sampled at an earlier SYNC than the firmware would take it for
        self.view.put(msg)

    def _pump_until(self, until_ns: int, until_complete: bool, poll_until_ns: int = 0) -> None:
        """Take frames until ``until_ns`` (or every expected TPDO is in, ``until_complete``),
        polling the bus without sleeping until ``poll_until_ns``."""
        bus, clock = self.bus, self.clock
        while True:
            if until_complete and self._expected <= self._on_time:
                return
            now_ns = clock.now_ns()
            remaining_ns = until_ns - now_ns
            if remaining_ns <= 0:
                return
            msg = bus.recv(0.0 if now_ns < poll_until_ns else remaining_ns / 1e9)
            if msg is not None:
                self._take(msg)

    def _drain(self) -> None:
        bus = self.bus
        for _ in range(MAX_DRAIN_FRAMES):
            msg = bus.recv(0.0)
            if msg is None:
                return
            self._take(msg)

    def _close_tpdo_cycle(self) -> None:
        if self._expected:
            self.stats.record_tpdos(self._on_time, self._late, self._expected)
        self._expected = set(self._heard)
        self._on_time = set()
        self._late = set()
        self._after_cutoff = False


class RealtimeRunner:
    """Runs one :class:`Firmware` at its period against the wall clock on ``bus``."""

    def __init__(self, bus: can.BusABC, machine: MachineDescription | None = None,
                 config: FirmwareConfig | None = None, options: RealtimeOptions | None = None,
                 clock: WallClock | None = None, write_pdos: bool = True) -> None:
        self.bus = bus
        self.clock = clock or WallClock()
        self.options = options or RealtimeOptions()
        self.view = FrameBuffer(bus)
        self.firmware = Firmware(self.view, self.clock, machine, config, write_pdos=write_pdos)
        self.period_ns = self.firmware.period_ns
        self.stats = TimingStats(self.period_ns, window_cycles=self.options.timing_every_cycles)
        self.wait = WallWait(bus, self.view, self.clock, self.stats,
                             {drive.feedback_cob_id: drive.node_id
                              for drive in self.firmware.drives}, self.options)
        self._timing_codec = self.firmware.contract.codec("CTRL_TIMING")
        self._lock = threading.Lock()
        self._requests: list[str] = []
        self._gc_collections = 0
        self._gc_max_ns = 0

    # ------------------------------------------------------------------------- requests
    def request(self, what: str) -> None:
        """Ask the loop, from any thread or a signal handler, to act at its next cycle.

        ``"finish"``: stop at the end of the running machine cycle; ``"estop"``: quick stop of
        every axis, then end after ``stop_linger_ns``; ``"abort"``: end at once.
        """
        if what not in ("finish", "estop", "abort"):
            raise ValueError(f"unknown request {what!r}: expected finish, estop or abort")
        with self._lock:
            self._requests.append(what)

    # ------------------------------------------------------------------------------ run
    def run(self) -> RealtimeReport:
        """Run until the firmware is done (or stopped) and has lingered; return the figures."""
        opts = self.options
        grant = enter_realtime(opts.priority, opts.cpus, lock=opts.lock_memory)
        notes = list(grant.notes)
        latency = None if opts.cpu_latency_us is None else CpuLatencyRequest(opts.cpu_latency_us)
        if latency is not None and not latency.granted:
            notes.append(latency.note)
        for note in notes:
            LOG.warning("real-time loop: %s", note)
        gc.collect()
        gc.freeze()
        was_enabled = gc.isenabled()
        gc.disable()
        start_ns = self.clock.now_ns()
        try:
            stopped_by = self._loop()
        finally:
            if was_enabled:
                gc.enable()
            gc.unfreeze()
            latency_held = latency is not None and latency.granted
            if latency is not None:
                latency.close()
        return RealtimeReport(
            timing=self.stats.summary(), grant=grant, stopped_by=stopped_by,
            start_ns=start_ns, end_ns=self.clock.now_ns(),
            gc_collections=self._gc_collections, gc_max_us=self._gc_max_ns // 1000,
            cpu_latency_limit_us=opts.cpu_latency_us if latency_held else None,
            notes=notes,
        )

    def _loop(self) -> str:
        clock, fw, stats, opts, wait = (self.clock, self.firmware, self.stats, self.options,
                                        self.wait)
        period = self.period_ns
        runner = CycleRunner(fw, wait, clock.now_ns() + period, opts.tpdo_wait_ns)
        end_at_ns: int | None = None
        stopped_by = "running"
        max_end_ns = (None if opts.max_duration_ns is None
                      else runner.start_ns + opts.max_duration_ns)
        while True:
            now = runner.step()
            cycle_end = clock.now_ns()
            deadline = runner.deadline_ns
            stats.record_cycle(deadline, now, wait.cycle_start_ns, runner.cycle_end_ns, cycle_end)
            run_length = stats.record_deadline(cycle_end <= deadline + period, runner.skipped)
            if run_length >= opts.max_consecutive_overruns and fw.status.fault is None:
                fw.fail(f"{run_length} consecutive missed deadlines of the "
                        f"{period / 1e6:g} ms loop")
            if opts.timing_every_cycles and stats.cycles % opts.timing_every_cycles == 0:
                self.bus.send(can.Message(arbitration_id=self._timing_codec.frame_id,
                                          data=stats.timing_frame(self._timing_codec),
                                          is_extended_id=False, check=False))
            stopped_by, end_at_ns = self._end_condition(cycle_end, stopped_by, end_at_ns,
                                                        max_end_ns)
            if end_at_ns is not None and cycle_end >= end_at_ns:
                return stopped_by
            self._collect_in_slack(deadline + period - opts.spin_ns)

    def _end_condition(self, now_ns: int, stopped_by: str, end_at_ns: int | None,
                       max_end_ns: int | None) -> tuple[str, int | None]:
        fw, opts = self.firmware, self.options
        with self._lock:
            requests, self._requests = self._requests, []
        for what in requests:
            if what == "abort":
                return "abort requested", now_ns
            if what == "finish":
                fw.stop_at_end_of_cycle()
                if fw.status.phase is Phase.RUN or fw.status.phase is Phase.DONE:
                    stopped_by = "finish requested"
                else:  # nothing moves before the run: stop bring-up at once
                    fw.emergency_stop()
                    stopped_by = "stop requested during bring-up"
            if what == "estop" and fw.status.phase not in STOPPED_PHASES:
                fw.emergency_stop()
                stopped_by = "emergency stop requested"
        if max_end_ns is not None and now_ns >= max_end_ns and end_at_ns is None:
            if fw.status.phase not in STOPPED_PHASES and fw.status.phase is not Phase.DONE:
                fw.emergency_stop()
            stopped_by = "duration reached"
        if end_at_ns is None:
            phase = fw.status.phase
            if phase is Phase.DONE:
                return (stopped_by if stopped_by != "running" else "done",
                        now_ns + opts.done_linger_ns)
            requested = stopped_by != "running"
            through = opts.run_through_faults and max_end_ns is not None
            if phase in STOPPED_PHASES and (requested or not through):
                return (stopped_by if requested else "fault", now_ns + opts.stop_linger_ns)
        return stopped_by, end_at_ns

    def _collect_in_slack(self, latest_ns: int) -> None:
        if gc.get_count()[0] < self.options.gc_threshold:
            return
        start_ns = self.clock.now_ns()
        if latest_ns - start_ns < self.options.gc_slack_ns:
            return
        gc.collect(0)
        self._gc_collections += 1
        self._gc_max_ns = max(self._gc_max_ns, self.clock.now_ns() - start_ns)
