"""A real-time session: emulator and firmware as separate processes at the SYNC rate.

What ``broach bench --realtime`` runs and the realtime HIL rig stands on.

A session puts the CAN log recorder on the bus (a thread of this process), starts
``broach emulate`` and waits until its drives are up (unless the drives are external: real
ones, or an emulator started elsewhere), then starts ``broach control`` (and
``broach dashboard`` when asked), all children in one process group that dies
with this process. Both programs get the session's machine description and firmware
configuration as files in the run folder (``machine.toml``, ``firmware.toml``). It runs until
the firmware ends (N machine cycles done, a fault, its ``--duration``) or it is stopped, then
tears down in order (firmware, emulator, the rest), removes the ``unixcan`` sockets it
leaves, and writes ``summary.json`` from the children's summaries and the CAN log.

The bus is ``--interface/--channel`` when given, else SocketCAN ``vcan0`` when the machine
has it, else the cross-process ``unixcan`` bus on a channel of its own, with the Unix
datagram queue deepened for the session where permitted.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import select
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Final

import can

from controller_fw.config import FirmwareConfig
from controller_fw.config_file import dump_config
from dbc import MachineDescription, load_machine
from dbc.machine_file import dump_machine
from rig import idle_poll
from rig.cpu_plan import CpuPlan, cpu_plan
from rig.errors import RigError
from rig.host_state import (
    SESSION_QLEN,
    MachineLock,
    QlenChange,
    RuntimeDirError,
    raise_unix_dgram_qlen,
)
from rig.log_io import OutputError, remove_run_files, transport_lost, write_json_atomic
from rig.procs import ProcessGroup, remove_unixcan_channel, vcan0_present
from rig.realtime_log import BusRecorder, Predicate
from rig.realtime_summary import SessionFacts, session_summary
from transports.unixcan import default_directory

CLI_MODULE: Final = "tools.cli"
"""The program a session starts its processes with (``python -m tools.cli emulate``,
``control``, ``dashboard``): the command line, run as a child, never imported here."""
MACHINE_FILE: Final = "machine.toml"
CONFIG_FILE: Final = "firmware.toml"
SESSION_FILES: Final = ("emulator.json", "firmware.json", "emulator.ready", "emulator.out",
                        "firmware.out", MACHINE_FILE, CONFIG_FILE)
"""What a session writes into its folder besides a run's files (logs, summary)."""
READY_TIMEOUT_S: Final = 60.0
FIRMWARE_STOP_TIMEOUT_S: Final = 10.0
CHILD_STOP_TIMEOUT_S: Final = 5.0
POLL_S: Final = 0.05


class SessionError(RigError, RuntimeError):
    """A bench session could not be started; the message says which part and why."""


class SessionOutputError(SessionError):
    """The session ran, but its ``summary.json`` could not be written (the message says why)."""


@dataclass(frozen=True)
class SessionOptions:
    """What a real-time bench session runs.

    Attributes:
        out_dir: run folder: can.log, summary.json, each child's summary and output.
        interface: python-can interface; None picks vcan0 or unixcan.
        channel: channel on that interface; None: vcan0, or a fresh unixcan channel.
        machine: the machine both programs run (written to ``machine.toml`` in the run
            folder and given to both as ``--machine``).
        firmware: the firmware configuration (written to ``firmware.toml``, given to the
            firmware as ``--config``); its ``cycles`` are the machine cycles it runs (0: until
            stopped).
        external_drives: the drives are on the bus already (real ones, or an emulator
            started elsewhere): no emulator is started.
        with_firmware: start the firmware; False leaves the drives to a master in this
            process (a HIL scenario that walks their state machine itself).
        seed, material_factor: the workpiece of the emulated cutting axis.
        duration_s: the firmware quick-stops and ends after this long.
        dashboard: also start ``broach dashboard`` on the bus, in this terminal.
        log_formats: CAN log suffixes (``.log``, ``.blf``, ``.asc``).
        sync_loss_factor: the drives' SYNC-loss detection in cycle periods (None: theirs, 3).
        max_overruns: consecutive missed deadlines that fault the firmware (None: its 10).
        rpdo_deadline_ms: the drives' RPDO deadline the firmware configures (None: its 10).
        feedback_loss_cycles: cycles without a drive's cyclic TPDO that stop the machine (None: the
            firmware configuration's, 10).
            These four defaults (20 periods) tolerate the stalls of several ms a shared
            virtual machine's host causes, which would otherwise stop the machine.
        lock_timeout_s: wait this long for another real-time session on this machine to end
            (None: do not wait for one, run alongside).
        poll_idle_cpus: keep every CPU the session may use (with ``firmware_cpu``: that one
            only) from halting when idle, with one idle-priority spinner each
            (:mod:`rig.idle_poll`): for a virtual machine, whose halted vCPUs take tens of µs
            to wake whatever the processes' CPU wake-up latency request says; it costs the
            CPUs' idle time.
        firmware_cpu: give the firmware this CPU to itself (:mod:`rig.cpu_plan`): it runs
            pinned there, the emulator, the recorder and the dashboard on the session's other
            CPUs (None: every process may run on every CPU). A CPU the session may not use, or
            its only one, is refused when the session is made (:class:`rig.cpu_plan.CpuPlanError`).
        control_args, emulate_args: further options for the two children.
    """

    out_dir: Path
    interface: str | None = None
    channel: str | None = None
    machine: MachineDescription = field(default_factory=load_machine)
    firmware: FirmwareConfig = field(default_factory=FirmwareConfig)
    external_drives: bool = False
    with_firmware: bool = True
    seed: int = 1
    material_factor: float = 1.0
    duration_s: float | None = None
    dashboard: bool = False
    log_formats: tuple[str, ...] = (".log",)
    sync_loss_factor: float | None = 20.0
    max_overruns: int | None = 20
    rpdo_deadline_ms: int | None = 20
    feedback_loss_cycles: int | None = 20
    lock_timeout_s: float | None = 600.0
    poll_idle_cpus: bool = False
    firmware_cpu: int | None = None
    control_args: tuple[str, ...] = ()
    emulate_args: tuple[str, ...] = field(default_factory=tuple)


def choose_bus(interface: str | None, channel: str | None) -> tuple[str, str]:
    """(interface, channel): as given, else vcan0 when present, else a fresh unixcan channel."""
    if interface is not None:
        if channel is None:
            channel = "vcan0" if interface == "socketcan" else f"bench-{os.getpid()}"
        return interface, channel
    if channel == "vcan0" or (channel is None and vcan0_present()):
        return "socketcan", channel or "vcan0"
    return "unixcan", channel or f"bench-{os.getpid()}-{secrets.token_hex(3)}"


def _available_cpus() -> set[int]:
    """The CPUs this process may run on (every CPU where the system cannot tell)."""
    if hasattr(os, "sched_getaffinity"):
        return os.sched_getaffinity(0)
    return set(range(os.cpu_count() or 1))


class RealtimeSession:
    """One bench session: start, watch the bus, stop; usable as a context manager."""

    def __init__(self, options: SessionOptions,
                 listeners: tuple[can.Listener, ...] = ()) -> None:
        """``listeners`` get every frame of the session's bus from its recorder (from the
        recorder's start on, in order, on its write thread): a bus model in this process
        needs no socket of its own, so it loses no frame the recorder has."""
        self.options = options
        self.listeners = listeners
        self.interface, self.channel = choose_bus(options.interface, options.channel)
        self.out_dir = options.out_dir
        self.group = ProcessGroup()
        self.bus: can.BusABC | None = None
        self.recorder: BusRecorder | None = None
        self.qlen: QlenChange | None = None
        self.notes: list[str] = []
        self.summary: dict[str, Any] | None = None
        self.lock = MachineLock()
        self.idle_poll_cpus: list[int] = []
        # refused before anything starts
        self.cpus: CpuPlan = cpu_plan(options.firmware_cpu, options.poll_idle_cpus,
                                      _available_cpus())
        self._stopped = False

    def _path(self, name: str) -> Path:
        return self.out_dir / name

    def _cli(self, command: str, *args: str) -> list[str]:
        return [sys.executable, "-m", CLI_MODULE, command, "--interface", self.interface,
                "--channel", self.channel, *args]

    # ---------------------------------------------------------------------------- start
    def start(self) -> RealtimeSession:
        """Start the recorder, the emulator (and wait until it is up), then the firmware
        (if it runs)."""
        opts = self.options
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SessionError(f"cannot write into {self.out_dir}: {exc.strerror or exc}") from exc
        if opts.lock_timeout_s is not None:
            try:
                waited_s = self.lock.acquire(opts.lock_timeout_s, on_wait=self._waiting)
            except (TimeoutError, RuntimeDirError) as exc:
                raise SessionError(str(exc)) from exc
            if waited_s >= 1.0:
                self.notes.append(f"waited {waited_s:.0f} s for another real-time session")
        try:  # the folder is empty, or --force said an earlier run may go
            remove_run_files(self.out_dir, also=SESSION_FILES)
        except OSError as exc:
            raise SessionError(f"cannot clear {self.out_dir}: {exc.strerror or exc}") from exc
        for name, text in ((MACHINE_FILE, dump_machine(opts.machine)),
                           (CONFIG_FILE, dump_config(opts.firmware))):
            try:
                self._path(name).write_text(text, encoding="utf-8")
            except OSError as exc:
                raise SessionError(f"cannot write {self._path(name)}: "
                                   f"{exc.strerror or exc}") from exc
        if self.interface == "unixcan":
            self.qlen = raise_unix_dgram_qlen(SESSION_QLEN)
            self.notes.append(self.qlen.note)
        try:
            self.bus = can.Bus(interface=self.interface, channel=self.channel)
        except Exception as exc:  # each interface raises its own errors
            raise SessionError(f"cannot open {self.interface}:{self.channel}: {exc}") from exc
        writers: list[can.Listener] = []
        for suffix in opts.log_formats:
            try:
                writers.append(can.Logger(self._path(f"can{suffix}")))
            except OSError as exc:
                raise SessionError(f"cannot write {self._path(f'can{suffix}')}: "
                                   f"{exc.strerror or exc}") from exc
        self.recorder = BusRecorder(self.bus, writers, self.listeners, self.cpus.others).start()
        parent = ("--parent-pid", str(os.getpid()))
        if self.cpus.polled:
            self._poll_idle_cpus(parent)
        if not opts.external_drives:
            self.group.spawn("emulator", self._cli("emulate", *parent, *self._emulate_args()),
                             output=self._path("emulator.out"))
            self._wait_ready()
        if opts.with_firmware:
            self.group.spawn("firmware", self._cli("control", *parent, *self._control_args()),
                             output=self._path("firmware.out"))
        if opts.dashboard:
            self._start_dashboard()
        return self

    def _poll_idle_cpus(self, parent: tuple[str, ...]) -> None:
        """One :mod:`rig.idle_poll` spinner per CPU of the plan's, each up (at
        ``SCHED_IDLE`` on its CPU) before the session goes on."""
        problem = idle_poll.available()
        if problem is not None:
            raise SessionError(f"poll_idle_cpus: {problem}")
        for cpu in self.cpus.polled:
            name = f"idle-poll-cpu{cpu}"
            child = self.group.spawn(name, [sys.executable, "-m", idle_poll.__name__, str(cpu),
                                            *parent], pipe_stdout=True)
            assert child.stdout is not None
            line = child.stdout.readline().decode().strip()
            child.stdout.close()
            if line != idle_poll.READY:
                raise SessionError(f"{name} did not start (exit code {child.wait()})")
            self.idle_poll_cpus.append(cpu)

    def _waiting(self, message: str) -> None:
        self.notes.append(message)
        print(message, file=sys.stderr, flush=True)

    def _emulate_args(self) -> list[str]:
        opts = self.options
        args = ["--seed", str(opts.seed), "--material-factor", repr(opts.material_factor),
                "--machine", str(self._path(MACHINE_FILE)),
                "--parameter-dir", str(self._path("parameters")),
                "--summary", str(self._path("emulator.json")),
                "--ready-file", str(self._path("emulator.ready"))]
        if opts.sync_loss_factor is not None:
            args += ["--sync-loss-factor", repr(opts.sync_loss_factor)]
        return [*args, *self.cpus.cpu_args(self.cpus.others), *opts.emulate_args]

    def _control_args(self) -> list[str]:
        opts = self.options
        args = ["--summary", str(self._path("firmware.json")),
                "--machine", str(self._path(MACHINE_FILE)),
                "--config", str(self._path(CONFIG_FILE)),
                # the firmware computes at the machine's offset after SYNC, as in lockstep
                "--tpdo-wait-us", str(opts.machine.bus.compute_offset_ns // 1000)]
        if opts.duration_s is not None:
            args += ["--duration", repr(opts.duration_s)]
        if opts.max_overruns is not None:
            args += ["--max-overruns", str(opts.max_overruns)]
        if opts.rpdo_deadline_ms is not None:
            args += ["--rpdo-deadline-ms", str(opts.rpdo_deadline_ms)]
        if opts.feedback_loss_cycles is not None:
            args += ["--feedback-loss-cycles", str(opts.feedback_loss_cycles)]
        return [*args, *self.cpus.cpu_args(self.cpus.firmware), *opts.control_args]

    def _wait_ready(self) -> None:
        ready, waiter = self._path("emulator.ready"), threading.Event()
        for _ in range(round(READY_TIMEOUT_S / POLL_S)):
            if ready.exists():
                return
            if not self.group.alive("emulator"):
                raise SessionError("the emulator ended during start-up (exit code "
                                   f"{self.group.exit_codes()['emulator']}); see "
                                   f"{self._path('emulator.out')}")
            waiter.wait(POLL_S)
        raise SessionError(f"the emulator was not up within {READY_TIMEOUT_S:g} s")

    def _start_dashboard(self) -> None:
        child = self.group.spawn("dashboard", self._cli("dashboard"), own_group=False)
        if self.cpus.others is not None:  # off the firmware's CPU (it starts with a render)
            with contextlib.suppress(OSError):
                os.sched_setaffinity(child.pid, self.cpus.others)

    # ---------------------------------------------------------------------------- watch
    def wait_for_frame(self, predicate: Predicate, timeout_s: float,
                       since_s: float | None = None) -> can.Message | None:
        """The first frame (from now, or from ``since_s``) for which ``predicate`` holds."""
        assert self.recorder is not None, "the session is not started"
        return self.recorder.wait_for(predicate, timeout_s, since_s)

    def send(self, msg: can.Message) -> None:
        """Send a frame on the session's bus (as a test or service tool would)."""
        assert self.bus is not None, "the session is not started"
        self.bus.send(msg)

    def lost_frames(self) -> int | None:
        """Frames of the bus the recorder did not receive (its socket's queue overflowed),
        where the bus counts them (``unixcan``); None where it cannot tell."""
        return transport_lost(self.bus)

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Signal child ``name`` (``emulator``, ``firmware``, ``dashboard``)."""
        self.group.signal(name, sig)

    def wait_child(self, name: str, timeout_s: float | None) -> int | None:
        """Wait until child ``name`` ends or the timeout; its exit code (None: still running).

        The wait blocks in one system call (no polling), so this thread does not wake to take
        the interpreter lock from the recorder thread while the session runs.
        """
        child = self.group.children[name]
        if hasattr(os, "pidfd_open"):
            try:
                fd = os.pidfd_open(child.pid)
            except OSError:  # reaped already
                return child.poll()
            try:
                select.select([fd], [], [], timeout_s)
            finally:
                os.close(fd)
            return child.poll()
        try:
            return child.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    # ----------------------------------------------------------------------------- stop
    def stop(self) -> dict[str, Any]:
        """Tear everything down in order and write ``summary.json``; safe to call twice."""
        if self._stopped and self.summary is not None:
            return self.summary
        self._stopped = True
        group = self.group
        try:
            group.terminate("firmware", FIRMWARE_STOP_TIMEOUT_S)
            group.terminate("emulator", CHILD_STOP_TIMEOUT_S)
            if "dashboard" in group.children:  # Ctrl-C: it restores the terminal and quits
                group.signal("dashboard", signal.SIGINT)
                self.wait_child("dashboard", CHILD_STOP_TIMEOUT_S)
                group.terminate("dashboard", CHILD_STOP_TIMEOUT_S)
        finally:
            group.close(CHILD_STOP_TIMEOUT_S)
            recorder_info = self._close_bus()
            if self.interface == "unixcan":
                removed = remove_unixcan_channel(default_directory(), self.channel)
                if removed:
                    self.notes.append(f"removed {len(removed)} stale unixcan socket(s)")
            if self.qlen is not None:
                self.qlen.restore()
            self.lock.release()
        options = self.options
        facts = SessionFacts(
            out_dir=self.out_dir, interface=self.interface, channel=self.channel,
            machine=options.machine, cycles_requested=options.firmware.cycles,
            external_drives=options.external_drives,
            qlen=self.qlen.as_dict() if self.qlen else None, exit_codes=group.exit_codes(),
            pids=group.pids(), process_group=group.pgid, notes=self.notes,
            idle_poll_cpus=self.idle_poll_cpus or None, cpu_plan=self.cpus.as_dict())
        summary = session_summary(facts, recorder_info)
        error = None if self.recorder is None else self.recorder.error
        if error is not None:  # the log stopped short: a full disk, a read-only folder
            logs = ", ".join(str(self._path(f"can{suffix}")) for suffix in self.options.log_formats)
            why = error.strerror if isinstance(error, OSError) and error.strerror else repr(error)
            summary["stopped_by"] = summary.get("stopped_by") or "output error"
            summary["output_error"] = (f"the recording of {logs} stopped: {why}; the log is "
                                       "complete up to there")
            summary["faults"] = [f"output error: {summary['output_error']}", *summary["faults"]]
        self.summary = summary
        try:
            write_json_atomic(self._path("summary.json"), summary)
        except OutputError as exc:
            raise SessionOutputError(f"{exc}; the session's figures are lost") from exc
        return self.summary

    def _close_bus(self) -> dict[str, Any]:
        info: dict[str, Any] = {}
        if self.recorder is not None:
            try:
                self.recorder.stop()
            except OSError as exc:  # a log's last flush: the disk is full
                self.recorder.error = self.recorder.error or exc
            info["frames"] = self.recorder.frames
            info["longest_lag_ms"] = round(self.recorder.max_lag_s * 1e3, 1)
            info["longest_lag_at_s"] = self.recorder.max_lag_at_s
            info["error"] = repr(self.recorder.error) if self.recorder.error else None
        if self.bus is not None:
            lost = self.lost_frames()
            if lost is not None:
                info["receive_gaps"] = lost
            self.bus.shutdown()
        return info

    def __enter__(self) -> RealtimeSession:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.stop()


class StopRequestedError(Exception):
    """A stop signal arrived while the session ran."""


def run_session(options: SessionOptions, timeout_s: float | None = None) -> dict[str, Any]:
    """Run a whole session: start, wait for the firmware to end, tear down; the summary.

    :class:`StopRequestedError`, raised by a signal handler meanwhile, ends the wait early; the
    session is then torn down as usual and the summary notes it.
    """
    session = RealtimeSession(options)
    try:
        session.start()
        session.wait_child("firmware", timeout_s)
    except StopRequestedError:
        session.notes.append("stopped by a signal")
    finally:
        summary = session.stop()
    return summary
