"""The drive's NMT slave (CiA 301): boot-up, state changes, reset node, reset communication.

Pre-operational answers SDO and SYNC; operational adds the PDOs; stopped answers only NMT
(and keeps its heartbeat). Reset communication restores 0x1000-0x1FFF and boots again;
reset node restores every object and the drive functions. Both start from the defaults, then
the parameters 0x1010 stored (:mod:`drive_emulator.parameters`). Leaving operational while the
drive is enabled quick-stops it when 0x6007 asks for a reaction, since its cyclic commands stop.

A communication error (heartbeat consumer, SYNC loss, RPDO deadline, bus-off) changes the NMT
state as the error behaviour 0x1029:1 says: 0 pre-operational (from operational only; the
EDS default, as CiA 301 has it), 1 no change, 2 stopped. The paper machine's description has
its master write 1, so that a drive that lost its master or SYNC keeps showing its fault
reaction (0x6007) in its PDOs.
"""

from __future__ import annotations

from enum import IntEnum
from typing import TYPE_CHECKING, Protocol

from dbc.cia301 import BROADCAST_NODE_ID, FunctionCode, NmtCommand, NmtState, cob_id
from dbc.cia402 import PowerState
from drive_emulator.nmt import NEVER_NS

if TYPE_CHECKING:
    from drive_emulator.cia402 import Cia402Device
    from drive_emulator.nmt import Watchdogs
    from drive_emulator.objects import ObjectStore
    from drive_emulator.parameters import StoredParameters
    from drive_emulator.pdo import PdoSet
    from drive_emulator.sdo import SdoServer


class NmtDrive(Protocol):
    """What the NMT slave reads of its drive and the calls it makes; ``frames_ignored`` it
    counts up."""

    @property
    def node_id(self) -> int: ...
    @property
    def store(self) -> ObjectStore: ...
    @property
    def parameters(self) -> StoredParameters: ...
    @property
    def device(self) -> Cia402Device: ...
    @property
    def pdos(self) -> PdoSet: ...
    @property
    def sdo(self) -> SdoServer: ...
    @property
    def watchdogs(self) -> Watchdogs: ...
    @property
    def service_ns(self) -> int: ...

    frames_ignored: int

    def send(self, cob_id: int, data: bytes) -> None: ...

    def refresh(self) -> None: ...

    def rebuild_dispatch(self) -> None: ...

    def reset_drive(self) -> None: ...


class ErrorBehaviour(IntEnum):
    """0x1029:1, what a communication error does to the NMT state (CiA 301 7.5.2.32)."""

    PRE_OPERATIONAL = 0  # only from operational
    NO_CHANGE = 1
    STOPPED = 2


class NmtSlave:
    """NMT state and commands of one drive."""

    def __init__(self, drive: NmtDrive) -> None:
        self.drive = drive
        self.state = NmtState.INITIALISING

    def boot(self) -> None:
        """Power-on or reset: self-test, boot-up message, pre-operational."""
        drive = self.drive
        drive.device.initialise()
        store, watchdogs = drive.store, drive.watchdogs
        watchdogs.configure_producer(store.get(0x1017, 0), drive.service_ns)
        watchdogs.configure_consumer(store.get(0x1016, 1))
        watchdogs.configure_sync(store.get(0x1006, 0))
        self.state = NmtState.PRE_OPERATIONAL
        drive.rebuild_dispatch()
        drive.send(cob_id(FunctionCode.HEARTBEAT, drive.node_id), bytes([NmtState.INITIALISING]))

    def set_state(self, state: NmtState) -> None:
        """Go to ``state`` (start, stop, enter pre-operational)."""
        drive = self.drive
        if self.state is NmtState.OPERATIONAL and state is not NmtState.OPERATIONAL:
            drive.watchdogs.sync_deadline_ns = NEVER_NS
            if drive.store.get(0x6007, 0) and drive.device.state is PowerState.OPERATION_ENABLED:
                drive.device.quick_stop()  # the cyclic commands stop with the PDOs
        if state is NmtState.OPERATIONAL and self.state is not NmtState.OPERATIONAL:
            drive.pdos.restart()
        self.state = state
        drive.rebuild_dispatch()

    def communication_error(self) -> None:
        """A communication error was detected: the state change 0x1029:1 asks for."""
        behaviour = self.drive.store.get(0x1029, 1)
        if behaviour == ErrorBehaviour.PRE_OPERATIONAL and self.state is NmtState.OPERATIONAL:
            self.set_state(NmtState.PRE_OPERATIONAL)
        elif behaviour == ErrorBehaviour.STOPPED and self.state is not NmtState.STOPPED:
            self.set_state(NmtState.STOPPED)

    def on_command(self, data: bytearray) -> None:
        """An NMT frame (COB-ID 0): act on it when it addresses this node or all."""
        drive = self.drive
        if len(data) != 2:
            drive.frames_ignored += 1
            return
        command, node = data[0], data[1]
        if node not in (BROADCAST_NODE_ID, drive.node_id):
            return
        if command == NmtCommand.START:
            self.set_state(NmtState.OPERATIONAL)
        elif command == NmtCommand.STOP:
            self.set_state(NmtState.STOPPED)
        elif command == NmtCommand.ENTER_PRE_OPERATIONAL:
            self.set_state(NmtState.PRE_OPERATIONAL)
        elif command == NmtCommand.RESET_NODE:
            self.reset_node()
        elif command == NmtCommand.RESET_COMMUNICATION:
            self.reset_communication()
        else:
            drive.frames_ignored += 1

    def reset_communication(self) -> None:
        """The communication objects 0x1000-0x1FFF to their defaults and stored values, then
        boot."""
        drive = self.drive
        self.set_state(NmtState.INITIALISING)
        drive.store.restore_defaults(0x1000, 0x1FFF)
        drive.parameters.apply(0x1000, 0x1FFF)
        drive.sdo.reset()
        drive.pdos.rebuild()
        drive.refresh()
        self.boot()

    def reset_node(self) -> None:
        """Every object to its default and stored value, the drive functions to power-on, then
        boot."""
        drive = self.drive
        drive.store.restore_defaults()
        drive.parameters.apply()
        drive.reset_drive()
        self.state = NmtState.INITIALISING
        drive.pdos.rebuild()
        drive.refresh()
        self.boot()
