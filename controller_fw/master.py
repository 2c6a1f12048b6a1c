"""Bringing the drives up, without ever blocking: one call per control cycle.

Order, for all drives together: NMT reset node and wait for every boot-up (so a drive left in
fault or half-configured by a previous session starts from power-on); configure each drive by
SDO from the machine description (:mod:`controller_fw.configure`: identity, factor group,
DCF, standard writes, every PDO by the CiA 301 procedure, read-back, mode); NMT start and wait
for each drive's cyclic TPDO; walk the CiA 402 states to operation enabled; home; switch to the
operating mode. Any failure names the drive, the object and what was wrong, and nothing moves.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import Enum

from controller_fw.configure import SdoStep, configuration
from controller_fw.node import RemoteDrive
from controller_fw.sdo_client import SdoRequest
from dbc.cia301 import FunctionCode, NmtCommand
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
from dbc.machine import MachineDescription

CW_HOMING_START = 1 << 4
Send = Callable[[int, bytes], None]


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


class DriveConfiguration:
    """The SDO conversation that configures one drive, one transfer at a time.

    Each answer is judged as it comes; the first abort (not tolerated), wrong value or
    timeout ends the conversation with :attr:`error`, so nothing is written after it.
    """

    def __init__(self, drive: RemoteDrive, steps: list[SdoStep]) -> None:
        self.drive = drive
        self.steps = steps
        self.next = 0
        self.request: SdoRequest | None = None
        self.error: str | None = None

    @property
    def done(self) -> bool:
        """Every transfer answered as it should be."""
        return self.error is None and self.next >= len(self.steps) and self.request is None

    def tick(self) -> None:
        """Judge the answer in, queue the next transfer."""
        if self.error is not None:
            return
        request = self.request
        if request is not None:
            if not request.done:
                return
            self.error = self._judge(self.steps[self.next], request)
            if self.error is not None:
                return
            self.request = None
            self.next += 1
        if self.next < len(self.steps):
            step, sdo = self.steps[self.next], self.drive.sdo
            self.request = (sdo.read(step.index, step.subindex, step.signed) if step.write is None
                            else sdo.write(step.index, step.subindex, step.write, step.size))

    def _judge(self, step: SdoStep, request: SdoRequest) -> str | None:
        label = self.drive.label
        if request.error is not None:
            if request.abort_code is not None and request.abort_code in step.tolerate:
                return None
            return f"{label}: {step.what}: SDO {request.describe()} {request.error}"
        if step.expect is not None and request.result != step.expect:
            found = request.result or 0
            verb = "reads back" if step.what.startswith(("TPDO", "RPDO")) else "is"
            return (f"{label}: {step.what} {verb} 0x{found:08X}, expected "
                    f"0x{step.expect:08X}")
        return None


class Bringup:
    """The bring-up sequence over a set of drives; :meth:`tick` once per cycle."""

    def __init__(self, machine: MachineDescription, drives: list[RemoteDrive], send: Send,
                 timeouts: tuple[int, int, int], write_pdos: bool = True) -> None:
        """Raises:
            ConfigError: an axis's DCF cannot be read or holds an entry the master cannot
                write (before anything is sent).
        """
        self.machine = machine
        self.drives = drives
        self.send = send
        self.boot_timeout_cycles, self.enable_timeout_cycles, self.homing_timeout_cycles = (
            timeouts)
        self.period_s = machine.bus.period_s
        self._steps = [configuration(machine, d.axis, write_pdos) for d in drives]
        self.step = Step.BOOT
        self.error: str | None = None
        self.cycle = 0
        self._step_cycle = 0
        self._configurations: list[DriveConfiguration] = []
        self._mode_requests: list[tuple[RemoteDrive, SdoRequest]] = []
        self._reset_sent = False
        self._homing_started: set[int] = set()
        self._homed: set[int] = set()  # showed homing attained (bit 10 may drop again after)
        self._commands: dict[int, int] = {}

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
        self._commands = {d.node_id: 0 for d in self.drives}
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

    def _nmt(self, command: NmtCommand, node_id: int) -> None:
        self.send(FunctionCode.NMT, bytes([command, node_id]))

    def _boot(self) -> None:
        if not self._reset_sent:
            for drive in self.drives:
                drive.booted = False
                drive.pdos_checked = False
                self._nmt(NmtCommand.RESET_NODE, drive.node_id)
            self._reset_sent = True
            return
        missing = [d for d in self.drives if not d.booted]
        if not missing:
            self._configurations = [DriveConfiguration(d, steps)
                                    for d, steps in zip(self.drives, self._steps, strict=True)]
            self._enter(Step.CONFIGURE)
        elif self._elapsed() > self.boot_timeout_cycles:
            seconds = self.boot_timeout_cycles * self.period_s
            self._fail(f"{missing[0].label} sent no boot-up message within {seconds:g} s")

    def _configure(self) -> None:
        for configuring in self._configurations:
            configuring.tick()
            if configuring.error is not None:
                self._fail(configuring.error)
                return
        if all(c.done for c in self._configurations):
            for drive in self.drives:
                drive.pdos_checked = True
                self._nmt(NmtCommand.START, drive.node_id)
            self._enter(Step.START)

    def _start(self) -> None:
        for drive in self.drives:
            if drive.pdo_error is not None:
                self._fail(drive.pdo_error)
                return
        if all(d.feedback.fresh or d.feedback.received_cycles for d in self.drives):
            self._enter(Step.ENABLE)
        elif self._elapsed() > self.boot_timeout_cycles:
            silent = next(d for d in self.drives if not d.feedback.received_cycles)
            self._fail(f"{silent.label} sends no cyclic TPDO (0x{silent.feedback_cob_id:03X}) "
                       "after NMT start")

    def _enable(self) -> None:
        ready = True
        for drive in self.drives:
            state = state_from_statusword(drive.feedback.statusword)
            if state is PowerState.OPERATION_ENABLED:
                self._commands[drive.node_id] = CMD_ENABLE_OPERATION
                continue
            ready = False
            if self._elapsed() > self.enable_timeout_cycles:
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
            homing = drive.axis.homing
            if homing is None:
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
                self._fail(f"{drive.label}: homing error (method {homing.method})")
                return
            if statusword & SW_OP_MODE_12 and statusword & SW_TARGET_REACHED and (
                    self._elapsed() > 2):
                self._homed.add(drive.node_id)
            homed = homed and drive.node_id in self._homed
        if homed:
            for drive in self.drives:
                if drive.axis.homing is not None:
                    request = drive.sdo.write(0x6060, 0, drive.axis.mode_code, 1)
                    self._mode_requests.append((drive, request))
                    drive.commands["modes_of_operation"] = drive.axis.mode_code
            self._enter(Step.SET_MODE)
        elif self._elapsed() > self.homing_timeout_cycles:
            seconds = self.homing_timeout_cycles * self.period_s
            waiting = ", ".join(
                f"{d.label} (statusword 0x{d.feedback.statusword:04X}, at "
                f"{d.position_m() * 1e3:.1f} mm)" for d in self.drives
                if d.axis.homing is not None and d.node_id not in self._homed)
            self._fail(f"homing did not finish within {seconds:g} s: {waiting}")

    def _set_mode(self) -> None:
        for drive in self.drives:
            self._commands[drive.node_id] = CMD_ENABLE_OPERATION
        for drive, request in self._mode_requests:
            if request.done and request.error is not None:
                self._fail(f"{drive.label}: modes of operation 0x6060: SDO "
                           f"{request.describe()} {request.error}")
                return
        if all(d.sdo.idle for d in self.drives):
            self._enter(Step.READY)
