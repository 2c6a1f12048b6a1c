"""Both emulated drives in real time on a python-can bus, serviced by a background thread.

::

    import can, drive_emulator

    with drive_emulator.attach(can.Bus(interface="socketcan", channel="vcan0")) as drives:
        ...  # node 1 (main) and node 2 (lift) answer any CANopen master on the bus

One thread reads the bus and hands every frame to each drive's own view of it, as a shared
bus would (a drive also sees what the other sends); then it services both drives, which
brings their plants up to the wall clock and answers the frames. It wakes on every frame and
at least every ``service_period_ns`` without one (except in the few hundred µs around the
next expected SYNC, which it waits for, as a drive's cycle locked to SYNC would), so the
plants keep moving in real time between SYNCs and the drives' own SYNC-loss and
heartbeat-loss supervision keeps running when the master falls silent.

A SYNC is handled as of its time on the bus (the frame's timestamp), so the drives sample
their plants at the SYNC as real drives do, whatever the thread's wake-up latency; only their
answer comes that much later. Each plant is brought to the substep nearest the SYNC's time,
even when the drives' clock, which runs their timers and never goes back, has read a later
time already; the command the SYNC latches then drives the plant on from that time, as a
real drive's takes effect from the SYNC. When the thread was held up and several SYNCs wait,
only the latest is passed on: answering the others would put samples on the bus that are
already stale, and a TPDO that would go out more than 0.8 ms after its SYNC is dropped.

So that no plant runs past a SYNC the thread has not read yet, each round reads the time
once, right after its receive returns, reads the bus once more after it, and services every
drive to that one moment: a thread held up anywhere in a round has read every SYNC already
in the socket by then. And the plants never run past the time the next SYNC is expected (one
SYNC period after the last: the drives' 0x1006 once the master has written it, else the time
between the last two SYNCs) until the thread has read it, as a drive locked to SYNC samples
at it: they wait there, while the drives' clock and timers run on, so that a SYNC still on
its way to the socket when a round passed its time (its sender stamped it, then took a while
to send it) finds them before its time. They wait at most ``SYNC_WAIT_NS`` (0.8 ms, the time
within which the drives answer a SYNC) past that time, then run on with the wall clock: a
lost SYNC costs them 0.8 ms once, caught up in one service, the drives free-run and their
SYNC-loss watchdog fires as before; each wait given up is counted (``sync_waits_given_up``).
What remains is a SYNC that a round had serviced the plants past before it could be read,
either earlier than expected (the one before it was late) or read after the wait for it was
given up: its samples are taken where the plants stand, and counted in ``late_samples``.
"""

from __future__ import annotations

import gc
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Final

import can

from dbc import MachineDescription, load_machine
from dbc.cia301 import SYNC_COB_ID
from drive_emulator.attach_io import DriveView, ServiceClock, ServiceStats
from drive_emulator.config import DriveConfig
from drive_emulator.drive import ERROR_CODES, ServoDrive, compile_drive_kernels
from drive_emulator.fault_plan import FaultPlan
from drive_emulator.faults import FaultInjector
from drive_emulator.machine import drive_configs, workpiece
from transports.clock import (
    CpuLatencyRequest,
    RealtimeGrant,
    WallClock,
    enter_realtime,
)
from transports.frames import is_classical_data_frame

LOG = logging.getLogger(__name__)

ANSWER_WITHIN_NS: Final = 800_000  # a TPDO later than this after its SYNC is not sent
SYNC_WAIT_NS: Final = ANSWER_WITHIN_NS  # the plants wait this long past an expected SYNC
MAX_DRAIN_FRAMES: Final = 256
STOP_TIMEOUT_S: Final = 5.0
LONG_GAP_NS: Final = 1_000_000
MAX_SYNC_AGE_NS: Final = 5_000_000
MAX_SYNC_AGE_S: Final = MAX_SYNC_AGE_NS / 1e9
SYNC_GUARD_NS: Final = 300_000
SYNC_SPIN_NS: Final = 100_000  # the default busy-poll window on either side of an expected SYNC
MIN_SYNC_PERIOD_NS, MAX_SYNC_PERIOD_NS = 500_000, 2_000_000
MAX_SYNC_SPIN_NS: Final = MIN_SYNC_PERIOD_NS // 2


def default_drives(seed: int = 1, material_factor: float = 1.0,
                   machine: MachineDescription | None = None) -> tuple[DriveConfig, ...]:
    """The drives of ``machine`` (default: the paper's: the main drive, node 1, with a
    workpiece to cut and the ram at the bottom; the lift drive, node 2, parked up)."""
    return drive_configs(machine or load_machine(), workpiece(seed, material_factor))


@dataclass(frozen=True)
class EmulatorConfig:
    """What :func:`attach` runs and how.

    Attributes:
        drives: the drives on the bus, each with its own node-ID.
        service_period_ns: service the drives at least this often when no frame arrives.
        priority: SCHED_FIFO priority for the service thread; None stays SCHED_OTHER.
        cpus: CPUs to pin the service thread to; None leaves its affinity alone.
        cpu_latency_us: keep CPUs out of idle states slower than this to wake from while
            running (PM QoS); None leaves them alone.
        lock_memory: lock the process's memory in RAM (mlockall, process-wide).
        manage_gc: freeze start-up objects and keep automatic collection off while running
            (process-wide: for a process that does nothing else, such as ``broach emulate``).
        fault_plan: faults to inject into the drives (each gets those for its node), times
            counted from :meth:`EmulatedDrives.start`; None injects none.
        sync_spin_ns: from this long before an expected SYNC until this long after it, the
            thread polls the bus without sleeping, so that it reads the SYNC within µs of its
            arrival rather than after the operating system's wake-up latency (tens of µs,
            more on a virtual machine); 0 always sleeps in the bus's receive. It costs that
            window's CPU time once per SYNC period (counted in ``spin_ns``).
    """

    drives: tuple[DriveConfig, ...] = field(default_factory=default_drives)
    service_period_ns: int = 200_000
    priority: int | None = None
    cpus: tuple[int, ...] | None = None
    cpu_latency_us: int | None = None
    lock_memory: bool = False
    manage_gc: bool = False
    fault_plan: FaultPlan | None = None
    sync_spin_ns: int = SYNC_SPIN_NS

    def __post_init__(self) -> None:
        if not self.drives:
            raise ValueError("EmulatorConfig.drives must hold at least one drive")
        nodes = [drive.node_id for drive in self.drives]
        if len(set(nodes)) != len(nodes):
            raise ValueError(f"EmulatorConfig.drives have duplicate node-IDs: {nodes}")
        if not 10_000 <= self.service_period_ns <= 1_000_000:
            raise ValueError("EmulatorConfig.service_period_ns must be 10_000..1_000_000, "
                             f"got {self.service_period_ns}")
        if not 0 <= self.sync_spin_ns <= MAX_SYNC_SPIN_NS:
            raise ValueError(f"EmulatorConfig.sync_spin_ns must be 0..{MAX_SYNC_SPIN_NS}, "
                             f"got {self.sync_spin_ns}")


class EmulatedDrives:
    """The drives of an :class:`EmulatorConfig` on one bus, in real time once started.

    Attributes:
        drives: the :class:`ServoDrive` objects (after :meth:`start`).
        stats: how regularly they were serviced.
        error: what ended the service thread, None while it runs or when stopped.
        on_failure: called from the service thread when an error ends it.
    """

    def __init__(self, bus: can.BusABC, config: EmulatorConfig | None = None,
                 clock: WallClock | None = None) -> None:
        self.bus = bus
        self.config = config or EmulatorConfig()
        self.clock = clock or WallClock()
        self.drives: tuple[ServoDrive, ...] = ()
        self.injectors: tuple[FaultInjector, ...] = ()
        self.peak_cutting_force_n: list[float] = []
        self.stats = ServiceStats()
        self.grant: RealtimeGrant | None = None
        self.error: BaseException | None = None
        self.on_failure: Callable[[], None] | None = None
        self.notes: list[str] = []
        self._drive_clock = ServiceClock(self.clock)
        self._last_sync_ns: int | None = None
        self._sync_period_ns = 0
        self._awaited_sync_ns: int | None = None
        self._round_ns = 0
        self._views: list[DriveView] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        """The service thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> EmulatedDrives:
        """Power the drives on (each sends its boot-up message) and start servicing them."""
        if self._thread is not None:
            raise RuntimeError("the emulated drives were started already")
        self._power_on()
        self._thread = threading.Thread(target=self._serve, name="drive-emulator", daemon=True)
        self._thread.start()
        return self

    def _power_on(self) -> None:
        """Build the drives on their views of the bus; each sends its boot-up message."""
        for cfg in self.config.drives:  # before real time: no compiler stall at a first move
            compile_drive_kernels(cfg)
        self._views = [DriveView(self.bus, cfg.node_id, self.clock) for cfg in self.config.drives]
        for view in self._views:
            view.peers = [other for other in self._views if other is not view]
        self.drives = tuple(ServoDrive(view, self._drive_clock, cfg)
                            for view, cfg in zip(self._views, self.config.drives, strict=True))
        plan = self.config.fault_plan
        injectors: list[FaultInjector] = []
        try:
            if plan is not None:
                for drive in self.drives:
                    injectors.append(FaultInjector.from_plan(drive, plan))
        except BaseException:  # a plan a drive cannot take: nothing is left open
            for injector in injectors:
                injector.detach()
            for view in self._views:
                view.shutdown()
            raise
        self.injectors = tuple(injectors)
        self.peak_cutting_force_n = [0.0] * len(self.drives)

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """Stop servicing (the drives fall silent, as if powered off); safe to call twice."""
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)
            if thread.is_alive():
                LOG.error("drive emulator thread did not stop within %g s", timeout_s)
        for injector in self.injectors:
            if injector.drive.injector is injector:  # not detached yet
                injector.detach()
        for view in self._views:
            view.shutdown()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait until the service thread ends (stopped or failed); True if it has."""
        thread = self._thread
        if thread is None:
            return True
        thread.join(timeout_s)
        return not thread.is_alive()

    def __enter__(self) -> EmulatedDrives:
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.stop()

    # ------------------------------------------------------------------------ the thread
    def _serve(self) -> None:
        cfg = self.config
        self.grant = enter_realtime(cfg.priority, cfg.cpus, lock=cfg.lock_memory)
        self.notes = list(self.grant.notes)
        latency = None if cfg.cpu_latency_us is None else CpuLatencyRequest(cfg.cpu_latency_us)
        if latency is not None and not latency.granted:
            self.notes.append(latency.note)
        for note in self.notes:
            LOG.warning("drive emulator: %s", note)
        gc_was_enabled = gc.isenabled()
        if cfg.manage_gc:
            gc.collect()
            gc.freeze()
            gc.disable()
        try:
            self._loop()
        except BaseException as exc:  # reported by stop()'s caller through .error
            self.error = exc
            LOG.exception("drive emulator stopped by an error")
            if self.on_failure is not None:
                self.on_failure()
        finally:
            if latency is not None:
                latency.close()
            if cfg.manage_gc:
                gc.unfreeze()
                if gc_was_enabled:
                    gc.enable()

    def _loop(self) -> None:
        stop = self._stop
        wake_ns = self._round_ns = self.clock.now_ns()
        while not stop.is_set():
            wake_ns = self._round(wake_ns)

    def _round(self, wake_ns: int) -> int:
        """One round of the thread: wait for a frame until ``wake_ns``, read the bus, service
        the drives at its latest SYNC and then all to the round's moment; when to wake next."""
        first = self._wait_for_frame(wake_ns)
        now_ns = self.clock.now_ns()  # the round's moment: the bus is read again after it
        batch = self._drain(first)
        self._pass_on(batch, now_ns)
        self._service(now_ns, hold_ns=self._plant_hold_ns(now_ns))
        self._count_round(now_ns, len(batch))
        return self._next_service_ns(now_ns + self.config.service_period_ns)

    def _wait_for_frame(self, wake_ns: int) -> can.Message | None:
        """The first frame to arrive before ``wake_ns``, None if none did: asleep in the bus's
        receive, except over the window of ``sync_spin_ns`` on either side of the SYNC
        expected next, where the bus is polled without sleeping (the time spent so is added
        to ``stats.spin_ns``). A sleep that reaches the window's start returns None there
        without a frame, so that a round services the drives first: the SYNC then finds the
        plants a substep or so from its time instead of where the last frame left them, and
        answering it costs that much less."""
        clock, recv = self.clock, self.bus.recv
        now_ns = clock.now_ns()
        awaited_ns, spin_ns = self._awaited_sync_ns, self.config.sync_spin_ns
        if awaited_ns is not None and spin_ns:
            spin_from_ns = awaited_ns - spin_ns
            spin_until_ns = min(wake_ns, awaited_ns + spin_ns)
            if now_ns < spin_from_ns:
                return recv(max(min(spin_from_ns, wake_ns) - now_ns, 0) / 1e9)
            if now_ns < spin_until_ns:
                started_ns = now_ns
                first = recv(0.0)
                while first is None and (now_ns := clock.now_ns()) < spin_until_ns:
                    first = recv(0.0)
                self.stats.spin_ns += clock.now_ns() - started_ns
                if first is not None:
                    return first
                now_ns = clock.now_ns()
        remaining_ns = wake_ns - now_ns
        return recv(remaining_ns / 1e9 if remaining_ns > 0 else 0.0)

    def _drain(self, first: can.Message | None) -> list[can.Message]:
        """``first`` and the frames waiting behind it, up to ``MAX_DRAIN_FRAMES``; the bus is
        read at least once, so that every frame it held at the round's moment is in."""
        batch = [] if first is None else [first]
        recv = self.bus.recv
        while len(batch) < MAX_DRAIN_FRAMES and (msg := recv(0.0)) is not None:
            batch.append(msg)
        return batch

    def _pass_on(self, batch: list[can.Message], received_ns: int) -> None:
        """Hand ``batch`` to every drive's view, servicing the drives at its latest SYNC."""
        stats, views = self.stats, self._views
        syncs = [i for i, frame in enumerate(batch) if frame.arbitration_id == SYNC_COB_ID
                 and is_classical_data_frame(frame)]
        last_sync = syncs[-1] if syncs else -1
        for index, frame in enumerate(batch):
            if index != last_sync and index in syncs:
                stats.stale_syncs += 1  # answering it now would only send stale samples
                continue
            for view in views:
                view.put(frame)
            if index == last_sync:
                self._service_at_sync(frame.timestamp, received_ns)

    def _count_round(self, now_ns: int, frames: int) -> None:
        stats = self.stats
        gap_ns = now_ns - self._round_ns
        if gap_ns > stats.max_gap_ns:
            stats.max_gap_ns = gap_ns
        if gap_ns > LONG_GAP_NS:
            stats.gaps_over_1ms += 1
        stats.services += 1
        stats.frames += frames
        self._round_ns = now_ns

    def _next_service_ns(self, due_ns: int) -> int:
        """``due_ns``, unless it falls next to the SYNC expected then: wait for that instead.

        A drive's own cycle free-runs only when SYNC stops; serviced just before a SYNC that
        is a little late, the drive would run a free cycle and then the SYNC's a few µs apart.
        """
        last, period = self._last_sync_ns, self._sync_period_ns
        if last is None or not MIN_SYNC_PERIOD_NS <= period <= MAX_SYNC_PERIOD_NS:
            return due_ns
        expected_ns = last + period
        if expected_ns - SYNC_GUARD_NS <= due_ns < expected_ns + period // 2:
            return expected_ns + period // 2
        return due_ns

    def _service_at_sync(self, sync_timestamp_s: float, received_ns: int) -> None:
        """Service the drives as of the SYNC's time on the bus, as real drives sample at SYNC.

        The frame's timestamp (the sender's or the kernel's, in epoch seconds) says how long
        ago the SYNC was on the bus; an implausible age (another timebase, or a timestamp that
        is not a number at all: NaN, infinite) is replaced by the time since the frame was read.
        """
        clock = self.clock
        now_ns = clock.now_ns()  # read together with the epoch time: one moment, two timebases
        age_s = clock.epoch_s() - sync_timestamp_s
        # compared before rounding: round() raises on NaN and infinity
        age_ns = round(age_s * 1e9) if 0.0 <= age_s <= MAX_SYNC_AGE_S else now_ns - received_ns
        self.stats.sync_receive.add(age_ns // 1000)
        sync_ns = now_ns - age_ns
        self._expect_next_sync(sync_ns)
        for view in self._views:
            view.answer_by_ns = sync_ns + ANSWER_WITHIN_NS
        self._service(sync_ns, sample_ns=sync_ns)
        for view in self._views:
            view.answer_by_ns = None
        self.stats.sync_answer.add((clock.now_ns() - received_ns) // 1000)
        self._count_late_samples()

    def _expect_next_sync(self, sync_ns: int) -> None:
        """A SYNC was on the bus at ``sync_ns``: the plants are to wait for the next one a
        SYNC period later (the drives' 0x1006, once the master has written it, else the time
        since the last SYNC), unless that period is implausible."""
        configured_ns = max(drive.watchdogs.sync_period_ns for drive in self.drives)
        last_ns, self._last_sync_ns = self._last_sync_ns, sync_ns
        period_ns = configured_ns or (0 if last_ns is None else sync_ns - last_ns)
        plausible = MIN_SYNC_PERIOD_NS <= period_ns <= MAX_SYNC_PERIOD_NS
        self._sync_period_ns = period_ns if plausible else 0
        self._awaited_sync_ns = sync_ns + period_ns if plausible else None

    def _plant_hold_ns(self, now_ns: int) -> int | None:
        """Where the plants wait for the SYNC expected next (its expected time), None if they
        need not: no SYNC is expected, or it is ``SYNC_WAIT_NS`` overdue (counted once)."""
        awaited_ns = self._awaited_sync_ns
        if awaited_ns is not None and now_ns >= awaited_ns + SYNC_WAIT_NS:
            self._awaited_sync_ns = awaited_ns = None
            self.stats.sync_waits_given_up += 1
        return awaited_ns

    def _service(self, at_ns: int, sample_ns: int | None = None,
                 hold_ns: int | None = None) -> None:
        """Service every drive with its clock pinned at ``at_ns`` (it never goes back: a
        drive's clock that read a later time stays there) and its plant brought to ``sample_ns``
        at a SYNC, or held at ``hold_ns`` while a SYNC is awaited (:meth:`ServoDrive.service`)."""
        self._drive_clock.pinned_ns = at_ns
        peaks = self.peak_cutting_force_n
        with self._lock:
            for index, drive in enumerate(self.drives):
                drive.service(sample_ns, hold_ns)
                force_n = drive.model.peak_cutting_force_n
                if force_n > peaks[index]:
                    peaks[index] = force_n
        self._drive_clock.pinned_ns = None

    def _count_late_samples(self) -> None:
        """Count the SYNC just answered if a plant had already run past its time."""
        late_ns = max(drive.sample_late_ns for drive in self.drives)
        if late_ns > 0:
            stats = self.stats
            stats.late_samples += 1
            stats.max_sample_late_ns = max(stats.max_sample_late_ns, late_ns)

    # --------------------------------------------------------------------------- report
    def summary(self) -> dict[str, Any]:
        """The drives' states, EMCYs and the service figures, as JSON-ready values."""
        with self._lock:
            drives = [_drive_summary(drive) | {"peak_cutting_force_n": peak_n}
                      for drive, peak_n in zip(self.drives, self.peak_cutting_force_n,
                                               strict=True)]
        stats = self.stats
        return {
            "drives": drives,
            "services": stats.services,
            "frames_received": stats.frames,
            "service_period_us": self.config.service_period_ns // 1000,
            "max_service_gap_us": stats.max_gap_ns // 1000,
            "service_gaps_over_1ms": stats.gaps_over_1ms,
            "stale_syncs_dropped": stats.stale_syncs,
            "late_answers_dropped": sum(view.late_answers for view in self._views),
            "late_samples": stats.late_samples,
            "max_sample_late_us": stats.max_sample_late_ns // 1000,
            "sync_waits_given_up": stats.sync_waits_given_up,
            "sync_spin_us": self.config.sync_spin_ns // 1000,
            "spin_ms": stats.spin_ns // 1_000_000,
            **stats.sync_receive.figures("sync_receive"),
            **stats.sync_answer.figures("sync_answer"),
            "scheduling": self.grant.as_dict() if self.grant is not None else None,
            "notes": self.notes,
            "faults_injected": {f"node {injector.drive.node_id}": dict(injector.counts)
                                for injector in self.injectors},
            "error": repr(self.error) if self.error is not None else None,
        }


def _drive_summary(drive: ServoDrive) -> dict[str, Any]:
    model = drive.model
    return {
        "node_id": drive.node_id,
        "nmt_state": drive.nmt_state.name.lower(),
        "power_state": drive.device.state.value,
        "statusword": drive.statusword(),
        "error_code": drive.error_code,
        "sync_count": drive.sync_count,
        "frames_ignored": drive.frames_ignored,
        "position_m": model.position_m,
        "velocity_m_s": model.velocity_m_s,
        "emcy": [{"monotonic_ns": t_ns, "code": code,
                  "meaning": ERROR_CODES.get(code, ("unknown",))[0]}
                 for t_ns, code in drive.emcy_log],
    }


def attach(bus: can.BusABC, config: EmulatorConfig | None = None) -> EmulatedDrives:
    """Both emulated drives (or those of ``config``) on ``bus``; start them, or use ``with``.

    Args:
        bus: Any python-can bus (``socketcan`` on vcan0/can0, ``unixcan``, ``virtual``...);
            it stays the caller's: stopping the drives does not shut it down.
        config: Drives and service settings; default :class:`EmulatorConfig`.
    """
    return EmulatedDrives(bus, config)
