"""A scripted service thread for the emulated drives: a fake wall clock and a scripted bus.

The service thread of :mod:`drive_emulator.attach` runs here round by round, without its
thread: each frame becomes readable at a moment the test chooses, and the thread can be held
up on its way out of a receive, as a preempted thread is. :func:`bring_up` leaves the main
drive moving at a constant speed (CSV), so its position at any moment is known.
"""

from __future__ import annotations

import heapq
import itertools

import can
import pytest
from drive_rig import download_request, pdo_mapping_writes

from dbc import load_contract, load_machine
from dbc.cia301 import (
    SYNC_COB_ID,
    FunctionCode,
    NmtCommand,
    cob_id,
)
from dbc.cia402 import (
    CMD_ENABLE_OPERATION,
    CMD_SHUTDOWN,
    CMD_SWITCH_ON,
    MODE_CSV,
    PowerState,
)
from drive_emulator.attach import EmulatedDrives, EmulatorConfig
from drive_emulator.config import lift_drive_config, main_drive_config
from transports.clock import WallClock

MAIN_NODE = 1
MASTER_HEARTBEAT_ID = cob_id(FunctionCode.HEARTBEAT, 0x7F)
TPDO1 = load_contract().pdo("TPDO1", MAIN_NODE)
START_NS = 1_000_000_000  # the plants' substeps fall on whole 100 µs from here
PERIOD_NS = 1_000_000
FREE_ROUND_NS = 500_000  # the thread's one round between two SYNCs
SETTLE_PERIODS = 400  # brake open (60 ms), speed loop and axial mode settled
VELOCITY_INC_S = 2_000_000  # 10 mm/s of the ram: clear of the friction's Stribeck region
OFF_GRID_NS = 30_000  # the SYNC under test falls between two plant substeps
SUBSTEP_NS = round(main_drive_config().substep_s * 1e9)
SUBSTEP_MOTION_INC = VELOCITY_INC_S * SUBSTEP_NS / 1e9


class FakeWallClock(WallClock):
    """Wall-clock time that moves only when the test (or a held-up thread) moves it; the
    epoch is its zero, so a frame stamped ``t_ns / 1e9`` was on the bus at ``t_ns``."""

    def __init__(self, start_ns: int) -> None:
        self.time_ns = start_ns

    def now_ns(self) -> int:
        """The fake present."""
        return self.time_ns

    def now_s(self) -> float:
        """The fake present in seconds."""
        return self.time_ns / 1e9

    def epoch_s(self) -> float:
        """The fake present as a frame timestamp."""
        return self.time_ns / 1e9

    def sleep_until_ns(self, deadline_ns: int, spin_ns: int = 200_000) -> int:
        """Move on to ``deadline_ns`` at once."""
        self.time_ns = max(self.time_ns, deadline_ns)
        return self.time_ns


class ScriptedBus(can.BusABC):
    """A bus on which each frame becomes readable at a moment of the fake clock.

    Attributes:
        stall_ns: the next receive that finds nothing holds the reader up this long on its way
            out (the clock jumps on by it), once.
    """

    def __init__(self, clock: FakeWallClock) -> None:
        self.clock = clock
        self.channel_info = "scripted"
        self.stall_ns = 0
        self._sent: list[can.Message] = []
        self._arriving: list[tuple[int, int, can.Message]] = []
        self._order = itertools.count()
        super().__init__(channel="scripted")

    def deliver(self, msg: can.Message, arrival_ns: int) -> None:
        """``msg`` can be read from ``arrival_ns`` on."""
        heapq.heappush(self._arriving, (arrival_ns, next(self._order), msg))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Keep what the drives send."""
        self._sent.append(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame readable now, else None at once (the fake clock never waits)."""
        arriving = self._arriving
        if arriving and arriving[0][0] <= self.clock.time_ns:
            return heapq.heappop(arriving)[2]
        self.clock.time_ns += self.stall_ns
        self.stall_ns = 0
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True

    def taken(self) -> list[can.Message]:
        """What the drives sent since the last call."""
        sent, self._sent = self._sent, []
        return sent


class Rig:
    """The main drive (no cutting load) and the lift drive, serviced round by round."""

    def __init__(self) -> None:
        self.clock = FakeWallClock(START_NS)
        self.bus = ScriptedBus(self.clock)
        config = EmulatorConfig(drives=(main_drive_config(), lift_drive_config()))
        self.drives = EmulatedDrives(self.bus, config, self.clock)
        self.drives._power_on()

    def close(self) -> None:
        """Power the drives off and close the bus."""
        self.drives.stop()
        self.bus.shutdown()

    def round(self) -> list[can.Message]:
        """One round of the service thread at the present; what the drives sent."""
        self.drives._round(self.clock.time_ns)
        return self.bus.taken()

    def round_at(self, at_ns: int) -> list[can.Message]:
        """The thread's receive returns at ``at_ns``; then one round."""
        assert at_ns >= self.clock.time_ns, "the fake clock never goes back"
        self.clock.time_ns = at_ns
        return self.round()

    def send(self, msg: can.Message, arrival_ns: int | None = None) -> None:
        """The master's frame, readable from ``arrival_ns`` on (default: now)."""
        self.bus.deliver(msg, self.clock.time_ns if arrival_ns is None else arrival_ns)

    def sync(self, sync_ns: int, arrival_ns: int | None = None) -> None:
        """A SYNC on the bus at ``sync_ns`` (its timestamp), readable from ``arrival_ns`` on."""
        msg = can.Message(timestamp=sync_ns / 1e9, arbitration_id=SYNC_COB_ID,
                          is_extended_id=False)
        self.bus.deliver(msg, sync_ns if arrival_ns is None else arrival_ns)

    def on_time_period(self, sync_ns: int) -> int:
        """A SYNC read the moment it is on the bus, one round between it and the next; the
        main drive's TPDO1 position."""
        self.sync(sync_ns)
        frames = self.round_at(sync_ns)
        self.round_at(sync_ns + FREE_ROUND_NS)
        return position_inc(frames)


def at_speed_inc(last_sync_ns: int, last_position_inc: int, at_ns: int) -> float:
    """The position at ``at_ns`` of the main drive moving at ``VELOCITY_INC_S`` since it was
    at ``last_position_inc`` at ``last_sync_ns``."""
    return last_position_inc + VELOCITY_INC_S * (at_ns - last_sync_ns) / 1e9


def tpdo1(frames: list[can.Message]) -> tuple[int, int]:
    """The position (increments) and torque (per mille) in the one TPDO1 of the main drive
    among ``frames``."""
    samples = [TPDO1.decode(msg.data) for msg in frames if msg.arbitration_id == TPDO1.frame_id]
    assert len(samples) == 1, f"expected one TPDO1 of node {MAIN_NODE}, got {samples}"
    return int(samples[0].position_actual), int(samples[0].torque_actual)


def position_inc(frames: list[can.Message]) -> int:
    """The position in the one TPDO1 of the main drive among ``frames``."""
    return tpdo1(frames)[0]


def master_heartbeat() -> can.Message:
    """The NMT master's heartbeat (operational): a frame that wakes the thread."""
    return can.Message(arbitration_id=MASTER_HEARTBEAT_ID, data=bytes([5]),
                       is_extended_id=False)


def download(index: int, subindex: int, value: int, size: int, signed: bool = False
             ) -> can.Message:
    """An expedited SDO download to the main drive."""
    return can.Message(arbitration_id=cob_id(FunctionCode.SDO_RX, MAIN_NODE),
                       data=download_request(index, subindex, value, size, signed),
                       is_extended_id=False)


def tpdo_configuration() -> list[can.Message]:
    """The main axis's TPDOs of the machine description, by the CiA 301 procedure."""
    axis = load_machine().axis_of_node(MAIN_NODE)
    assert axis is not None
    return [download(*write) for pdo in axis.tpdos
            for write in pdo_mapping_writes(True, pdo.number, [obj.entry for obj in pdo.mapped],
                                            pdo.frame_cob_id(True, MAIN_NODE),
                                            pdo.transmission_type)]


def bring_up(rig: Rig, sync_period_us: int = 0) -> tuple[int, int]:
    """The main drive operational in CSV at ``VELOCITY_INC_S``, settled; the time and
    position of the last SYNC, read the moment it was on the bus.

    Args:
        rig: the drives.
        sync_period_us: written to the main drive's 0x1006 (communication cycle period),
            which arms its SYNC monitor; 0 leaves it unconfigured, as a drive ships.
    """
    requests = [*tpdo_configuration(), download(0x6060, 0, MODE_CSV, 1),
                download(0x60FF, 0, VELOCITY_INC_S, 4, signed=True),
                download(0x1006, 0, sync_period_us, 4)]
    for request in requests:
        rig.send(request)
    rig.send(can.Message(arbitration_id=FunctionCode.NMT, is_extended_id=False,
                         data=bytes([NmtCommand.START, MAIN_NODE])))
    answers = [bytes(msg.data) for msg in rig.round()
               if msg.arbitration_id == cob_id(FunctionCode.SDO_TX, MAIN_NODE)]
    assert [answer[0] for answer in answers] == [0x60] * len(requests)
    sync_ns = START_NS
    for command in (CMD_SHUTDOWN, CMD_SWITCH_ON, CMD_ENABLE_OPERATION):
        rig.send(download(0x6040, 0, command, 2))
        sync_ns += PERIOD_NS
        rig.on_time_period(sync_ns)
    assert rig.drives.drives[0].device.state is PowerState.OPERATION_ENABLED
    positions = []
    for _ in range(SETTLE_PERIODS):
        sync_ns += PERIOD_NS
        positions.append(rig.on_time_period(sync_ns))
    moved_inc = positions[-1] - positions[-2]
    assert moved_inc == pytest.approx(VELOCITY_INC_S * PERIOD_NS / 1e9, abs=2.0)
    return sync_ns, positions[-1]
