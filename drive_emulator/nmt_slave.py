"""The drive's NMT slave (CiA 301): boot-up, state changes, reset node, reset communication.

Pre-operational answers SDO and SYNC; operational adds the PDOs; stopped answers only NMT
(and keeps its heartbeat). Reset communication restores 0x1000-0x1FFF and boots again;
reset node restores every object and the drive functions. Leaving operational while the drive
is enabled quick-stops it when 0x6007 asks for a reaction, since its cyclic commands stop.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from dbc.cia402 import PowerState
from drive_emulator.nmt import (
    NEVER_NS,
    NMT_PRE_OPERATIONAL,
    NMT_RESET_COMMUNICATION,
    NMT_RESET_NODE,
    NMT_START,
    NMT_STOP,
    NmtState,
)

if TYPE_CHECKING:
    from drive_emulator.drive import ServoDrive

HEARTBEAT_BASE = 0x700


class NmtSlave:
    """NMT state and commands of one drive."""

    def __init__(self, drive: ServoDrive) -> None:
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
        drive.send(HEARTBEAT_BASE + drive.node_id, b"\x00")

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

    def on_command(self, data: bytearray) -> None:
        """An NMT frame (COB-ID 0): act on it when it addresses this node or all."""
        drive = self.drive
        if len(data) != 2:
            drive.frames_ignored += 1
            return
        command, node = data[0], data[1]
        if node not in (0, drive.node_id):
            return
        if command == NMT_START:
            self.set_state(NmtState.OPERATIONAL)
        elif command == NMT_STOP:
            self.set_state(NmtState.STOPPED)
        elif command == NMT_PRE_OPERATIONAL:
            self.set_state(NmtState.PRE_OPERATIONAL)
        elif command == NMT_RESET_NODE:
            self.reset_node()
        elif command == NMT_RESET_COMMUNICATION:
            self.reset_communication()
        else:
            drive.frames_ignored += 1

    def reset_communication(self) -> None:
        """The communication objects 0x1000-0x1FFF to their defaults, then boot."""
        drive = self.drive
        self.set_state(NmtState.INITIALISING)
        drive.store.restore_defaults(0x1000, 0x1FFF)
        drive.sdo.reset()
        drive.pdos.rebuild()
        drive.refresh()
        self.boot()

    def reset_node(self) -> None:
        """Every object to its default, the drive functions to power-on, then boot."""
        drive = self.drive
        drive.store.restore_defaults()
        drive.reset_drive()
        self.state = NmtState.INITIALISING
        drive.pdos.rebuild()
        drive.refresh()
        self.boot()
