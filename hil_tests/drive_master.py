"""The test as the drives' only CANopen master, on any rig target: no firmware on the bus.

A scenario that walks a drive's own state machine (CiA 402 transitions, fault and fault
reset) needs the bus to itself: it sends NMT, SDO and the master's heartbeat and reads the
answers, as a service tool would on the real machine. :func:`open_master` gives it

- ``lockstep``: the machine description's emulated drives on a lockstep channel in this
  process, stepped one SYNC period per poll of the bus (virtual time, reproducible);
- ``realtime``: ``broach emulate`` as its own process (a real-time session without the
  firmware) and this process on the same bus;
- ``external``: the bus the drives are on, real ones or ``broach emulate`` started elsewhere.

Every SDO transfer is expedited and goes through the firmware's own client
(:class:`~controller_fw.sdo_client.SdoClient`), whose frames are the CiA 301 ones.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import can

from controller_fw.sdo_client import SdoClient, SdoRequest
from dbc import MachineDescription
from dbc.cia301 import FunctionCode, NmtCommand, NmtState, cob_id, node_of
from drive_emulator.drive import ServoDrive, compile_drive_kernels
from drive_emulator.machine import drive_configs, workpiece
from hil_tests.rig import RigSpec
from rig.host_state import session_queue_depth
from rig.lockstep import BenchOptions
from rig.log_io import transport_lost
from rig.session import RealtimeSession, SessionOptions, choose_bus
from transports.lockstep import LockstepBus, free_channel

SDO_TIMEOUT_PERIODS = 500
"""Periods to wait for one SDO answer (0.5 s at 1 ms: a loaded host's process stalls fit)."""


class DriveMaster:
    """NMT, expedited SDO and the master heartbeat on the rig's bus; every frame it receives
    is kept in ``frames`` (EMCYs, heartbeats, event-driven TPDOs)."""

    def __init__(self, machine: MachineDescription) -> None:
        self.machine = machine
        self.period_s = machine.bus.period_s
        self.node_id = machine.bus.controller_node_id
        self.frames: list[can.Message] = []
        self._clients = {axis.node_id: SdoClient(axis.node_id, SDO_TIMEOUT_PERIODS)
                         for axis in machine.axes}

    # ------------------------------------------------------------------ the bus (per target)
    def send(self, msg: can.Message) -> None:
        """Send one frame."""
        raise NotImplementedError

    def poll(self) -> list[can.Message]:
        """Let one SYNC period pass; the frames received meanwhile."""
        raise NotImplementedError

    def set_heartbeat(self, on: bool) -> None:
        """Start or stop the master's heartbeat (operational, at the description's period)."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the bus (and stop what the master started)."""

    def lost_frames(self) -> int | None:
        """Frames this process did not receive (its receive queue overflowed), where the bus
        counts them (``unixcan``); None elsewhere."""
        return None

    # ------------------------------------------------------------------------- shared
    def _take(self) -> list[can.Message]:
        frames = self.poll()
        self.frames.extend(frames)
        for msg in frames:
            client = self._clients.get(node_of(msg.arbitration_id))
            if client is not None and msg.arbitration_id == cob_id(FunctionCode.SDO_TX,
                                                                   client.node_id):
                client.on_response(bytes(msg.data))
        return frames

    def _transfer(self, node: int, request: SdoRequest) -> SdoRequest:
        client = self._clients[node]
        while not request.done:
            frame = client.tick()
            if frame is not None:
                self.send(can.Message(arbitration_id=frame[0], data=frame[1],
                                      is_extended_id=False))
            self._take()
        return request

    def read(self, node: int, index: int, subindex: int = 0) -> int:
        """An object's value over SDO; AssertionError naming the object if refused."""
        request = self._transfer(node, self._clients[node].read(index, subindex))
        if request.error is not None or request.result is None:
            raise AssertionError(f"node {node}: {request.describe()}: {request.error}")
        return request.result

    def write(self, node: int, index: int, subindex: int, value: int, size: int) -> None:
        """Write an object over SDO; AssertionError naming it and the abort if refused."""
        request = self._transfer(node, self._clients[node].write(index, subindex, value, size))
        if request.error is not None:
            raise AssertionError(f"node {node}: {request.describe()}: {request.error}")

    def nmt(self, command: NmtCommand, node: int) -> None:
        """Send an NMT command to ``node``."""
        self.send(can.Message(arbitration_id=FunctionCode.NMT, data=bytes([command, node]),
                              is_extended_id=False))

    def reset_node(self, node: int, timeout_s: float = 5.0) -> None:
        """NMT reset node, then wait for its boot-up."""
        seen = len(self.frames)
        self.nmt(NmtCommand.RESET_NODE, node)
        boot_up = cob_id(FunctionCode.HEARTBEAT, node)
        if not self.wait_for(lambda m: m.arbitration_id == boot_up
                             and bytes(m.data) == bytes([NmtState.INITIALISING]),
                             timeout_s, since=seen):
            raise AssertionError(f"node {node}: no boot-up within {timeout_s:g} s of NMT "
                                 "reset node")

    def wait_for(self, predicate: Callable[[can.Message], bool], timeout_s: float,
                 since: int | None = None) -> can.Message | None:
        """The first frame received (from index ``since`` of ``frames``, else from now) for
        which ``predicate`` holds, within ``timeout_s`` of bus time."""
        start = len(self.frames) if since is None else since
        for msg in self.frames[start:]:
            if predicate(msg):
                return msg
        for _ in range(max(1, round(timeout_s / self.period_s))):
            for msg in self._take():
                if predicate(msg):
                    return msg
        return None


class LockstepMaster(DriveMaster):
    """The description's emulated drives in this process; each poll is one SYNC period."""

    def __init__(self, options: BenchOptions) -> None:
        machine = options.machine_description()
        super().__init__(machine)
        channel = free_channel("walk")
        self.bus = LockstepBus(channel=channel)
        self.clock = self.bus.clock
        plant = options.plant
        cutting = workpiece(options.seed, options.material_factor, plant.tooth_scatter)
        self._drive_buses: list[LockstepBus] = []
        self.drives: list[ServoDrive] = []
        for config in options.drives or drive_configs(machine, cutting, plant):
            compile_drive_kernels(config)
            bus = LockstepBus(channel=channel)
            self._drive_buses.append(bus)
            self.drives.append(ServoDrive(bus, self.clock, config))
        self.period_ns = machine.bus.period_ns
        self.heartbeat_every = max(1, round(machine.bus.controller_heartbeat_ms * 1e6
                                            / self.period_ns))
        self._heartbeat = False
        self.periods = 0

    def send(self, msg: can.Message) -> None:
        """Send one frame on the lockstep channel."""
        self.bus.send(msg)

    def poll(self) -> list[can.Message]:
        """Advance one period: the drives serve it; the frames they sent."""
        self.periods += 1
        self.clock.advance_to_ns(self.periods * self.period_ns)
        if self._heartbeat and self.periods % self.heartbeat_every == 0:
            self.send(_heartbeat_frame(self.node_id))
        for drive in self.drives:
            drive.service()
        frames = []
        while (msg := self.bus.recv(0.0)) is not None:
            frames.append(msg)
        return frames

    def set_heartbeat(self, on: bool) -> None:
        """The master's heartbeat from the next period on (or none)."""
        self._heartbeat = on

    def close(self) -> None:
        """Leave the lockstep channel."""
        for bus in (self.bus, *self._drive_buses):
            bus.shutdown()


class LiveMaster(DriveMaster):
    """A master on a real bus (the wall clock): each poll waits one period for frames."""

    def __init__(self, machine: MachineDescription, interface: str, channel: str,
                 session: RealtimeSession | None = None,
                 tmp: tempfile.TemporaryDirectory[str] | None = None) -> None:
        super().__init__(machine)
        with session_queue_depth(interface, "hil master"):
            self.bus = can.Bus(interface=interface, channel=channel)
        self.session = session
        self._tmp = tmp
        self._heartbeat: can.broadcastmanager.CyclicSendTaskABC | None = None

    def send(self, msg: can.Message) -> None:
        """Send one frame."""
        self.bus.send(msg)

    def poll(self) -> list[can.Message]:
        """The frames of the next period (waiting on the bus, not sleeping)."""
        frames = []
        deadline = time.monotonic() + self.period_s
        while (remaining := deadline - time.monotonic()) > 0:
            msg = self.bus.recv(remaining)
            if msg is not None:
                frames.append(msg)
        return frames

    def set_heartbeat(self, on: bool) -> None:
        """Start or stop a periodic heartbeat task on the bus."""
        if on and self._heartbeat is None:
            period_s = self.machine.bus.controller_heartbeat_ms / 1e3
            self._heartbeat = self.bus.send_periodic(_heartbeat_frame(self.node_id), period_s)
        elif not on and self._heartbeat is not None:
            self._heartbeat.stop()
            self._heartbeat = None

    def lost_frames(self) -> int | None:
        """Sequence gaps the bus counted (``unixcan``); None on a bus that does not count."""
        return transport_lost(self.bus)

    def close(self) -> None:
        """Stop the heartbeat, release the bus, stop the emulator the session started."""
        self.set_heartbeat(False)
        self.bus.shutdown()
        if self.session is not None:
            self.session.stop()
        if self._tmp is not None:
            self._tmp.cleanup()


def _heartbeat_frame(node_id: int) -> can.Message:
    return can.Message(arbitration_id=cob_id(FunctionCode.HEARTBEAT, node_id),
                       data=bytes([NmtState.OPERATIONAL]), is_extended_id=False)


def open_master(spec: RigSpec, options: BenchOptions) -> DriveMaster:
    """The drives of ``spec``'s target with this process as their master."""
    machine = options.machine_description()
    if spec.target == "lockstep":
        return LockstepMaster(options)
    if spec.target == "external":
        if spec.interface is None or spec.channel is None:
            raise ValueError("the external rig needs --rig-interface and --rig-channel")
        return LiveMaster(machine, spec.interface, spec.channel)
    interface, channel = choose_bus(spec.interface, spec.channel)
    tmp = tempfile.TemporaryDirectory(prefix="hil-walk-") if spec.out_dir is None else None
    out_dir = spec.out_dir if tmp is None else Path(tmp.name)
    assert out_dir is not None
    session = RealtimeSession(SessionOptions(
        out_dir=out_dir, interface=interface, channel=channel, machine=machine,
        with_firmware=False, seed=options.seed)).start()
    return LiveMaster(machine, interface, channel, session, tmp)
