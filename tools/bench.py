"""``broach bench``: the machine in lockstep, every frame over CAN.

Controller, both drives and their plants step one period at a time in one thread on a
``lockstep`` bus; every frame goes through ``can.BusABC`` and the contract's codec, and a
logger on the same bus writes the CAN log with python-can's writers. The same seed gives the
same log, byte for byte.
"""

from __future__ import annotations

import json
import time
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import can
import numpy as np

from controller_fw.config import FirmwareConfig
from controller_fw.control import CONTROLLER_NAMES
from controller_fw.firmware import Firmware
from controller_fw.status import Phase
from drive_emulator.config import lift_drive_config, main_drive_config
from drive_emulator.drive import ERROR_CODES, ServoDrive, compile_drive_kernels
from drive_emulator.plant import AxisParams, BroachParams, CuttingLoad, WorkpieceParams
from tools.args import StopRequest, interrupts_at_cycle_ends
from tools.summary import stroke_end_metrics, stroke_summary
from tools.trace import Trace
from transports.lockstep import LockstepBus, free_channel

PERIOD_NS = 1_000_000
COMPUTE_OFFSET_NS = 600_000
"""The firmware computes this long after SYNC (as the real-time runner waits for TPDOs), so
frames delayed by less than this still make the cycle. The drives are serviced again at that
point only while a fault injector may be holding frames back: otherwise nothing can reach them
in between, and one plant call per period gives the same result."""
BOOT_ALLOWANCE_S = 5.0
CONTROLLERS = CONTROLLER_NAMES


@dataclass(frozen=True)
class PlantVariation:
    """Scale factors on the main axis's plant, for robustness runs (1.0 = nominal).

    Attributes:
        mass: moving mass of the ram, tool and workpiece.
        friction: every friction term (motor Coulomb, static, viscous; guide).
        stiffness: axial stiffness of the screw (damping scaled to keep ζ).
        tooth_scatter: relative standard deviation of the per-tooth force (absolute, not a
            factor; None keeps the workpiece default).
    """

    mass: float = 1.0
    friction: float = 1.0
    stiffness: float = 1.0
    tooth_scatter: float | None = None

    def __post_init__(self) -> None:
        for name in ("mass", "friction", "stiffness"):
            if not getattr(self, name) > 0:
                raise ValueError(f"plant variation {name} must be > 0, got {getattr(self, name)}")

    def apply(self, axis: AxisParams) -> AxisParams:
        """The axis with these factors applied."""
        f = self.friction
        return replace(
            axis,
            moving_mass_kg=axis.moving_mass_kg * self.mass,
            stiffness_n_m=axis.stiffness_n_m * self.stiffness,
            damping_n_s_m=axis.damping_n_s_m * (self.stiffness * self.mass) ** 0.5,
            coulomb_torque_nm=axis.coulomb_torque_nm * f,
            static_torque_nm=axis.static_torque_nm * f,
            viscous_nm_s_rad=axis.viscous_nm_s_rad * f,
            guide_friction_coefficient=axis.guide_friction_coefficient * f,
            guide_friction_offset_n=axis.guide_friction_offset_n * f,
        )


@dataclass(frozen=True)
class BenchOptions:
    """What a bench run does; every field has the default of ``broach bench``."""

    seed: int = 1
    stroke_mm: float = 1235.0
    cut_speed_mm_s: float = 100.0
    return_speed_mm_s: float = 200.0
    material_factor: float = 1.0
    duration_s: float | None = None
    out_dir: Path | None = None
    log_formats: tuple[str, ...] = (".log",)
    controller: str = "asmpid"
    cycles: int = 1
    machine_cycle: bool = False
    trace: bool = True
    plant: PlantVariation = field(default_factory=PlantVariation)
    firmware: FirmwareConfig = field(default_factory=FirmwareConfig)

    def firmware_config(self) -> FirmwareConfig:
        """The firmware configuration these options describe."""
        base = self.firmware
        stroke = replace(
            base.stroke,
            stroke_m=self.stroke_mm / 1e3,
            cut=replace(base.stroke.cut, velocity_m_s=self.cut_speed_mm_s / 1e3),
            ret=replace(base.stroke.ret, velocity_m_s=self.return_speed_mm_s / 1e3),
        )
        lift = base.lift if self.machine_cycle else None
        controller = replace(base.controller, type=self.controller)
        return replace(base, stroke=stroke, cycles=self.cycles, lift=lift,
                       controller=controller)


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


class LockstepBench:
    """Firmware, the drives and a logger on one lockstep channel."""

    def __init__(self, options: BenchOptions, with_drive: bool = True) -> None:
        self.options = options
        config = options.firmware_config()
        self.channel = free_channel("bench")
        self.fw_bus = LockstepBus(channel=self.channel)
        self.log_bus = LockstepBus(channel=self.channel)
        self.buses = [self.fw_bus, self.log_bus]
        self.clock = self.fw_bus.clock
        plant = options.plant
        workpiece = WorkpieceParams(material_factor=options.material_factor)
        if plant.tooth_scatter is not None:
            workpiece = replace(workpiece, tooth_scatter=plant.tooth_scatter)
        cutting = CuttingLoad(BroachParams(), workpiece, seed=options.seed)
        self.drives: list[ServoDrive] = []
        if with_drive:
            main = main_drive_config(cutting)
            main = replace(main, axis=plant.apply(main.axis))
            self.drives.append(self._drive(main))
            if config.lift is not None:
                lift = replace(lift_drive_config(), start_position_m=config.cycle.lift_park_m)
                self.drives.append(self._drive(lift))
        self.firmware = Firmware(self.fw_bus, self.clock, config)
        duration_s = options.duration_s
        if duration_s is None:
            cycles = max(config.cycles, 1)
            duration_s = self.firmware.sequencer.planned_cycle_s * 1.2 * cycles + BOOT_ALLOWANCE_S
        self.max_cycles = round(duration_s * 1e9 / PERIOD_NS)
        self.trace = Trace(self.max_cycles if options.trace else 0)
        self.cycles = 0
        self.keep_frames = False
        self.frames: list[can.Message] = []

    def _drive(self, config: Any) -> ServoDrive:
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

    def step(self, writers: list[can.Listener] | None = None) -> int:
        """Run one control period: SYNC, drives, firmware, logger; return the time, ns."""
        now_ns = self.clock.advance_to_ns(self.cycles * PERIOD_NS)
        self.cycles += 1
        fw = self.firmware
        fw.sync()
        drives = self.drives
        for drive in drives:
            drive.service()
        if drives and self.trace.capacity:
            self.trace.sample_plant(drives[0], drives[1] if len(drives) > 1 else None)
        self.clock.advance_to_ns(now_ns + COMPUTE_OFFSET_NS)
        for drive in drives:
            if drive.injector is not None:
                drive.service()
        fw.cycle()
        log_bus = self.log_bus
        while (msg := log_bus.recv(0.0)) is not None:
            if self.keep_frames:
                self.frames.append(msg)
            for writer in writers or ():
                writer.on_message_received(msg)
        return now_ns

    def run(self, writers: list[can.Listener], stop: StopRequest | None = None) -> float:
        """Run until the cycles are done, a fault, the duration or ``stop`` is requested
        (checked at the end of each cycle, so every log has every frame of the cycles run);
        return wall seconds."""
        fw, trace = self.firmware, self.trace
        if not self.drives:
            raise ValueError("a bench run needs its drives (with_drive=True)")
        status = fw.status
        stop = stop or StopRequest()
        started = time.perf_counter()
        while self.cycles < self.max_cycles and not stop.requested:
            now_ns = self.step(writers)
            if status.phase is Phase.RUN or status.phase is Phase.DONE:
                trace.record(now_ns / 1e9, fw)
            if status.phase in (Phase.DONE, Phase.FAULT, Phase.ESTOP):
                break
        return time.perf_counter() - started


def run_bench(options: BenchOptions) -> BenchResult:
    """Run the bench; write its folder when ``options.out_dir`` is set.

    Interrupted (Ctrl-C or SIGTERM, taken at the end of a cycle), the logs are closed
    complete, the summary and trace of what ran are written with ``"interrupted": true``,
    and KeyboardInterrupt is raised.
    """
    bench = LockstepBench(options)
    writers: list[can.Listener] = []
    out_dir = options.out_dir
    started = time.perf_counter()
    with interrupts_at_cycle_ends() as stop:
        try:
            if out_dir is not None:
                out_dir.mkdir(parents=True, exist_ok=True)
                writers = [can.Logger(out_dir / f"can{suffix}") for suffix in options.log_formats]
            wall_s = bench.run(writers, stop)
            interrupted = stop.requested
        except KeyboardInterrupt:  # raised by a listener, or where signals were not deferred
            interrupted = stop.requested = True
            wall_s = time.perf_counter() - started
        finally:
            for writer in writers:
                writer.stop()
            bench.close()
        summary = _summary(bench, wall_s)
        summary["interrupted"] = interrupted
        if interrupted:
            summary["faults"] = ["interrupted", *summary["faults"]]
        if out_dir is not None:
            (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
            bench.trace.save_npz(str(out_dir / "trace.npz"))
    if stop.requested:
        raise KeyboardInterrupt
    return BenchResult(summary, bench.trace, bench.firmware, bench.drives, out_dir)


def _summary(bench: LockstepBench, wall_s: float) -> dict[str, Any]:
    fw = bench.firmware
    status, seq = fw.status, fw.sequencer
    simulated_s = status.cycle * PERIOD_NS / 1e9
    faults = [status.fault] if status.fault else []
    for drive in bench.drives:
        faults += [f"node {drive.node_id} EMCY 0x{code:04X} "
                   f"{ERROR_CODES.get(code, ('',))[0]}".rstrip()
                   for _, code in drive.emcy_log if code]
    if status.phase is not Phase.DONE and not faults:
        faults.append(f"not finished within {bench.max_cycles * PERIOD_NS / 1e9:g} s")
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
        "seed": bench.options.seed,
        "faults": faults,
    })
    return summary


def _energy_kj(trace: Trace) -> float:
    """Mechanical energy the main motor delivered (motoring only, no regeneration), kJ."""
    power_w = trace.column("motor_torque_nm") * trace.column("motor_speed_rad_s")
    return float(np.sum(np.clip(power_w, 0.0, None))) * 1e-3 / 1e3
