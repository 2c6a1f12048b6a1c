"""The controller firmware: CANopen master and both axes at 1 kHz.

Each period has two calls, in the order a real controller has them:

- :meth:`Firmware.sync` at the absolute deadline: take the cycle's one timestamp, transmit
  SYNC (and the master's heartbeat when due);
- :meth:`Firmware.cycle` once the drives have answered: read every frame, update (bring-up,
  or the machine cycle under supervision with the main-axis control law), write the commands.

Nothing here blocks; cycle errors are values in :attr:`Firmware.status`, never exceptions.
"""

from __future__ import annotations

import can

from controller_fw.config import FirmwareConfig
from controller_fw.control.base import ControlOutput, PositionController, Setpoint
from controller_fw.master import Bringup, Step
from controller_fw.node import DI_CLAMP_CLOSED, DO_CLAMP_VALVE, RemoteDrive
from controller_fw.sequencer import Sequencer
from controller_fw.status import Phase, Status
from controller_fw.supervision import Supervisor
from controller_fw.telemetry import Telemetry
from dbc import CONTROLLER_NODE_ID, Contract, load_contract
from dbc.cia402 import CMD_ENABLE_OPERATION, CMD_QUICK_STOP
from transports.clock import Clock
from transports.frames import data_frame

COB_SYNC = 0x080
GRAVITY_M_S2 = 9.80665
FORCE_FILTER_ALPHA = 1.0 - 2.718281828459045 ** (-1.0 / 20.0)  # 20 ms at 1 kHz


_BRINGUP_PHASES = {
    Step.BOOT: Phase.BOOT, Step.CONFIGURE: Phase.CONFIGURE, Step.START: Phase.START,
    Step.ENABLE: Phase.ENABLE, Step.HOMING: Phase.HOMING, Step.SET_MODE: Phase.HOMING,
}


class Firmware:
    """The machine controller: brings the drives up and runs the machine cycle."""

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
        self.controller: PositionController = controller or self.config.controller.make()
        cfg = self.config
        self.main = RemoteDrive(cfg.main, self.contract, cfg.sdo_timeout_cycles)
        self.lift = (None if cfg.lift is None
                     else RemoteDrive(cfg.lift, self.contract, cfg.sdo_timeout_cycles))
        self.drives = [d for d in (self.main, self.lift) if d is not None]
        self._by_id = {}
        for drive in self.drives:
            for cob_id in (drive.tpdo1.frame_id, drive.tpdo2.frame_id, drive.sdo_tx_id,
                           drive.heartbeat_id, drive.emcy_id):
                self._by_id[cob_id] = drive
        self.bringup = Bringup(cfg, self.drives, self._send)
        self.sequencer = Sequencer(cfg, cfg.period_s)
        self.supervisor = Supervisor(cfg)
        self.status = Status()
        self.telemetry = Telemetry(self.contract, self)
        self.now_ns = clock.now_ns()
        self.next_deadline_ns = self.now_ns
        self.output = ControlOutput(0.0, False, 0.0)
        self.position_mm = 0.0
        self.velocity_mm_s = 0.0
        self.lift_error_m = 0.0
        self._prev_position_mm: float | None = None
        self._prev_sample_ns = self.now_ns
        self.sample_dt_s = self.config.period_s  # time since the previous sample used
        self._lift_target_inc: int | None = None
        self._force_estimate_n = 0.0
        self._outputs_sent: int | None = None
        self._next_heartbeat_ns = self.now_ns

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
        self._send(COB_SYNC, b"")  # a new frame each cycle: receivers may keep them
        if now >= self._next_heartbeat_ns:
            running = self.status.phase in (Phase.RUN, Phase.DONE, Phase.HOMING, Phase.ENABLE)
            self._send(0x700 + CONTROLLER_NODE_ID, bytes([5 if running else 127]))
            self._next_heartbeat_ns += self.config.heartbeat_period_ms * 1_000_000

    # ------------------------------------------------------------------------------ cycle
    def cycle(self) -> None:
        """Read every waiting frame, update, write the commands of this period."""
        bus, by_id, now = self.bus, self._by_id, self.now_ns
        while (msg := bus.recv(0.0)) is not None:
            drive = by_id.get(msg.arbitration_id)
            if drive is not None and not msg.is_error_frame:
                drive.on_frame(msg.arbitration_id, bytes(msg.data), now)
        status = self.status
        status.cycle += 1
        phase = status.phase
        if phase is Phase.RUN or phase is Phase.DONE:
            self._run()
        elif phase is Phase.FAULT or phase is Phase.ESTOP:
            for drive in self.drives:
                self._send(*drive.command(CMD_QUICK_STOP, self._hold_target(drive)))
        else:
            self._bring_up()
        for drive in self.drives:
            request = drive.sdo.tick()
            if request is not None:
                self._send(*request)
            drive.end_cycle()
        if self.config.telemetry:
            self.telemetry.publish(status.cycle)

    # ------------------------------------------------------------------------ commands
    def pause(self) -> None:
        """Feed hold: both axes slow to a stop along their paths."""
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

    def _stop(self, phase: Phase, reason: str) -> None:
        status = self.status
        if status.fault is None:
            status.fault = reason
            status.fault_ns = self.now_ns
            status.messages.append(f"cycle {status.cycle}: {phase.value}: {reason}")
        status.phase = phase
        for drive in self.drives:
            self._send(*drive.command(CMD_QUICK_STOP, self._hold_target(drive)))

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
            self.status.messages.append(f"cycle {self.status.cycle}: {new_phase.value}")
        if bringup.step in (Step.BOOT, Step.CONFIGURE):
            return  # no PDOs before NMT start
        commands = bringup.commands()
        for drive in self.drives:
            self._send(*drive.command(commands[drive.node_id], self._hold_target(drive)))

    def _hold_target(self, drive: RemoteDrive) -> int:
        """Torque 0 for a CST axis, the measured position for a CSP axis."""
        if drive is self.main:
            return 0
        if self._lift_target_inc is not None:
            return self._lift_target_inc
        return drive.feedback.position_inc

    def _begin_run(self) -> None:
        self._read_main()
        lift_m = self.lift.position_m() if self.lift is not None else None
        self.sequencer.start_at(self.main.position_m(), lift_m)
        self.controller.reset(self.position_mm)
        self.status.run_start_ns = self.now_ns
        self.status.phase = Phase.RUN
        self.status.messages.append(f"cycle {self.status.cycle}: run")
        self._run()

    # ---------------------------------------------------------------------------- running
    def _read_main(self) -> None:
        self.position_mm = self.main.position_m() * 1e3
        prev = self._prev_position_mm
        dt_s = (self.now_ns - self._prev_sample_ns) / 1e9  # > 1 period after a lost TPDO/SYNC
        self.velocity_mm_s = 0.0 if prev is None or dt_s <= 0 else (
            (self.position_mm - prev) / dt_s
        )
        self.sample_dt_s = dt_s if prev is not None and dt_s > 0 else self.config.period_s
        self._prev_position_mm = self.position_mm
        self._prev_sample_ns = self.now_ns

    def _run(self) -> None:
        sup, seq, main, lift = self.supervisor, self.sequencer, self.main, self.lift
        for drive in self.drives:
            reason = sup.drive_state(drive, self.now_ns)
            if reason is not None:
                self.fail(reason)
                return
        if not main.feedback.fresh:  # one lost frame: hold the last command
            self._send(*main.command(CMD_ENABLE_OPERATION, round(self.output.torque_permille)))
            if lift is not None:
                self._send(*lift.command(CMD_ENABLE_OPERATION, self._hold_target(lift)))
            return
        self._read_main()
        self._update_force_estimate()
        clamp = None
        if lift is not None and self.config.cycle.clamp_sensor:
            clamp = bool(main.feedback.digital_inputs & DI_CLAMP_CLOSED)
        seq.tick(clamp, self.sample_dt_s)
        if seq.error is not None:
            self.fail(seq.error)
            return
        ref = seq.main
        setpoint = Setpoint(ref.position_m * 1e3, ref.velocity_m_s * 1e3,
                            ref.acceleration_m_s2 * 1e3)
        self.output = self.controller.update(setpoint, self.position_mm, self.velocity_mm_s,
                                             self.sample_dt_s)
        reason = sup.motion(main, self.position_mm / 1e3, self.velocity_mm_s / 1e3,
                            self.output.error_mm / 1e3) or sup.torque(self.output.saturated)
        if reason is None and lift is not None:
            assert lift.scaling is not None
            position_m = lift.position_m()
            if self._lift_target_inc is not None:
                self.lift_error_m = lift.scaling.increments_to_m(self._lift_target_inc) - position_m
            reason = sup.motion(lift, position_m, lift.velocity_m_s(), self.lift_error_m)
            self._lift_target_inc = lift.scaling.m_to_increments(seq.lift.position_m)
        if reason is not None:
            self.fail(reason)
            return
        if self.status.phase is Phase.RUN and seq.finished:
            self.status.done_ns = self.now_ns
            self.status.phase = Phase.DONE
            self.status.messages.append(f"cycle {self.status.cycle}: done")
        self._send(*main.command(CMD_ENABLE_OPERATION, round(self.output.torque_permille)))
        if lift is not None:
            self._send(*lift.command(CMD_ENABLE_OPERATION, self._hold_target(lift)))
            outputs = DO_CLAMP_VALVE if seq.clamp_output else 0
            if outputs != self._outputs_sent:
                main.digital_outputs = outputs
                self._send(*main.outputs())
                self._outputs_sent = outputs

    def cutting_force_estimate_kn(self) -> float:
        """Cutting force estimated from the main motor's torque, kN.

        Static: the motor's torque less its Coulomb friction, through the drive's efficiency
        and screw ratio, less the ram's weight; low-passed over 20 ms (the force is published
        every 10 ms, its tooth ripple is at 10 Hz). Updated once per cycle by :meth:`cycle`.
        """
        return self._force_estimate_n / 1e3

    def _update_force_estimate(self) -> None:
        scaling = self.main.scaling
        if scaling is None:
            return
        cfg = self.config
        torque_nm = scaling.permille_to_nm(self.main.feedback.torque_permille)
        torque_nm -= cfg.friction_torque_nm if torque_nm > 0 else -cfg.friction_torque_nm
        screw_force_n = torque_nm * cfg.drive_efficiency / scaling.metres_per_motor_radian
        force_n = max(screw_force_n - cfg.moving_mass_kg * GRAVITY_M_S2, 0.0)
        self._force_estimate_n += FORCE_FILTER_ALPHA * (force_n - self._force_estimate_n)

    def _send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(data_frame(cob_id, data))
