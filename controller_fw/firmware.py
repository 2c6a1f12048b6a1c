"""The controller firmware: CANopen master and every axis of the machine description.

Each period has two calls, in the order a real controller has them:

- :meth:`Firmware.sync` at the absolute deadline: take the cycle's one timestamp, transmit
  SYNC (and the master's heartbeat when due);
- :meth:`Firmware.cycle` once the drives have answered: read every frame, update (bring-up,
  or the machine cycle under supervision with each torque-mode axis's control law), write the
  commands.

In the steady state of the machine cycle :meth:`Firmware.cycle` takes the lean path
(:meth:`Firmware._run_lean`): the general path's steps for every axis written out in one
method, which hands the cycle back to the general path (:meth:`Firmware._run`) whenever its
conditions do not hold. Both put the same frames on the bus; ``BROACH_FIRMWARE_PATH=reference``
takes the general path every cycle (:func:`lean_path_enabled`).

The axes, their PDOs, the SYNC period and the cycle come from the machine description; the
firmware configures every drive from it and relies on nothing else a drive does by default.
Commands arrive as method calls or as CTRL_COMMAND frames on the bus (pause, resume, finish,
emergency stop), so a test or an HMI in another process can give them. Nothing here blocks;
cycle errors are values in :attr:`Firmware.status`, never exceptions.
"""

from __future__ import annotations

import math
import os
from typing import Final

import can

from controller_fw.axis_loop import AxisLoop
from controller_fw.config import FirmwareConfig
from controller_fw.control.asmpid import Asmpid
from controller_fw.control.base import ControlOutput, PositionController, Setpoint
from controller_fw.master import Bringup, Step
from controller_fw.node import Feedback, RemoteDrive
from controller_fw.sequencer import Sequencer
from controller_fw.status import Phase, Status
from controller_fw.supervision import AxisWatch, RunCounter, Supervisor, power_state
from controller_fw.telemetry import Telemetry
from dbc import Contract, contract_for, load_machine
from dbc.cia301 import SYNC_COB_ID, FunctionCode, NmtState, cob_id
from dbc.cia402 import CMD_ENABLE_OPERATION, CMD_QUICK_STOP, PowerState
from dbc.dbc_file import CONTROLLER_COMMANDS
from dbc.machine import MachineDescription
from dbc.rounding import round_int
from transports.clock import Clock
from transports.frames import data_frame

GRAVITY_M_S2: Final = 9.80665
COMMANDS = {name: value for value, name in CONTROLLER_COMMANDS}
COMMAND_NAMES = dict(CONTROLLER_COMMANDS)

_BRINGUP_PHASES = {
    Step.BOOT: Phase.BOOT, Step.CONFIGURE: Phase.CONFIGURE, Step.START: Phase.START,
    Step.ENABLE: Phase.ENABLE, Step.HOMING: Phase.HOMING, Step.SET_MODE: Phase.HOMING,
}
_RUNNING: Final = (Phase.RUN, Phase.DONE, Phase.HOMING, Phase.ENABLE)
_OPERATION_ENABLED: Final = PowerState.OPERATION_ENABLED
# the phases each cycle asks for, as module names: a global is read ten times faster than an
# Enum member
_RUN: Final = Phase.RUN
_DONE: Final = Phase.DONE
_FAULT: Final = Phase.FAULT
_ESTOP: Final = Phase.ESTOP

FIRMWARE_PATH_ENV: Final = "BROACH_FIRMWARE_PATH"
"""``lean`` (the default) or ``reference``: the machine cycle's path (:func:`lean_path_enabled`)."""


def lean_path_enabled() -> bool:
    """Whether new firmware takes the lean path in the machine cycle (:meth:`Firmware._run_lean`):
    yes, unless the environment variable ``BROACH_FIRMWARE_PATH`` is ``reference`` (the general
    path every cycle, which the lean one must equal frame for frame).

    Raises:
        ValueError: ``BROACH_FIRMWARE_PATH`` is set to anything but ``lean`` or ``reference``.
    """
    path = os.environ.get(FIRMWARE_PATH_ENV, "lean")
    if path not in ("lean", "reference"):
        raise ValueError(f"{FIRMWARE_PATH_ENV} must be 'lean' or 'reference', got {path!r}")
    return path == "lean"


class _LeanAxis:
    """One axis as the lean cycle reads and writes it: its objects and limits, looked up once."""

    def __init__(self, loop: AxisLoop, watch: AxisWatch) -> None:
        drive, spec = loop.drive, loop.spec
        self.loop = loop
        self.drive = drive
        self.feedback: Feedback = drive.feedback
        self.commands = drive.commands
        self.target_name = drive.target_name
        self.rpdos = tuple(drive.rpdos)
        self.closes_loop = loop.controller is not None
        controller = loop.controller
        self.asmpid = (controller if isinstance(controller, Asmpid)
                       and type(controller).update is Asmpid.update else None)
        """The controller when it is an ASMPID whose update is the law's own
        (:meth:`Asmpid.update_values` with the setpoint's numbers), else None."""
        self.torque_mode = spec.mode == "cst"
        self.velocity_mode = spec.mode == "csv"
        self.metres_per_increment: float = drive.scaling.metres_per_increment
        self.low_m, self.high_m = spec.soft_limits_m
        self.max_speed_m_s = spec.max_speed_m_s
        self.following_error_limit_m = spec.following_error_limit_m
        self.overspeed: RunCounter = watch.overspeed
        self.following_error: RunCounter = watch.following_error
        self.saturated: RunCounter = watch.saturated
        self.enabled_statusword = -1
        """The last statusword seen in operation enabled (-1: none yet)."""


class Firmware:
    """The machine controller: brings the drives up and runs the machine cycle."""

    def __init__(
        self,
        bus: can.BusABC,
        clock: Clock,
        machine: MachineDescription | None = None,
        config: FirmwareConfig | None = None,
        controller: PositionController | None = None,
        contract: Contract | None = None,
        write_pdos: bool = True,
    ) -> None:
        """Args:
            bus: the CAN bus.
            clock: the time seam (virtual or wall).
            machine: the machine description (default: the paper's machine).
            config: the firmware configuration (default: its defaults).
            controller: the cutting axis's position controller, instead of the configured one.
            contract: the bus contract (default: the machine's).
            write_pdos: configure every PDO by SDO (False: only read them back and refuse a
                drive whose PDO parameters differ from the description).
        """
        self.bus = bus
        self.clock = clock
        self.machine = machine or load_machine()
        self.config = config or FirmwareConfig()
        self.contract = contract or contract_for(self.machine)
        cfg, machine = self.config, self.machine
        self.period_ns = machine.bus.period_ns
        self.period_s = machine.bus.period_s
        self.drives = [RemoteDrive(axis, self.contract, cfg.sdo_timeout_cycles)
                       for axis in machine.axes]
        self.axes: list[AxisLoop] = []
        for drive in self.drives:
            law = None
            if drive.axis.mode == "cst":
                law = controller if controller is not None and drive.axis.cutting else (
                    cfg.controller.make())
            self.axes.append(AxisLoop(drive, law))
        self.cutting = next((a for a in self.axes if a.spec.cutting), None)
        self._closing = [a for a in self.axes if a.closes_loop]  # loops closed here
        self._clamp = next((a for a in self.axes if a.spec.io.clamp_valve_bit is not None), None)
        self._sensor = next((a for a in self.axes if a.spec.io.clamp_sensor_bit is not None),
                            None)
        self._by_id: dict[int, RemoteDrive] = {cob: d for d in self.drives for cob in d.cob_ids}
        ctrl = machine.bus.controller_node_id
        self._heartbeat_id = cob_id(FunctionCode.HEARTBEAT, ctrl)
        self._command_codec = self.contract.codec("CTRL_COMMAND")
        self._command_sequence: int | None = None
        self.bringup = Bringup(machine, self.drives, self._send,
                               (cfg.boot_timeout_cycles, cfg.enable_timeout_cycles,
                                cfg.homing_timeout_cycles), write_pdos)
        self.sequencer = Sequencer(machine, cfg.cycles, self.period_s)
        self.supervisor = Supervisor(cfg.supervision, machine.axes,
                                     machine.bus.drive_heartbeat_timeout_ms, self.period_s)
        self.status = Status()
        self.telemetry = Telemetry(self.contract, self, self.period_s)
        self._telemetry_every = self.telemetry.due_every
        self.now_ns = clock.now_ns()
        self.next_deadline_ns = self.now_ns
        self._last_tick_ns: int | None = None
        self._force_alpha = 1.0 - math.exp(-self.period_s / cfg.force_filter_s)
        self._metres_per_motor_radian = (self.cutting.drive.scaling.metres_per_motor_radian
                                         if self.cutting is not None else 0.0)
        self._force_estimate_n = 0.0
        self._next_heartbeat_ns = self.now_ns
        self._pdo_errors_named: set[str | None] = set()
        self.lean = lean_path_enabled()
        """The machine cycle takes the lean path while its conditions hold (else the general)."""
        self.lean_cycles = 0
        """Cycles the lean path ran from start to end."""
        self._bus_send = bus.send
        self._lean_axes = tuple(_LeanAxis(loop, self.supervisor.watch[loop.name])
                                for loop in self.axes)
        self._lean_closing = tuple(la for la in self._lean_axes if la.closes_loop)
        self._rated_torque_mnm = (self.cutting.drive.scaling.rated_torque_mnm
                                  if self.cutting is not None else 0)
        self._sensor_mask = (1 << (self._sensor.spec.io.clamp_sensor_bit or 0)
                             if self._sensor is not None and self._clamp is not None else 0)
        """The clamp sensor's bit in the sensor axis's digital inputs (0: no sensor or clamp)."""
        self._valve_mask = (1 << (self._clamp.spec.io.clamp_valve_bit or 0)
                            if self._clamp is not None else 0)

    # --------------------------------------------------------------------- the cutting axis
    @property
    def controller(self) -> PositionController:
        """The cutting axis's position controller (else the first torque-mode axis's)."""
        loop = self.cutting if self.cutting is not None and self.cutting.controller else next(
            (a for a in self.axes if a.controller is not None), None)
        if loop is None or loop.controller is None:
            raise AttributeError(f"{self.machine.name} has no torque-mode axis")
        return loop.controller

    @property
    def output(self) -> ControlOutput:
        """The cutting axis's last control output."""
        return self.cutting.output if self.cutting is not None else ControlOutput(0.0, False, 0.0)

    @property
    def position_mm(self) -> float:
        """The cutting axis's position as its controller used it, mm."""
        return self.cutting.position_mm if self.cutting is not None else 0.0

    def axis(self, name: str) -> AxisLoop:
        """The axis called ``name``."""
        for loop in self.axes:
            if loop.name == name:
                return loop
        raise KeyError(f"no axis {name!r}")

    # ------------------------------------------------------------------------------- SYNC
    def sync(self) -> None:
        """At the deadline: take the cycle's timestamp and transmit SYNC."""
        now = self.clock.now_ns()
        period = self.period_ns
        if now >= self.next_deadline_ns + period:
            late = (now - self.next_deadline_ns) // period
            self.status.sync_overruns += late
            self.next_deadline_ns += late * period
        self.now_ns = now
        self.next_deadline_ns += period
        # a new frame each cycle (receivers may keep them), straight to the bus
        self._bus_send(data_frame(SYNC_COB_ID, b""))
        if now >= self._next_heartbeat_ns:
            running = self.status.phase in _RUNNING
            state = NmtState.OPERATIONAL if running else NmtState.PRE_OPERATIONAL
            self._send(self._heartbeat_id, bytes([state]))
            self._next_heartbeat_ns += self.machine.bus.controller_heartbeat_ms * 1_000_000

    # ------------------------------------------------------------------------------ cycle
    def cycle(self) -> None:
        """Read every waiting frame, update, write the commands of this period."""
        recv, by_id, now = self.bus.recv, self._by_id, self.now_ns
        command_id = self._command_codec.frame_id
        while (msg := recv(0.0)) is not None:
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
                continue  # the drives send classical 11-bit data frames only
            frame_id = msg.arbitration_id
            data = msg.data
            drive = by_id.get(frame_id)
            if drive is not None:
                drive.on_frame(frame_id, data, now)  # read, never kept
            elif frame_id == command_id:
                self._on_command(bytes(data))
        status = self.status
        status.cycle += 1
        for drive in self.drives:
            if drive.pdo_length_errors and drive.pdo_error not in self._pdo_errors_named:
                self._pdo_errors_named.add(drive.pdo_error)
                status.note(f"cycle {status.cycle}: {drive.pdo_error}")
        phase = status.phase
        if phase is _RUN or phase is _DONE:
            if not self.lean or not self._run_lean():
                self._run()
        elif phase is _FAULT or phase is _ESTOP:
            self._quick_stop_all()
        else:
            self._bring_up()
        send = self._send
        for drive in self.drives:
            drive.end_cycle(send)

    def publish(self) -> None:
        """After :meth:`cycle`, its commands on the bus: this cycle's telemetry, when due.

        Apart from the cycle so that what no drive waits for never delays the commands (the
        cyclic task of a controller writes its outputs first, its diagnostics after).
        """
        cycle = self.status.cycle
        if self.config.telemetry and not cycle % self._telemetry_every:
            send = self._send
            for frame_id, frame_data in self.telemetry.publish(cycle):
                send(frame_id, frame_data)

    # ------------------------------------------------------------------------ commands
    def pause(self) -> None:
        """Feed hold: every axis slows to a stop along its path."""
        self.sequencer.pause()

    def resume(self) -> None:
        """Release the feed hold."""
        self.sequencer.resume()

    def stop_at_end_of_cycle(self) -> None:
        """Finish the running machine cycle, then stop."""
        self.sequencer.stop_at_end_of_cycle()

    def emergency_stop(self) -> None:
        """Quick stop of every axis now; the machine stays stopped."""
        self._stop(Phase.ESTOP, "emergency stop commanded")

    def fail(self, reason: str) -> None:
        """Stop the machine: quick stop to every drive from now on, reason kept."""
        self._stop(Phase.FAULT, reason)

    def _on_command(self, data: bytes) -> None:
        if len(data) != self._command_codec.length:
            return
        frame = self._command_codec.decode(data)
        if frame.sequence == self._command_sequence:
            return  # a repeat of the last command
        self._command_sequence = frame.sequence
        name = COMMAND_NAMES.get(frame.command, str(frame.command))
        self.status.note(f"cycle {self.status.cycle}: command {name}")
        if frame.command == COMMANDS["pause"]:
            self.pause()
        elif frame.command == COMMANDS["resume"]:
            self.resume()
        elif frame.command == COMMANDS["finish"]:
            if self.status.phase in (Phase.RUN, Phase.DONE):
                self.stop_at_end_of_cycle()
            elif self.status.phase not in (Phase.FAULT, Phase.ESTOP):
                self.emergency_stop()  # nothing moves before the run: stop bring-up
        elif frame.command == COMMANDS["estop"]:
            self.emergency_stop()

    def _stop(self, phase: Phase, reason: str) -> None:
        status = self.status
        if status.fault is None:
            status.fault = reason
            status.fault_ns = self.now_ns
            status.note(f"cycle {status.cycle}: {phase.value}: {reason}")
        status.phase = phase
        self._quick_stop_all()

    def _quick_stop_all(self) -> None:
        if self.bringup.step in (Step.BOOT, Step.CONFIGURE):
            return  # no PDOs before NMT start
        for loop in self.axes:
            loop.command_hold(CMD_QUICK_STOP)
            loop.drive.write(self._send)

    # ------------------------------------------------------------------------ bring-up
    def _bring_up(self) -> None:
        bringup = self.bringup
        bringup.tick()
        if bringup.error is not None:
            self.fail(bringup.error)
            return
        if bringup.done:
            self._begin_run()
            return
        new_phase = _BRINGUP_PHASES[bringup.step]
        if new_phase is not self.status.phase:
            self.status.phase = new_phase
            self.status.note(f"cycle {self.status.cycle}: {new_phase.value}")
        if bringup.step in (Step.BOOT, Step.CONFIGURE):
            return  # no PDOs before NMT start
        commands = bringup.commands()
        for loop in self.axes:
            loop.command_hold(commands[loop.drive.node_id])
            loop.drive.write(self._send)

    def _begin_run(self) -> None:
        for loop in self._closing:
            loop.read(self.now_ns)
        self.sequencer.start_at({loop.name: loop.drive.position_m() for loop in self.axes})
        for loop in self.axes:
            loop.start()
        self.status.run_start_ns = self.now_ns
        self.status.phase = Phase.RUN
        self.status.note(f"cycle {self.status.cycle}: run")
        self._last_tick_ns = self.now_ns - self.period_ns
        self._run()

    # ---------------------------------------------------------------------------- running
    def _run(self) -> None:
        sup, seq, now = self.supervisor, self.sequencer, self.now_ns
        for drive in self.drives:
            reason = sup.drive_state(drive, now)
            if reason is not None:
                self.fail(reason)
                return
        closing = self._closing
        for loop in closing:
            if not loop.drive.feedback.fresh:  # one lost frame: hold the last command
                for held in self.axes:
                    held.command_enabled()
                    held.drive.write(self._send)
                return
        for loop in closing:
            loop.read(now)
        last = self._last_tick_ns
        dt_s = (now - last) / 1e9 if last is not None and now > last else self.period_s
        self._last_tick_ns = now
        self._update_force_estimate()
        seq.tick(self._clamp_sensor(), dt_s)
        if seq.error is not None:
            self.fail(seq.error)
            return
        for loop in self.axes:
            reason = self._control(loop, dt_s)
            if reason is not None:
                self.fail(reason)
                return
        if self.status.phase is Phase.RUN and seq.finished:
            self.status.done_ns = now
            self.status.phase = Phase.DONE
            self.status.note(f"cycle {self.status.cycle}: done")
        if self._clamp is not None:
            bit = 1 << (self._clamp.spec.io.clamp_valve_bit or 0)
            self._clamp.drive.commands["digital_outputs"] = bit if seq.clamp_output else 0
        for loop in self.axes:
            loop.command_enabled()
            loop.drive.write(self._send)

    def _run_lean(self) -> bool:
        """The machine cycle's steady state in one step: :meth:`_run` with each call it makes
        written out, the same arithmetic in the same order.

        False, having changed nothing the general path reads, when a drive needs the general
        checks (a PDO length error, a heartbeat or TPDO lost, a power state other than
        operation enabled) or a cyclic TPDO is missing: :meth:`_run` takes that cycle. Once
        it has begun, a reason to stop found on the way goes to the general check that finds
        it (which gives its text), and the machine stops as :meth:`_run` stops it.
        """
        now = self.now_ns
        sup = self.supervisor
        sup_config = sup.config
        heartbeat_timeout_ms = sup.heartbeat_timeout_ms
        loss_cycles = sup_config.feedback_loss_cycles
        axes = self._lean_axes
        for la in axes:  # Supervisor.drive_state, passing
            drive = la.drive
            if drive.pdo_length_errors:
                return False
            heartbeat_ns = drive.last_heartbeat_ns
            if heartbeat_ns is not None and (now - heartbeat_ns) / 1e6 > heartbeat_timeout_ms:
                return False
            fb = la.feedback
            if fb.consecutive_missed >= loss_cycles:
                return False
            statusword = fb.statusword
            if statusword != la.enabled_statusword:
                if power_state(statusword) is not _OPERATION_ENABLED:
                    return False
                la.enabled_statusword = statusword
        closing = self._lean_closing
        for la in closing:
            if not la.feedback.fresh:
                return False
        for la in closing:  # AxisLoop.read
            loop = la.loop
            position_mm = la.feedback.position_actual * la.metres_per_increment * 1e3
            loop.position_mm = position_mm
            prev = loop.prev_position_mm
            sample_dt_s = (now - loop.prev_sample_ns) / 1e9
            loop.velocity_mm_s = 0.0 if prev is None or sample_dt_s <= 0 else (
                (position_mm - prev) / sample_dt_s)
            loop.prev_position_mm = position_mm
            loop.prev_sample_ns = now
        last = self._last_tick_ns
        dt_s = (now - last) / 1e9 if last is not None and now > last else self.period_s
        self._last_tick_ns = now
        cutting = self.cutting
        if cutting is not None:  # _update_force_estimate
            cfg = self.config
            torque_nm = cutting.drive.feedback.torque_actual * self._rated_torque_mnm / 1_000_000.0
            torque_nm -= cfg.friction_torque_nm if torque_nm > 0 else -cfg.friction_torque_nm
            screw_force_n = torque_nm * cfg.drive_efficiency / self._metres_per_motor_radian
            force_n = screw_force_n - cfg.moving_mass_kg * GRAVITY_M_S2
            if force_n < 0.0:  # max(force_n, 0.0)
                force_n = 0.0
            self._force_estimate_n += self._force_alpha * (force_n - self._force_estimate_n)
        sensor = self._sensor
        seq = self.sequencer
        seq.tick(None if sensor is None or self._clamp is None else
                 (sensor.drive.feedback.digital_inputs & self._sensor_mask) != 0, dt_s)
        if seq.error is not None:
            self.fail(seq.error)
            return True
        references = seq.references
        overspeed_cycles = sup_config.overspeed_cycles
        following_error_cycles = sup_config.following_error_cycles
        for la in axes:  # _control
            loop = la.loop
            reference = references[loop.name]
            controller = loop.controller
            if controller is not None:  # AxisLoop.control, Supervisor.motion and .torque
                asmpid = la.asmpid
                if asmpid is not None:  # the same law, without building a Setpoint
                    output = asmpid.update_values(reference.position_m * 1e3,
                                                  reference.velocity_m_s * 1e3,
                                                  loop.position_mm, loop.velocity_mm_s, dt_s)
                else:
                    output = controller.update(
                        Setpoint(reference.position_m * 1e3, reference.velocity_m_s * 1e3,
                                 reference.acceleration_m_s2 * 1e3),
                        loop.position_mm, loop.velocity_mm_s, dt_s)
                loop.output = output
                position_m = loop.position_mm / 1e3
                velocity_m_s = loop.velocity_mm_s / 1e3
                error_m = output.error_mm / 1e3
            else:  # AxisLoop.follow, Supervisor.motion
                metres_per_increment = la.metres_per_increment
                position_m = la.feedback.position_actual * metres_per_increment
                target_inc = loop.target_inc
                if target_inc is not None:
                    loop.error_m = target_inc * metres_per_increment - position_m
                loop.target_inc = round_int(reference.position_m / metres_per_increment)
                if la.velocity_mode:  # the one that commands it
                    loop.velocity_inc_s = round_int(reference.velocity_m_s / metres_per_increment)
                velocity_m_s = la.feedback.velocity_actual * metres_per_increment
                error_m = loop.error_m
            limit = la.max_speed_m_s  # abs(v) > limit, the limits being > 0
            overspeed = (la.overspeed.cycles + 1
                         if velocity_m_s > limit or -velocity_m_s > limit else 0)
            limit = la.following_error_limit_m
            following = (la.following_error.cycles + 1
                         if error_m > limit or -error_m > limit else 0)
            if (not la.low_m <= position_m <= la.high_m or overspeed >= overspeed_cycles
                    or following >= following_error_cycles):
                reason = sup.motion(la.drive, position_m, velocity_m_s, error_m)
                if reason is not None:  # it always is: the counters as they were
                    self.fail(reason)
                    return True
            la.overspeed.cycles = overspeed
            la.following_error.cycles = following
            if controller is not None:
                saturated = la.saturated.cycles + 1 if loop.output.saturated else 0
                if saturated * sup.period_s >= sup_config.torque_saturation_s:
                    reason = sup.torque(la.drive, loop.output.saturated)
                    if reason is not None:  # it always is: the counter as it was
                        self.fail(reason)
                        return True
                la.saturated.cycles = saturated
        status = self.status
        if status.phase is _RUN and seq.finished:
            status.done_ns = now
            status.phase = Phase.DONE
            status.note(f"cycle {status.cycle}: done")
        clamp = self._clamp
        if clamp is not None:
            clamp.drive.commands["digital_outputs"] = self._valve_mask if seq.clamp_output else 0
        bus_send = self._bus_send
        for la in axes:  # AxisLoop.command_enabled, RemoteDrive.write
            loop = la.loop
            if la.torque_mode:
                target = round_int(loop.output.torque_permille)
            elif la.velocity_mode:
                target = loop.velocity_inc_s
            else:
                target_inc = loop.target_inc
                target = target_inc if target_inc is not None else loop.hold_target()
            commands = la.commands
            commands["controlword"] = CMD_ENABLE_OPERATION
            commands[la.target_name] = target
            for rpdo in la.rpdos:
                values = rpdo.values(commands)
                if rpdo.synchronous or values != rpdo.last_values:
                    rpdo.last_values = values
                    bus_send(data_frame(rpdo.frame_id,
                                        rpdo.encode((values,) if rpdo.single else values)))
        self.lean_cycles += 1
        return True

    def _control(self, loop: AxisLoop, dt_s: float) -> str | None:
        """This cycle's command of one axis and its supervision; the reason to stop, if any."""
        sup, drive = self.supervisor, loop.drive
        reference = self.sequencer.references[loop.name]
        if loop.controller is not None:  # the loop closes here
            output = loop.control(reference, dt_s)
            return sup.motion(drive, loop.position_mm / 1e3, loop.velocity_mm_s / 1e3,
                              output.error_mm / 1e3) or sup.torque(drive, output.saturated)
        loop.follow(reference)
        return sup.motion(drive, drive.position_m(), drive.velocity_m_s(), loop.error_m)

    def _clamp_sensor(self) -> bool | None:
        sensor = self._sensor
        if sensor is None or self._clamp is None:
            return None
        bit = 1 << (sensor.spec.io.clamp_sensor_bit or 0)
        return bool(sensor.drive.feedback.digital_inputs & bit)

    def cutting_force_estimate_kn(self) -> float:
        """Cutting force estimated from the cutting axis motor's torque, kN.

        Static: the motor's torque less its Coulomb friction, through the drive's efficiency
        and screw ratio, less the ram's weight; low-passed over ``force_filter_s``. Updated
        once per cycle by :meth:`cycle`.
        """
        return self._force_estimate_n / 1e3

    def _update_force_estimate(self) -> None:
        loop = self.cutting
        if loop is None:
            return
        cfg, drive = self.config, loop.drive
        torque_nm = drive.scaling.permille_to_nm(drive.feedback.torque_actual)
        torque_nm -= cfg.friction_torque_nm if torque_nm > 0 else -cfg.friction_torque_nm
        screw_force_n = torque_nm * cfg.drive_efficiency / self._metres_per_motor_radian
        force_n = max(screw_force_n - cfg.moving_mass_kg * GRAVITY_M_S2, 0.0)
        self._force_estimate_n += self._force_alpha * (force_n - self._force_estimate_n)

    def _send(self, frame_id: int, data: bytes) -> None:
        self.bus.send(data_frame(frame_id, data))
