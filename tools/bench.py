"""``broach bench``: the broaching stroke in lockstep, every frame over CAN.

Controller, drive and plant step one period at a time in one thread on a ``lockstep`` bus;
every frame goes through ``can.BusABC`` and the contract's codec, and a logger on the same bus
writes the CAN log with python-can's writers. The same seed gives the same log, byte for byte.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import can

from controller_fw.config import FirmwareConfig
from controller_fw.firmware import Firmware, Phase
from controller_fw.trajectory import StrokeSpec
from drive_emulator.config import main_drive_config
from drive_emulator.drive import ERROR_CODES, ServoDrive
from drive_emulator.plant import BroachParams, CuttingLoad, WorkpieceParams
from tools.summary import stroke_summary
from tools.trace import Trace
from transports.lockstep import LockstepBus, free_channel

PERIOD_NS = 1_000_000
BOOT_ALLOWANCE_S = 3.0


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
    firmware: FirmwareConfig = field(default_factory=FirmwareConfig)

    def stroke(self) -> StrokeSpec:
        """The stroke these options describe."""
        base = self.firmware.stroke
        return replace(
            base,
            stroke_m=self.stroke_mm / 1e3,
            cut=replace(base.cut, velocity_m_s=self.cut_speed_mm_s / 1e3),
            ret=replace(base.ret, velocity_m_s=self.return_speed_mm_s / 1e3),
        )


@dataclass
class BenchResult:
    """The outcome of a run: its figures, its trace and where it was written."""

    summary: dict[str, Any]
    trace: Trace
    firmware: Firmware
    drive: ServoDrive
    out_dir: Path | None


class LockstepBench:
    """Firmware, one main drive and a logger on one lockstep channel."""

    def __init__(self, options: BenchOptions, with_drive: bool = True) -> None:
        self.options = options
        self.channel = free_channel("bench")
        self.fw_bus = LockstepBus(channel=self.channel)
        self.log_bus = LockstepBus(channel=self.channel)
        self.buses = [self.fw_bus, self.log_bus]
        self.clock = self.fw_bus.clock
        cutting = CuttingLoad(
            BroachParams(), WorkpieceParams(material_factor=options.material_factor),
            seed=options.seed,
        )
        self.drive: ServoDrive | None = None
        if with_drive:
            drive_bus = LockstepBus(channel=self.channel)
            self.buses.append(drive_bus)
            self.drive = ServoDrive(drive_bus, self.clock, main_drive_config(cutting))
        stroke = options.stroke()
        self.firmware = Firmware(self.fw_bus, self.clock,
                                 replace(options.firmware, stroke=stroke))
        duration_s = options.duration_s
        if duration_s is None:
            duration_s = self.firmware.plan.duration_s + BOOT_ALLOWANCE_S
        self.max_cycles = round(duration_s * 1e9 / PERIOD_NS)
        self.trace = Trace(self.max_cycles)
        self.cycles = 0
        self.keep_frames = False
        self.frames: list[can.Message] = []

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
        if self.drive is not None:
            self.drive.service()
        fw.cycle()
        log_bus = self.log_bus
        while (msg := log_bus.recv(0.0)) is not None:
            if self.keep_frames:
                self.frames.append(msg)
            for writer in writers or ():
                writer.on_message_received(msg)
        return now_ns

    def run(self, writers: list[can.Listener]) -> float:
        """Run until the stroke is done, a fault, or the duration; return wall seconds."""
        fw, drive, trace = self.firmware, self.drive, self.trace
        if drive is None:
            raise ValueError("a bench run needs its drive (with_drive=True)")
        status = fw.status
        started = time.perf_counter()
        while self.cycles < self.max_cycles:
            now_ns = self.step(writers)
            if status.phase is Phase.RUN or status.phase is Phase.DONE:
                trace.record(now_ns / 1e9, fw, drive)
            if status.phase is Phase.DONE or status.phase is Phase.FAULT:
                break
        return time.perf_counter() - started


def run_bench(options: BenchOptions) -> BenchResult:
    """Run one lockstep stroke; write its folder when ``options.out_dir`` is set."""
    bench = LockstepBench(options)
    writers: list[can.Listener] = []
    out_dir = options.out_dir
    try:
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            writers = [can.Logger(out_dir / f"can{suffix}") for suffix in options.log_formats]
        wall_s = bench.run(writers)
    finally:
        for writer in writers:
            writer.stop()
        bench.close()
    fw, drive = bench.firmware, bench.drive
    assert drive is not None
    status = fw.status
    simulated_s = fw.status.cycle * PERIOD_NS / 1e9
    faults = [status.fault] if status.fault else []
    faults += [f"node {drive.node_id} EMCY 0x{code:04X} {ERROR_CODES.get(code, ('',))[0]}"
               for _, code in drive.emcy_log if code]
    if status.phase is not Phase.DONE and not faults:
        faults.append(f"stroke not finished within {bench.max_cycles * PERIOD_NS / 1e9:g} s")
    summary = stroke_summary(bench.trace)
    cycle_time_s = ((status.done_ns - status.run_start_ns) / 1e9
                    if status.done_ns is not None and status.run_start_ns is not None
                    else float("nan"))
    summary.update({
        "cycle_time_s": cycle_time_s,
        "planned_cycle_time_s": fw.plan.duration_s,
        "boot_time_s": (status.run_start_ns or 0) / 1e9,
        "simulated_s": simulated_s,
        "wall_s": wall_s,
        "realtime_factor": simulated_s / wall_s if wall_s > 0 else float("inf"),
        "us_per_cycle": wall_s / max(status.cycle, 1) * 1e6,
        "seed": options.seed,
        "faults": faults,
    })
    if out_dir is not None:
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        bench.trace.save_npz(str(out_dir / "trace.npz"))
    return BenchResult(summary, bench.trace, fw, drive, out_dir)

