"""Bringing the drives up, without ever blocking: one call per control cycle.

Order, for all drives together: reset communication and wait for every boot-up; check device
type and identity and read the factor group over SDO, then write the configuration (the
homing mode and method first where the axis homes); NMT start and wait for each drive's
TPDO1; walk the CiA 402 states to operation enabled; home; switch to the operating mode.
Any failure names the drive and what was wrong, and nothing moves.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

from controller_fw.config import MODE_HOMING, FirmwareConfig
from controller_fw.node import RemoteDrive
from controller_fw.sdo_client import SdoRequest
from controller_fw.units import AxisScaling
from dbc.cia402 import (
    CMD_ENABLE_OPERATION,
    CMD_FAULT_RESET,
    CMD_SHUTDOWN,
    CMD_SWITCH_ON,
    SW_OP_MODE_12,
    SW_OP_MODE_13,
    SW_TARGET_REACHED,
    PowerState,
    state_from_statusword,
)

NMT_START, NMT_RESET_COMMUNICATION = 0x01, 0x82
CW_HOMING_START = 1 << 4
FACTOR_GROUP = ((0x608F, 1), (0x608F, 2), (0x6091, 1), (0x6091, 2), (0x6092, 1), (0x6092, 2),
                (0x6076, 0))


def enable_command(state: PowerState, reset_phase: bool) -> int:
    """The controlword that moves a drive one transition closer to operation enabled.

    In fault, the fault-reset bit alternates (``reset_phase``) so that every second cycle
    carries a rising edge.
    """
    if state is PowerState.FAULT:
        return CMD_FAULT_RESET if reset_phase else 0
    if state is PowerState.READY_TO_SWITCH_ON:
        return CMD_SWITCH_ON
    if state in (PowerState.SWITCHED_ON, PowerState.OPERATION_ENABLED):
        return CMD_ENABLE_OPERATION
    return CMD_SHUTDOWN


class Step(Enum):
    """Where bring-up is."""

    BOOT = "boot"
    CONFIGURE = "configure"
    START = "start"
    ENABLE = "enable"
    HOMING = "homing"
    SET_MODE = "set mode"
    READY = "ready"


@dataclass
class _Check:
    drive: RemoteDrive
    name: str
    request: SdoRequest
    expected: int | None


Send = Callable[[int, bytes], None]


class Bringup:
    """The bring-up sequence over a set of drives; :meth:`tick` once per cycle."""

    def __init__(self, config: FirmwareConfig, drives: list[RemoteDrive], send: Send) -> None:
        self.config = config
        self.drives = drives
        self.send = send
        self.step = Step.BOOT
        self.error: str | None = None
        self.cycle = 0
        self._step_cycle = 0
        self._checks: list[_Check] = []
        self._factor_reads: dict[int, list[SdoRequest]] = {}
        self._requests: list[tuple[RemoteDrive, SdoRequest]] = []
        self._reset_sent = False
        self._homing_started: set[int] = set()

    @property
    def done(self) -> bool:
        """All drives enabled, homed and in their operating mode."""
        return self.step is Step.READY

    def commands(self) -> dict[int, int]:
        """Controlword per node for this cycle (the cyclic frames carry them)."""
        return self._commands

    def tick(self) -> None:
        """Advance bring-up by one cycle; sets :attr:`error` on failure."""
        self.cycle += 1
        self._commands: dict[int, int] = {d.node_id: 0 for d in self.drives}
        if self.error is not None or self.step is Step.READY:
            return
        handler = {
            Step.BOOT: self._boot,
            Step.CONFIGURE: self._configure,
            Step.START: self._start,
            Step.ENABLE: self._enable,
            Step.HOMING: self._homing,
            Step.SET_MODE: self._set_mode,
        }[self.step]
        handler()

    def _enter(self, step: Step) -> None:
        self.step = step
        self._step_cycle = self.cycle

    def _elapsed(self) -> int:
        return self.cycle - self._step_cycle

    def _fail(self, reason: str) -> None:
        self.error = reason

    def _boot(self) -> None:
        if not self._reset_sent:
            for drive in self.drives:
                drive.booted = False
                self.send(0x000, bytes([NMT_RESET_COMMUNICATION, drive.node_id]))
            self._reset_sent = True
            return
        missing = [d for d in self.drives if not d.booted]
        if not missing:
            self._queue_configuration()
            self._enter(Step.CONFIGURE)
        elif self._elapsed() > self.config.boot_timeout_cycles:
            seconds = self.config.boot_timeout_cycles * self.config.period_s
            self._fail(f"{missing[0].label} sent no boot-up message within {seconds:g} s")

    def _queue_configuration(self) -> None:
        cfg = self.config
        for drive in self.drives:
            sdo, axis = drive.sdo, drive.axis
            self._checks += [
                _Check(drive, "device type 0x1000", sdo.read(0x1000, 0), cfg.device_type),
                _Check(drive, "vendor id 0x1018:1", sdo.read(0x1018, 1), cfg.vendor_id),
                _Check(drive, "product code 0x1018:2", sdo.read(0x1018, 2), axis.product_code),
            ]
            self._factor_reads[drive.node_id] = [sdo.read(i, s) for i, s in FACTOR_GROUP]
            writes = [(w.index, w.subindex, w.value, w.size) for w in axis.writes]
            if axis.homing_method is None:
                writes.append((0x6060, 0, axis.mode, 1))
            else:
                writes += [(0x6098, 0, axis.homing_method, 1), (0x6060, 0, MODE_HOMING, 1)]
            self._requests += [(drive, sdo.write(*w)) for w in writes]

    def _sdo_failure(self) -> str | None:
        everything = [(c.drive, c.request) for c in self._checks] + self._requests
        for drive, request in everything:
            if request.done and request.error is not None:
                return f"{drive.label}: SDO {request.describe()} {request.error}"
        return None

    def _configure(self) -> None:
        failure = self._sdo_failure()
        if failure is not None:
            self._fail(failure)
            return
        if not all(d.sdo.idle for d in self.drives):
            return
        for check in self._checks:
            if check.expected is not None and check.request.result != check.expected:
                self._fail(f"{check.drive.label}: {check.name} is "
                           f"0x{check.request.result or 0:08X}, expected 0x{check.expected:08X}")
                return
        for drive in self.drives:
            values = [int(r.result or 0) for r in self._factor_reads[drive.node_id]]
            try:
                drive.scaling = AxisScaling(*values)
            except ValueError as exc:
                self._fail(f"{drive.label}: factor group {values} is not usable: {exc}")
                return
            self.send(0x000, bytes([NMT_START, drive.node_id]))
        self._enter(Step.START)

    def _start(self) -> None:
        if all(d.feedback.fresh or d.feedback.received_cycles for d in self.drives):
            self._enter(Step.ENABLE)
        elif self._elapsed() > self.config.boot_timeout_cycles:
            silent = next(d for d in self.drives if not d.feedback.received_cycles)
            self._fail(f"{silent.label} sends no TPDO1 after NMT start")

    def _enable(self) -> None:
        ready = True
        for drive in self.drives:
            state = state_from_statusword(drive.feedback.statusword)
            if state is PowerState.OPERATION_ENABLED:
                self._commands[drive.node_id] = CMD_ENABLE_OPERATION
                continue
            ready = False
            if self._elapsed() > self.config.enable_timeout_cycles:
                self._fail(f"{drive.label} did not reach operation enabled "
                           f"(stuck in {state.value})")
                return
            self._commands[drive.node_id] = enable_command(state, self._elapsed() % 2 == 1)
        if ready:
            self._enter(Step.HOMING)

    def _homing(self) -> None:
        homed = True
        for drive in self.drives:
            self._commands[drive.node_id] = CMD_ENABLE_OPERATION
            if drive.axis.homing_method is None:
                continue
            statusword = drive.feedback.statusword
            if state_from_statusword(statusword) is not PowerState.OPERATION_ENABLED:
                self._fail(f"{drive.label} left operation enabled while homing")
                return
            if drive.node_id not in self._homing_started:
                self._homing_started.add(drive.node_id)  # bit 4 low this cycle, high next
                homed = False
                continue
            self._commands[drive.node_id] = CMD_ENABLE_OPERATION | CW_HOMING_START
            if statusword & SW_OP_MODE_13:
                self._fail(f"{drive.label}: homing error (method {drive.axis.homing_method})")
                return
            attained = statusword & SW_OP_MODE_12 and statusword & SW_TARGET_REACHED
            homed = homed and bool(attained) and self._elapsed() > 2
        if homed:
            for drive in self.drives:
                if drive.axis.homing_method is not None:
                    self._requests.append(
                        (drive, drive.sdo.write(0x6060, 0, drive.axis.mode, 1))
                    )
            self._enter(Step.SET_MODE)
        elif self._elapsed() > self.config.homing_timeout_cycles:
            seconds = self.config.homing_timeout_cycles * self.config.period_s
            self._fail(f"homing did not finish within {seconds:g} s")

    def _set_mode(self) -> None:
        for drive in self.drives:
            self._commands[drive.node_id] = CMD_ENABLE_OPERATION
        failure = self._sdo_failure()
        if failure is not None:
            self._fail(failure)
        elif all(d.sdo.idle for d in self.drives):
            self._enter(Step.READY)
