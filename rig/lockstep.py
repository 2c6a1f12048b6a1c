"""The machine in lockstep, every frame over CAN: what ``broach bench`` runs.

Controller, the drives of the machine description and their plants step one period at a time
in one thread on a ``lockstep`` bus, driven by the firmware's cycle runner
(:class:`~controller_fw.runner.CycleRunner`) under the virtual wait policy; every frame goes
through ``can.BusABC`` and the contract's codec, and a logger on the same bus writes the CAN
log with python-can's writers. The same seed gives the same log, byte for byte.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from datetime import datetime
from pathlib import Path
from typing import Any

import can
import numpy as np

from controller_fw.config import FirmwareConfig
from controller_fw.control import CONTROLLER_NAMES
from controller_fw.firmware import Firmware
from controller_fw.runner import CycleRunner, VirtualWait
from controller_fw.status import Phase
from dbc import MachineDescription, load_machine
from dbc.machine_file import variant
from drive_emulator.config import DriveConfig
from drive_emulator.drive import ERROR_CODES, ServoDrive, compile_drive_kernels
from drive_emulator.machine import drive_configs, workpiece
from drive_emulator.plant import PlantVariation
from rig.cycle_ends import CHECK_EVERY_CYCLES, StopRequest, interrupts_at_cycle_ends
from rig.errors import RigError
from rig.log_io import OutputError, dated_writer, write_json_atomic
from rig.summary import stroke_end_metrics, stroke_summary
from rig.trace import Trace
from transports.clock import VirtualClock
from transports.lockstep import LockstepBus, free_channel

BOOT_ALLOWANCE_S = 5.0
CONTROLLERS = CONTROLLER_NAMES

Progress = Callable[["LockstepBench"], None]
"""Called by the loop with the bench now and then; it must not touch the bus."""

__all__ = ["BenchOptions", "BenchResult", "LockstepBench", "OutputStopped", "PlantVariation",
           "run_bench"]


@dataclass(frozen=True)
class BenchOptions:
    """What a bench run does; a field left at None keeps the machine's or the configuration's.

    Attributes:
        seed: seed of the workpiece's per-tooth scatter.
        machine: the machine description.
        firmware: the firmware configuration.
        stroke_mm: the cutting axis's stroke (None: the machine's).
        cut_speed_mm_s: the cutting speed (None: the machine's).
        return_speed_mm_s: the return speed (None: the machine's).
        material_factor: the workpiece's material factor Kw.
        duration_s: stop after this much simulated time (None: the planned cycles and more).
        out_dir: the run folder to write (None: nothing written).
        log_formats: CAN log suffixes.
        start_time: the date of the logs' time 0, recorded in the summary; a fixed one gives
            byte-identical logs for the same seed. None: undated logs whose timestamps are the
            simulated seconds, as the trace's (``broach bench`` gives the wall clock at start).
        controller: the position controller (None: the configuration's).
        cycles: machine cycles (None: the configuration's).
        machine_cycle: the whole machine cycle; False runs the cutting axis alone (no other
            axis, no clamp).
        trace: keep the per-cycle trace.
        plant: scale factors on the cutting axis's plant.
        write_pdos: the firmware configures the PDOs (False: it only verifies them).
        drives: the emulated drives (None: the machine description's, with the seed's
            workpiece and ``plant``), for a drive that differs from the description's.
    """

    seed: int = 1
    machine: MachineDescription = field(default_factory=load_machine)
    firmware: FirmwareConfig = field(default_factory=FirmwareConfig)
    stroke_mm: float | None = None
    cut_speed_mm_s: float | None = None
    return_speed_mm_s: float | None = None
    material_factor: float = 1.0
    duration_s: float | None = None
    out_dir: Path | None = None
    log_formats: tuple[str, ...] = (".log",)
    start_time: datetime | None = None
    controller: str | None = None
    cycles: int | None = None
    machine_cycle: bool = False
    trace: bool = True
    plant: PlantVariation = field(default_factory=PlantVariation)
    write_pdos: bool = True
    drives: tuple[DriveConfig, ...] | None = None

    def machine_description(self) -> MachineDescription:
        """The machine these options run: the stroke and speeds given, and the cutting axis
        alone unless ``machine_cycle``."""
        return variant(self.machine, stroke_only=not self.machine_cycle,
                       stroke_m=_metres(self.stroke_mm),
                       cut_speed_m_s=_metres(self.cut_speed_mm_s),
                       return_speed_m_s=_metres(self.return_speed_mm_s))

    def firmware_config(self) -> FirmwareConfig:
        """The firmware configuration with the cycles and controller given."""
        config = self.firmware
        if self.cycles is not None:
            config = replace(config, cycles=self.cycles)
        if self.controller is not None:
            config = replace(config, controller=replace(config.controller, type=self.controller))
        return config


@dataclass
class BenchResult:
    """The outcome of a run: its figures, its trace and where it was written."""

    summary: dict[str, Any]
    trace: Trace
    firmware: Firmware
    drives: list[ServoDrive]
    out_dir: Path | None

    @property
    def drive(self) -> ServoDrive:
        """The main drive."""
        return self.drives[0]


class LockstepWait(VirtualWait):
    """The virtual wait policy with the emulated drives in it: while the firmware waits for
    the compute offset, the drives take SYNC, step their plants and answer (the trace samples
    the plants at SYNC)."""

    def __init__(self, clock: VirtualClock, drives: list[ServoDrive], trace: Trace) -> None:
        super().__init__(clock)
        self.drives, self.trace = drives, trace

    def feedback(self, deadline_ns: int, sync_ns: int, skipped: int, cutoff_ns: int) -> None:
        """Service the drives, advance to the cut-off; there the drives are serviced again
        only while a fault injector may be holding frames back: otherwise nothing can reach
        them in between, and one plant call per period gives the same result."""
        drives = self.drives
        for drive in drives:
            drive.service()
        if drives and self.trace.capacity:
            self.trace.sample_plant(drives)
        self.clock.advance_to_ns(cutoff_ns)
        for drive in drives:
            if drive.injector is not None:
                drive.service()


class LockstepBench:
    """Firmware, the drives and a logger on one lockstep channel, run by the firmware's
    :class:`~controller_fw.runner.CycleRunner` under the virtual wait policy: while the
    firmware waits for the compute offset (the machine description's), the drives take SYNC,
    step their plants and answer; the logger takes the cycle's frames after it."""

    def __init__(self, options: BenchOptions, with_drive: bool = True) -> None:
        self.options = options
        self.machine = machine = options.machine_description()
        config = options.firmware_config()
        self.period_ns = machine.bus.period_ns
        self.channel = free_channel("bench")
        self.fw_bus = LockstepBus(channel=self.channel)
        self.log_bus = LockstepBus(channel=self.channel)
        self.buses = [self.fw_bus, self.log_bus]
        self.clock = self.fw_bus.clock
        plant = options.plant
        cutting = workpiece(options.seed, options.material_factor, plant.tooth_scatter)
        self.drives: list[ServoDrive] = []
        if with_drive:
            configs = options.drives or drive_configs(machine, cutting, plant)
            for drive_config in configs:
                self.drives.append(self._drive(drive_config))
        self.firmware = Firmware(self.fw_bus, self.clock, machine, config,
                                 write_pdos=options.write_pdos)
        duration_s = options.duration_s
        if duration_s is None:
            cycles = max(config.cycles, 1)
            duration_s = self.firmware.sequencer.planned_cycle_s * 1.2 * cycles + BOOT_ALLOWANCE_S
        self.max_cycles = round(duration_s * 1e9 / self.period_ns)
        self.trace = Trace(self.max_cycles if options.trace else 0, machine)
        self.runner = CycleRunner(self.firmware,
                                  LockstepWait(self.clock, self.drives, self.trace),
                                  self.clock.now_ns())
        self.cycles = 0
        self.keep_frames = False
        self.frames: list[can.Message] = []

    def _drive(self, config: DriveConfig) -> ServoDrive:
        compile_drive_kernels(config)  # not in the run's wall time (a fresh install compiles)
        bus = LockstepBus(channel=self.channel)
        self.buses.append(bus)
        return ServoDrive(bus, self.clock, config)

    @property
    def drive(self) -> ServoDrive | None:
        """The main drive, if present."""
        return self.drives[0] if self.drives else None

    def close(self) -> None:
        """Leave the lockstep channel."""
        for bus in self.buses:
            bus.shutdown()

    @property
    def compute_offset_ns(self) -> int:
        """When after SYNC the firmware computes (the machine description's), ns."""
        return self.runner.compute_offset_ns

    def step(self, writers: list[can.Listener] | None = None) -> int:
        """Run one control period: SYNC, drives, firmware, logger; return the time, ns."""
        now_ns = self.runner.step()
        self.cycles += 1
        frames = self.log_bus.drain()
        if self.keep_frames:
            self.frames += frames
        if writers:
            for msg in frames:  # frame by frame, so that every log stops at the same frame
                for writer in writers:
                    writer.on_message_received(msg)
        return now_ns

    def run(self, writers: list[can.Listener], stop: StopRequest | None = None,
            progress: Progress | None = None) -> float:
        """Run until the cycles are done, a fault, the duration or ``stop`` is requested
        (checked at the end of each cycle, so every log has every frame of the cycles run);
        return wall seconds. ``progress`` is called every ``CHECK_EVERY_CYCLES`` cycles."""
        fw, trace = self.firmware, self.trace
        if not self.drives:
            raise ValueError("a bench run needs its drives (with_drive=True)")
        status = fw.status
        stop = stop or StopRequest()
        started = time.perf_counter()
        progress_mask = CHECK_EVERY_CYCLES - 1
        run, done, ended = Phase.RUN, Phase.DONE, (Phase.DONE, Phase.FAULT, Phase.ESTOP)
        while self.cycles < self.max_cycles and not stop.requested:
            now_ns = self.step(writers)
            phase = status.phase
            if phase is run or phase is done:
                trace.record(now_ns / 1e9, fw)
            if progress is not None and not self.cycles & progress_mask:
                progress(self)
            if phase in ended:
                break
        return time.perf_counter() - started


class OutputStopped(RigError):  # noqa: N818 - it says why the run stopped
    """A run stopped because one of its files could not be written (a full disk, a read-only
    folder): ``broach`` exits 2 naming the file. What ran is in the run folder as far as it
    could be written; ``summary`` is the run's summary (with ``"stopped_by"`` and
    ``"output_error"``) and ``message`` names the file and what became of the others."""

    def __init__(self, message: str, summary: dict[str, Any]) -> None:
        super().__init__(message)
        self.message, self.summary = message, summary


class _WriteFailed(Exception):  # noqa: N818 - carries the OSError of the logs to run_bench
    def __init__(self, paths: list[Path], error: OSError) -> None:
        names = ", ".join(str(path) for path in paths)
        super().__init__(f"cannot write {names}: {error.strerror or error}")
        self.paths, self.error = paths, error


class _Log:
    """One log file of a run and its writer (the writer is called directly per frame: the
    loop's only I/O, whose OSError :func:`run_bench` names with the run's log paths)."""

    def __init__(self, path: Path, start_time: datetime | None) -> None:
        self.path = path
        try:
            self.writer: can.Listener = (can.Logger(path) if start_time is None
                                         else dated_writer(path, start_time))
        except OSError as exc:
            raise _WriteFailed([path], exc) from exc

    def stop(self) -> None:
        """Flush and close the log."""
        try:
            self.writer.stop()
        except OSError as exc:
            raise _WriteFailed([self.path], exc) from exc


def run_bench(options: BenchOptions, progress: Progress | None = None) -> BenchResult:
    """Run the bench; write its folder when ``options.out_dir`` is set; ``progress`` (e.g.
    the command line's progress line) is called as the loop goes.

    Interrupted (Ctrl-C or SIGTERM, taken at the end of a cycle), the logs are closed
    complete, the summary and trace of what ran are written with ``"interrupted": true``,
    and KeyboardInterrupt is raised.

    A file that cannot be written (a full disk, a read-only folder) stops the run at that
    frame: every log is flushed and closed as far as the disk takes it, the summary says
    ``"stopped_by": "output error"`` and why, the trace is written if it can be, and
    :class:`OutputStopped` is raised naming the file.
    """
    bench = LockstepBench(options)
    logs: list[_Log] = []
    out_dir = options.out_dir
    started = time.perf_counter()
    start_time = options.start_time
    failures: list[str] = []
    with interrupts_at_cycle_ends() as stop:
        try:
            if out_dir is not None:
                try:
                    out_dir.mkdir(parents=True, exist_ok=True)
                except OSError as exc:
                    raise _WriteFailed([out_dir], exc) from exc
                for suffix in options.log_formats:
                    logs.append(_Log(out_dir / f"can{suffix}", start_time))
            try:
                wall_s = bench.run([log.writer for log in logs], stop, progress)
            except OSError as exc:  # a log's write: the loop does no other I/O
                raise _WriteFailed([log.path for log in logs], exc) from exc
            interrupted = stop.requested
        except KeyboardInterrupt:  # raised by a listener, or where signals were not deferred
            interrupted = stop.requested = True
            wall_s = time.perf_counter() - started
        except _WriteFailed as exc:
            failures.append(str(exc))
            interrupted = False
            wall_s = time.perf_counter() - started
        finally:
            for log in logs:
                try:
                    log.stop()
                except _WriteFailed as exc:
                    failures.append(str(exc))
            bench.close()
        summary = _summary(bench, wall_s)
        summary["interrupted"] = interrupted
        summary["start_time"] = (None if start_time is None
                                 else start_time.isoformat(timespec="milliseconds"))
        if interrupted:
            summary["faults"] = ["interrupted", *summary["faults"]]
        if failures:
            summary["stopped_by"] = "output error"
            summary["output_error"] = failures[0]
            summary["faults"] = [f"output error: {failures[0]}", *summary["faults"]]
        if out_dir is not None and out_dir.is_dir():
            failures += _write_run_files(out_dir, summary, bench.trace)
    if stop.requested:
        raise KeyboardInterrupt
    if failures:
        raise OutputStopped(_stopped_message(out_dir, summary, failures), summary)
    return BenchResult(summary, bench.trace, bench.firmware, bench.drives, out_dir)


def _write_run_files(out_dir: Path, summary: dict[str, Any], trace: Trace) -> list[str]:
    """Write ``summary.json`` (whole or not at all) and ``trace.npz``; what failed, named."""
    failed = []
    try:
        write_json_atomic(out_dir / "summary.json", summary)
    except OutputError as exc:
        failed.append(str(exc))
    trace_path = out_dir / "trace.npz"
    try:
        trace.save_npz(str(trace_path))
    except OSError as exc:
        trace_path.unlink(missing_ok=True)  # a trace cut short is worse than none
        failed.append(f"cannot write {trace_path}: {exc.strerror or exc}")
    return failed


def _stopped_message(out_dir: Path | None, summary: dict[str, Any], failures: list[str]) -> str:
    where = f"{summary['simulated_s']:g} s"
    said = ("; the summary says why" if out_dir is not None
            and not any("summary.json" in failure for failure in failures) else "")
    rest = "".join(f"; {failure}" for failure in failures[1:])
    return f"{failures[0]}; the run stopped at {where}{rest}{said}"


def _summary(bench: LockstepBench, wall_s: float) -> dict[str, Any]:
    fw = bench.firmware
    status, seq = fw.status, fw.sequencer
    simulated_s = status.cycle * bench.period_ns / 1e9
    faults = [status.fault] if status.fault else []
    for drive in bench.drives:
        faults += [f"node {drive.node_id} EMCY 0x{code:04X} "
                   f"{ERROR_CODES.get(code, ('',))[0]}".rstrip()
                   for _, code in drive.emcy_log if code]
    duration_reached = (bench.options.duration_s is not None
                        and bench.cycles >= bench.max_cycles)
    if status.phase is not Phase.DONE and not faults and not duration_reached:
        faults.append(f"not finished within {bench.max_cycles * bench.period_ns / 1e9:g} s")
    summary = stroke_summary(bench.trace)
    summary.update(stroke_end_metrics(bench.trace))
    run_s = ((status.done_ns - status.run_start_ns) / 1e9
             if status.done_ns is not None and status.run_start_ns is not None
             else float("nan"))
    step_s: dict[str, list[float]] = defaultdict(list)
    for _, name, seconds in seq.step_durations_s:
        step_s[name].append(seconds)
    cycle_s = sum(seconds for _, name, seconds in seq.step_durations_s if name != "prepare")
    summary.update({
        "cycle_time_s": cycle_s / seq.cycles_completed if seq.cycles_completed else run_s,
        "planned_cycle_time_s": seq.planned_cycle_s,
        "cycles_completed": seq.cycles_completed,
        "phase_durations_s": {name: float(np.mean(v)) for name, v in step_s.items()},
        "energy_per_cycle_kj": _energy_kj(bench.trace) / max(seq.cycles_completed, 1),
        "boot_time_s": (status.run_start_ns or 0) / 1e9,
        "simulated_s": simulated_s,
        "wall_s": wall_s,
        "realtime_factor": simulated_s / wall_s if wall_s > 0 else float("inf"),
        "us_per_cycle": wall_s / max(status.cycle, 1) * 1e6,
        "controller": fw.controller.name,
        "machine": bench.machine.name,
        "sync_period_us": bench.machine.bus.sync_period_us,
        "seed": bench.options.seed,
        "stopped_at_s": simulated_s if duration_reached and status.phase is not Phase.DONE
        else None,
        "faults": faults,
    })
    return summary


def _metres(value_mm: float | None) -> float | None:
    return None if value_mm is None else value_mm / 1e3


def _energy_kj(trace: Trace) -> float:
    """Mechanical energy the main motor delivered (motoring only, no regeneration), kJ."""
    power_w = trace.column("motor_torque_nm") * trace.column("motor_speed_rad_s")
    return float(np.sum(np.clip(power_w, 0.0, None))) * 1e-3 / 1e3
