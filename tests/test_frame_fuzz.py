"""No datagram or frame content stops a node: the `unixcan` decoder, the emulator's real-time
service thread and the firmware's loop survive random input of every kind.

The flood at a lockstep pair of drives is in ``test_drive_fuzz.py``; its frame generator
(odd DLCs, remote, error, extended and FD frames, absurd timestamps) is used here too.
Everything is seeded: the same datagrams and frames every run.
"""

from __future__ import annotations

import math
import random
import shutil
import socket
import struct
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Final

import can
import pytest
from test_drive_fuzz import ABSURD_TIMESTAMPS_S, node_ids, random_frame, silences_a_drive

import drive_emulator
from controller_fw.node import EMCY_KEPT
from controller_fw.status import MESSAGES_KEPT, Phase, Status
from dbc.cia301 import SYNC_COB_ID, FunctionCode, NmtState, SdoClientCommand, cob_id
from dbc.dbc_file import CONTROLLER_COMMANDS
from drive_emulator.attach import EmulatedDrives
from rig.lockstep import BenchOptions, LockstepBench
from transports import unixcan_wire as wire
from transports.clock import WallClock
from transports.lockstep import LockstepBus
from transports.unixcan import ENV_DIRECTORY, UnixCanBus

DATAGRAMS_PER_KIND: Final = 35_000
TIMEOUT_S: Final = 10.0
NODES: Final = (1, 2)
DEVICE_TYPE: Final = 0x0002_0192
NOT_A_NUMBER_S: Final = (math.nan, math.inf, -math.inf, 1e300)
# Header field offsets (transports/unixcan_wire.py's table).
FLAGS_AT, TIMESTAMP_AT, ID_AT, DLC_AT, DATA_BYTES_AT = 3, 16, 24, 28, 29


# ------------------------------------------------------------------------ wire decoder
def _random_bits_float(rng: random.Random) -> float:
    """Any 64-bit pattern as a double: NaNs with payloads, infinities, subnormals."""
    value: float = struct.unpack("<d", rng.randbytes(8))[0]
    return value


def _mutated(rng: random.Random, datagram: bytes) -> bytes:
    """A well-formed datagram with one or more header fields set to anything."""
    out = bytearray(datagram)
    for _ in range(rng.randint(1, 3)):
        field = rng.randrange(5)
        if field == 0:
            out[FLAGS_AT] = rng.getrandbits(8)
        elif field == 1:
            timestamp_s = (rng.choice(ABSURD_TIMESTAMPS_S) if rng.random() < 0.5
                           else _random_bits_float(rng))
            struct.pack_into("<d", out, TIMESTAMP_AT, timestamp_s)
        elif field == 2:
            struct.pack_into("<I", out, ID_AT, rng.getrandbits(32))
        elif field == 3:
            out[DLC_AT] = rng.getrandbits(8)
        else:  # a data length, with or without the bytes it announces
            data_bytes = rng.randint(0, 70)
            out[DATA_BYTES_AT] = data_bytes
            if rng.random() < 0.7:
                del out[wire.HEADER_BYTES:]
                out += rng.randbytes(data_bytes)
    if rng.random() < 0.1:  # cut short or padded
        size = rng.randint(0, len(out) + 4)
        out = out[:size] + bytearray(rng.randbytes(max(0, size - len(out))))
    return bytes(out)


def _check_accepted(datagram: bytes, decoded: tuple[int, int, can.Message]) -> None:
    """What the decoder lets through is exactly what `encode` makes: re-encoding gives the
    same bytes, so every field is in range and the timestamp is a number in range."""
    sender_id, sequence, msg = decoded
    assert 0.0 <= msg.timestamp <= wire.MAX_TIMESTAMP_S
    assert wire.encode(msg, sender_id, sequence, msg.timestamp) == datagram


def test_random_datagrams_never_raise_and_only_well_formed_ones_decode() -> None:
    rng = random.Random(1)
    counts = {"random bytes": 0, "valid header": 0, "mutated header": 0}
    accepted = refused_absurd = 0
    ids = [SYNC_COB_ID, *node_ids(1), *node_ids(2)]
    for _ in range(DATAGRAMS_PER_KIND):
        size = rng.randint(0, wire.MAX_DATAGRAM_BYTES + 2)
        prefix = wire.MAGIC + bytes([wire.VERSION]) if rng.random() < 0.5 else b""
        datagram = (prefix + rng.randbytes(size))[:size]
        decoded = wire.decode(datagram, "fuzz")
        counts["random bytes"] += 1
        if decoded is not None:
            _check_accepted(datagram, decoded)
            accepted += 1
    for _ in range(DATAGRAMS_PER_KIND):
        msg = random_frame(rng, ids)
        timestamp_s = (rng.choice(ABSURD_TIMESTAMPS_S) if rng.random() < 0.4
                       else rng.uniform(0.0, 2e9))
        datagram = wire.encode(msg, rng.getrandbits(64), rng.getrandbits(32), timestamp_s)
        decoded = wire.decode(datagram, "fuzz")
        counts["valid header"] += 1
        in_range = 0.0 <= timestamp_s <= wire.MAX_TIMESTAMP_S
        assert (decoded is not None) == in_range, (timestamp_s, msg)
        if decoded is None:
            refused_absurd += 1
        else:
            _check_accepted(datagram, decoded)
            accepted += 1
        mutated = _mutated(rng, datagram)
        decoded = wire.decode(mutated, "fuzz")
        counts["mutated header"] += 1
        if decoded is not None:
            _check_accepted(mutated, decoded)
            accepted += 1
    assert sum(counts.values()) >= 100_000
    assert refused_absurd > 5_000  # NaN, ±inf, ±1e300 and -1 s were all sent, and refused
    assert accepted > 20_000  # and the decoder did not simply refuse everything


# ------------------------------------------------------------ the emulator's service thread
def _wait_for(bus: can.BusABC, cob_id_: int, data: bytes | None = None) -> can.Message:
    """The next frame with ``cob_id_`` (and ``data``, if given), within ``TIMEOUT_S``."""
    clock = WallClock()
    give_up_ns = clock.now_ns() + round(TIMEOUT_S * 1e9)
    while (remaining_ns := give_up_ns - clock.now_ns()) > 0:
        msg = bus.recv(remaining_ns / 1e9)
        if (msg is not None and msg.arbitration_id == cob_id_
                and (data is None or bytes(msg.data) == data)):
            return msg
    raise AssertionError(f"no frame 0x{cob_id_:03X} {data!r} within {TIMEOUT_S} s")


def _wait_for_boot_ups(bus: can.BusABC) -> None:
    """Both drives' boot-up messages, in whatever order, within ``TIMEOUT_S``."""
    clock = WallClock()
    give_up_ns = clock.now_ns() + round(TIMEOUT_S * 1e9)
    waiting = {cob_id(FunctionCode.HEARTBEAT, node) for node in NODES}
    while waiting and (remaining_ns := give_up_ns - clock.now_ns()) > 0:
        msg = bus.recv(remaining_ns / 1e9)
        if msg is not None and msg.data == bytes([NmtState.INITIALISING]):
            waiting.discard(msg.arbitration_id)
    assert not waiting, f"no boot-up from {sorted(waiting)} within {TIMEOUT_S} s"


def _sdo_request(node: int, command: int, index: int, value: int = 0) -> can.Message:
    return can.Message(arbitration_id=cob_id(FunctionCode.SDO_RX, node), is_extended_id=False,
                       data=struct.pack("<BHBI", command, index, 0, value))


def _answers_device_type(master: can.BusABC, node: int) -> None:
    """The drive answers an SDO read of 0x1000 with the CiA 402 device type."""
    master.send(_sdo_request(node, SdoClientCommand.INITIATE_UPLOAD << 5, 0x1000))
    _wait_for(master, cob_id(FunctionCode.SDO_TX, node),
              struct.pack("<BHBI", 0x43, 0x1000, 0, DEVICE_TYPE))


def _syncs_seen(drives: EmulatedDrives) -> tuple[int, int, int]:
    """SYNCs the service thread answered and dropped as stale, and SYNCs node 1 ran."""
    stats = drives.stats
    return stats.sync_receive.count, stats.stale_syncs, drives.drives[0].sync_count


@pytest.mark.realtime
def test_the_service_thread_survives_absurd_timestamps_and_frames_of_every_kind() -> None:
    """On a python-can ``virtual`` bus that keeps the sender's timestamps: SYNCs stamped NaN,
    ±inf and 1e300, frames at 0x080 that are no SYNC (remote, extended, error, FD), an SDO
    request with DLC 3 and 2,000 random frames leave both drives answering and heartbeating."""
    channel = f"fuzz-{uuid.uuid4().hex}"
    drives_bus = can.Bus(interface="virtual", channel=channel)
    master = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        with drive_emulator.attach(drives_bus) as drives:
            _wait_for_boot_ups(master)
            for node in NODES:
                download_2_bytes = SdoClientCommand.INITIATE_DOWNLOAD << 5 | 0x0B
                master.send(_sdo_request(node, download_2_bytes, 0x1017, 20))  # heartbeat 20 ms
                _wait_for(master, cob_id(FunctionCode.SDO_TX, node))
            _answers_device_type(master, 1)
            before = _syncs_seen(drives)
            for flags in ({"is_remote_frame": True}, {"is_extended_id": True},
                          {"is_error_frame": True}, {"is_fd": True}):
                master.send(can.Message(timestamp=math.nan, arbitration_id=SYNC_COB_ID,
                                        data=bytes(64 if "is_fd" in flags else 0),
                                        check=False, **{"is_extended_id": False, **flags}))
            _answers_device_type(master, 1)  # answered after the frames before it
            assert _syncs_seen(drives) == before  # none of them was a SYNC

            for timestamp_s in NOT_A_NUMBER_S:
                master.send(can.Message(timestamp=timestamp_s, arbitration_id=SYNC_COB_ID,
                                        is_extended_id=False))
            _answers_device_type(master, 1)
            answered, stale, ran = (after - first for after, first
                                    in zip(_syncs_seen(drives), before, strict=True))
            assert answered + stale == len(NOT_A_NUMBER_S)  # each one a SYNC
            assert answered >= 1 and ran == answered  # the drives ran the latest of each batch

            master.send(can.Message(arbitration_id=cob_id(FunctionCode.SDO_RX, 2),
                                    is_extended_id=False, data=bytes([0x40, 0x18, 0x10])))
            _wait_for(master, cob_id(FunctionCode.SDO_TX, 2),
                      struct.pack("<BHBI", 0x80, 0x1018, 0, 0x0607_0010))  # length abort

            rng = random.Random(2)
            ids = [0, SYNC_COB_ID, *node_ids(1), *node_ids(2)]
            for _ in range(2_000):
                msg = random_frame(rng, ids)
                if not silences_a_drive(msg, NODES):
                    master.send(msg)
            for node in NODES:
                _answers_device_type(master, node)
                _wait_for(master, cob_id(FunctionCode.HEARTBEAT, node),
                          bytes([NmtState.PRE_OPERATIONAL]))
            assert drives.running
            assert drives.error is None
    finally:
        master.shutdown()
        drives_bus.shutdown()


@pytest.fixture
def unixcan_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A private ``UNIXCAN_DIR`` short enough for socket paths."""
    directory = Path(tempfile.mkdtemp(prefix="ucf-", dir="/tmp"))
    monkeypatch.setenv(ENV_DIRECTORY, str(directory))
    yield directory
    shutil.rmtree(directory, ignore_errors=True)


@pytest.mark.realtime
def test_the_service_thread_on_unixcan_counts_absurd_datagrams_and_keeps_answering(
        unixcan_dir: Path) -> None:
    """Datagrams of a SYNC stamped NaN, ±inf or 1e300 (or with impossible fields) sent
    straight to the emulator's socket are counted as malformed; the drives keep answering."""
    channel = f"f{uuid.uuid4().hex[:8]}"
    drives_bus = UnixCanBus(channel)
    (drives_socket,) = (unixcan_dir / channel).glob(f"*{wire.SOCKET_SUFFIX}")
    master = UnixCanBus(channel)
    try:
        with drive_emulator.attach(drives_bus) as drives:
            _wait_for_boot_ups(master)
            sync = can.Message(arbitration_id=SYNC_COB_ID, is_extended_id=False)
            bad = [wire.encode(sync, 7, sequence, timestamp_s)
                   for sequence, timestamp_s in enumerate((*NOT_A_NUMBER_S, -1.0))]
            good = wire.encode(sync, 7, len(bad), 1.0)
            bad += [good[:DLC_AT] + bytes([200]) + good[DLC_AT + 1:],  # dlc 200
                    good[:FLAGS_AT] + bytes([wire.FLAG_BRS]) + good[FLAGS_AT + 1:]]  # BRS, no FD
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as raw:
                for datagram in bad:
                    raw.sendto(datagram, str(drives_socket))
            for node in NODES:
                _answers_device_type(master, node)
            assert drives_bus.stats.malformed_received == len(bad)
            assert drives.running
            assert drives.error is None
    finally:
        master.shutdown()
        drives_bus.shutdown()


# ----------------------------------------------------------------------- the firmware
FIRMWARE_FUZZ_CYCLES: Final = 1_000
FIRMWARE_FRAMES_PER_CYCLE: Final = 20


def _run_up(bench: LockstepBench) -> Status:
    """Step ``bench`` until its machine cycle runs; the firmware's status."""
    status = bench.firmware.status
    for _ in range(3_000):
        bench.step()
        if status.phase in (Phase.RUN, Phase.FAULT):
            break
    assert status.phase is Phase.RUN, status.messages
    return status


def test_random_frames_never_stop_the_firmware_loop() -> None:
    """20,000 random frames, many at the drives' COB-IDs (TPDOs, SDO answers, heartbeats,
    EMCYs), while the machine runs: the firmware's cycle never raises, it sends its SYNC
    every period, and a fault it reacts to is a named one in its status."""
    bench = LockstepBench(BenchOptions(seed=1, trace=False))
    attacker = LockstepBus(channel=bench.channel)
    try:
        _run_up(bench)
        while attacker.recv(0.0) is not None:
            pass
        rng = random.Random(3)
        ids = [bench.firmware.contract.codec("CTRL_COMMAND").frame_id, *node_ids(1),
               *node_ids(2)]
        for cycle in range(FIRMWARE_FUZZ_CYCLES):
            for _ in range(FIRMWARE_FRAMES_PER_CYCLE):
                attacker.send(random_frame(rng, ids))
            bench.step()
            syncs = 0  # the attacker hears every frame but its own: these are the firmware's
            while (msg := attacker.recv(0.0)) is not None:
                syncs += msg.arbitration_id == SYNC_COB_ID
            assert syncs == 1, f"cycle {cycle}: {syncs} SYNCs from the firmware"
        final = bench.firmware.status
        assert final.phase in (Phase.RUN, Phase.FAULT, Phase.ESTOP, Phase.DONE)
        if final.phase is not Phase.RUN:
            assert final.fault, final.messages  # a stop always says why
    finally:
        attacker.shutdown()
        bench.close()


def test_a_flood_of_commands_and_emcys_keeps_the_firmware_bounded() -> None:
    """Thousands of distinct CTRL_COMMAND frames and spoofed EMCYs: the firmware keeps its
    first messages and its latest EMCYs, counts the rest, and runs on."""
    bench = LockstepBench(BenchOptions(seed=1, trace=False))
    attacker = LockstepBus(channel=bench.channel)
    commands = 3 * MESSAGES_KEPT
    emcys = 4 * EMCY_KEPT
    try:
        status = _run_up(bench)
        codec = bench.firmware.contract.codec("CTRL_COMMAND")
        none = dict((name, value) for value, name in CONTROLLER_COMMANDS)["none"]
        for k in range(commands):
            attacker.send(can.Message(arbitration_id=codec.frame_id, is_extended_id=False,
                                      data=codec.encode((none, (k + 1) % 256))))
            if k % 2 == 1:
                bench.step()
        for k in range(emcys):  # "error reset or no error" from node 1, each one different
            attacker.send(can.Message(arbitration_id=cob_id(FunctionCode.EMCY, 1),
                                      is_extended_id=False,
                                      data=bytes([0, 0, 0, k % 256, 0, 0, 0, 0])))
            bench.step()
        node = bench.firmware.drives[0]
        assert len(status.messages) == MESSAGES_KEPT
        assert len(status.messages) + status.messages_left_out >= commands
        assert len(node.emcy) == EMCY_KEPT
        assert node.emcy_received >= emcys
        assert status.phase is Phase.RUN, status.fault
    finally:
        attacker.shutdown()
        bench.close()
