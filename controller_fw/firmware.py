"""The controller firmware: CANopen master and the main-axis position loop at 1 kHz.

Each period has two calls, in the order a real controller has them:

- :meth:`Firmware.sync` at the absolute deadline: transmit SYNC (and the heartbeat when due);
- :meth:`Firmware.cycle` once the drives have answered: read every frame, update
  (boot/configuration steps, CiA 402 enable, trajectory and control law), write the RPDOs.

One timestamp per cycle is taken from the clock in :meth:`Firmware.sync`. Nothing here
blocks; cycle errors are values in :attr:`Firmware.status`, never exceptions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import can

from controller_fw.config import FirmwareConfig
from controller_fw.control.asmpid import Asmpid
from controller_fw.control.base import ControlOutput, PositionController, Setpoint
from controller_fw.node import RemoteDrive
from controller_fw.sdo_client import SdoRequest
from controller_fw.telemetry import Telemetry
from controller_fw.trajectory import MotionPlan, Sample
from controller_fw.units import AxisScaling
from dbc import CONTROLLER_NODE_ID, Contract, load_contract
from dbc.cia402 import (
    CMD_ENABLE_OPERATION,
    CMD_FAULT_RESET,
    CMD_QUICK_STOP,
    CMD_SHUTDOWN,
    CMD_SWITCH_ON,
    PowerState,
    state_from_statusword,
)
from transports.clock import Clock

COB_NMT, COB_SYNC = 0x000, 0x080
GRAVITY_M_S2 = 9.80665
NMT_START, NMT_RESET_COMMUNICATION = 0x01, 0x82
FACTOR_GROUP = ((0x608F, 1), (0x608F, 2), (0x6091, 1), (0x6091, 2), (0x6092, 1), (0x6092, 2),
                (0x6076, 0))


class Phase(Enum):
    """Where the firmware is in bringing the machine up and running it."""

    BOOT = "boot"
    CONFIGURE = "configure"
    START = "start"
    ENABLE = "enable"
    RUN = "run"
    DONE = "done"
    FAULT = "fault"


@dataclass
class Status:
    """What the firmware reports about itself; read by telemetry, tools and tests."""

    phase: Phase = Phase.BOOT
    cycle: int = 0
    fault: str | None = None
    messages: list[str] = field(default_factory=list)
    sync_overruns: int = 0
    run_start_ns: int | None = None
    done_ns: int | None = None


class Firmware:
    """The machine controller: boots the main drive and runs the stroke under ASMPID."""

    def __init__(
        self,
        bus: can.BusABC,
        clock: Clock,
        config: FirmwareConfig | None = None,
        controller: PositionController | None = None,
        contract: Contract | None = None,
    ) -> None:
        self.bus = bus
        self.clock = clock
        self.config = config or FirmwareConfig()
        self.contract = contract or load_contract()
        self.controller: PositionController = controller or Asmpid(self.config.asmpid)
        self.plan: MotionPlan = self.config.stroke.plan()
        self.main = RemoteDrive("main", self.config.main_node_id, self.contract,
                                self.config.sdo_timeout_cycles)
        self.status = Status()
        self.telemetry = Telemetry(self.contract, self)
        self.scaling: AxisScaling | None = None
        self.now_ns = clock.now_ns()
        self.next_deadline_ns = self.now_ns
        self.sample: Sample | None = None
        self.output = ControlOutput(0.0, False, 0.0)
        self.position_mm = 0.0
        self.velocity_mm_s = 0.0
        self._phase_start_cycle = 0
        self._prev_position_mm: float | None = None
        self._boot_sent = False
        self._checks: list[tuple[str, SdoRequest, int | None]] = []
        self._factor_reads: list[SdoRequest] = []
        self._writes: list[SdoRequest] = []
        self._next_heartbeat_ns = self.now_ns
        self._sync_msg = can.Message(arbitration_id=COB_SYNC, data=b"", is_extended_id=False,
                                     check=False)

    # ------------------------------------------------------------------------------- SYNC
    def sync(self) -> None:
        """At the deadline: take the cycle's timestamp and transmit SYNC."""
        now = self.clock.now_ns()
        period = self.config.period_ns
        if now >= self.next_deadline_ns + period:
            late = (now - self.next_deadline_ns) // period
            self.status.sync_overruns += late
            self.next_deadline_ns += late * period
        self.now_ns = now
        self.next_deadline_ns += period
        self._sync_msg.timestamp = 0.0
        self.bus.send(self._sync_msg)
        if now >= self._next_heartbeat_ns:
            state = 5 if self.status.phase in (Phase.RUN, Phase.DONE, Phase.ENABLE) else 127
            self._send(0x700 + CONTROLLER_NODE_ID, bytes([state]))
            self._next_heartbeat_ns += self.config.heartbeat_period_ms * 1_000_000

    # ------------------------------------------------------------------------------ cycle
    def cycle(self) -> None:
        """Read every waiting frame, update, write the commands of this period."""
        bus, main = self.bus, self.main
        while (msg := bus.recv(0.0)) is not None:
            if not msg.is_error_frame:
                main.on_frame(msg.arbitration_id, bytes(msg.data))
        status = self.status
        status.cycle += 1
        phase = status.phase
        if phase is Phase.RUN or phase is Phase.DONE:
            self._run()
        elif phase is Phase.BOOT:
            self._boot()
        elif phase is Phase.CONFIGURE:
            self._configure()
        elif phase is Phase.START:
            self._start()
        elif phase is Phase.ENABLE:
            self._enable()
        else:
            self._send_command(CMD_QUICK_STOP, 0)
        request = main.sdo.tick()
        if request is not None:
            self._send(*request)
        main.end_cycle()
        if self.config.telemetry:
            self.telemetry.publish(status.cycle)

    # ------------------------------------------------------------------------ bring-up
    def _enter(self, phase: Phase) -> None:
        self.status.phase = phase
        self._phase_start_cycle = self.status.cycle
        self.status.messages.append(f"cycle {self.status.cycle}: {phase.value}")

    def _elapsed_cycles(self) -> int:
        return self.status.cycle - self._phase_start_cycle

    def fail(self, reason: str) -> None:
        """Stop the machine: quick stop commanded every cycle from now on, reason kept."""
        if self.status.fault is None:
            self.status.fault = reason
            self.status.messages.append(f"cycle {self.status.cycle}: FAULT: {reason}")
        self._enter(Phase.FAULT)
        self._send_command(CMD_QUICK_STOP, 0)

    def _boot(self) -> None:
        main = self.main
        if not self._boot_sent:
            self._send(COB_NMT, bytes([NMT_RESET_COMMUNICATION, main.node_id]))
            self._boot_sent = True
            main.booted = False
            return
        if main.booted:
            self._queue_configuration()
            self._enter(Phase.CONFIGURE)
        elif self._elapsed_cycles() > self.config.boot_timeout_cycles:
            seconds = self.config.boot_timeout_cycles * self.config.period_s
            self.fail(f"{main.label} sent no boot-up message within {seconds:g} s")

    def _queue_configuration(self) -> None:
        cfg, sdo = self.config, self.main.sdo
        self._checks = [
            ("device type 0x1000", sdo.read(0x1000, 0), cfg.device_type),
            ("vendor id 0x1018:1", sdo.read(0x1018, 1), cfg.vendor_id),
            ("product code 0x1018:2", sdo.read(0x1018, 2), cfg.main_product_code),
        ]
        self._factor_reads = [sdo.read(index, sub) for index, sub in FACTOR_GROUP]
        self._writes = [sdo.write(w.index, w.subindex, w.value, w.size) for w in cfg.main_writes]

    def _configure(self) -> None:
        main = self.main
        requests = [c[1] for c in self._checks] + self._factor_reads + self._writes
        for request in requests:
            if request.done and request.error is not None:
                self.fail(f"{main.label}: SDO {request.describe()} {request.error}")
                return
        if not main.sdo.idle:
            return
        for name, request, expected in self._checks:
            if expected is not None and request.result != expected:
                self.fail(f"{main.label}: {name} is 0x{request.result or 0:08X}, "
                          f"expected 0x{expected:08X}")
                return
        self.scaling = AxisScaling(*(int(r.result or 0) for r in self._factor_reads))
        self._send(COB_NMT, bytes([NMT_START, main.node_id]))
        self._enter(Phase.START)

    def _start(self) -> None:
        if self.main.feedback.fresh:
            self._enter(Phase.ENABLE)
        elif self._elapsed_cycles() > self.config.boot_timeout_cycles:
            self.fail(f"{self.main.label} sends no TPDO1 after NMT start")

    def _enable(self) -> None:
        main = self.main
        state = state_from_statusword(main.feedback.statusword)
        if state is PowerState.OPERATION_ENABLED:
            self._begin_run()
            return
        if self._elapsed_cycles() > self.config.enable_timeout_cycles:
            self.fail(f"{main.label} did not reach operation enabled (stuck in {state.value})")
            return
        if state is PowerState.FAULT:
            command = CMD_FAULT_RESET if self._elapsed_cycles() % 2 else 0
        elif state is PowerState.READY_TO_SWITCH_ON:
            command = CMD_SWITCH_ON
        elif state is PowerState.SWITCHED_ON:
            command = CMD_ENABLE_OPERATION
        else:
            command = CMD_SHUTDOWN
        self._send_command(command, 0)

    # ---------------------------------------------------------------------------- running
    def _begin_run(self) -> None:
        self._read_position()
        self.controller.reset(self.position_mm)
        self.status.run_start_ns = self.now_ns
        self._enter(Phase.RUN)
        self._run()

    def _read_position(self) -> None:
        assert self.scaling is not None
        self.position_mm = self.scaling.increments_to_m(self.main.feedback.position_inc) * 1e3
        prev = self._prev_position_mm
        self.velocity_mm_s = 0.0 if prev is None else (
            (self.position_mm - prev) / self.config.period_s
        )
        self._prev_position_mm = self.position_mm

    def _run(self) -> None:
        main, status = self.main, self.status
        feedback = main.feedback
        if not feedback.fresh:
            if feedback.consecutive_missed + 1 >= self.config.feedback_loss_cycles:
                self.fail(f"{main.label}: no TPDO1 for {self.config.feedback_loss_cycles} cycles")
                return
            self._send_command(CMD_ENABLE_OPERATION, round(self.output.torque_permille))
            return
        state = state_from_statusword(feedback.statusword)
        if state is not PowerState.OPERATION_ENABLED:
            self.fail(f"{main.label} left operation enabled: {state.value}")
            return
        self._read_position()
        assert status.run_start_ns is not None
        t_s = (self.now_ns - status.run_start_ns) / 1e9
        sample = self.plan.sample(t_s)
        self.sample = sample
        setpoint = Setpoint(sample.position_m * 1e3, sample.velocity_m_s * 1e3,
                            sample.acceleration_m_s2 * 1e3)
        self.output = self.controller.update(setpoint, self.position_mm, self.velocity_mm_s,
                                             self.config.period_s)
        if status.phase is Phase.RUN and t_s >= self.plan.duration_s:
            status.done_ns = self.now_ns
            self._enter(Phase.DONE)
        self._send_command(CMD_ENABLE_OPERATION, round(self.output.torque_permille))

    def cutting_force_estimate_kn(self) -> float:
        """Cutting force estimated from the main motor's torque (static, gravity removed)."""
        if self.scaling is None:
            return 0.0
        torque_nm = self.scaling.permille_to_nm(self.main.feedback.torque_permille)
        screw_force_n = (torque_nm * self.config.drive_efficiency
                         / self.scaling.metres_per_motor_radian)
        return max(screw_force_n - self.config.moving_mass_kg * GRAVITY_M_S2, 0.0) / 1e3

    # ----------------------------------------------------------------------------- frames
    def _send_command(self, controlword: int, torque_permille: int) -> None:
        rpdo = self.main.rpdo1
        self._send(rpdo.frame_id, rpdo.encode((controlword, torque_permille)))

    def _send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False,
                                  check=False))
