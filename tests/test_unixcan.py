"""Tests of the `unixcan` cross-process bus, opened through python-can's plugin mechanism."""

from __future__ import annotations

import asyncio
import math
import multiprocessing
import multiprocessing.queues
import os
import re
import shutil
import socket
import struct
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transports import unixcan_wire as wire
from transports.unixcan import (
    ENV_DIRECTORY,
    UnixCanBus,
    UnixCanChannelError,
    UnixCanFrameError,
    UnixCanStats,
    default_directory,
)

RECV_TIMEOUT_S = 5.0
CHILD_START_TIMEOUT_S = 60.0
READY_ID = 0x700
PING_ID = 0x201
ECHO_ID = 0x181
HEADER_FIELDS = ("arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "dlc")
FIELDS = (*HEADER_FIELDS, "data", "is_fd", "bitrate_switch", "error_state_indicator")

BusFactory = Callable[..., UnixCanBus]


@pytest.fixture
def unixcan_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A private directory for this test's channels, also exported as ``UNIXCAN_DIR``."""
    short_dir: Path | None = None
    directory = tmp_path
    if len(os.fsencode(tmp_path)) > 60:  # keep socket paths inside sockaddr_un
        short_dir = directory = Path(tempfile.mkdtemp(prefix="uc-", dir="/tmp"))
    monkeypatch.setenv(ENV_DIRECTORY, str(directory))
    yield directory
    if short_dir is not None:
        shutil.rmtree(short_dir, ignore_errors=True)


@pytest.fixture
def channel() -> str:
    """A channel name used by this test only."""
    return f"t{uuid.uuid4().hex[:10]}"


@pytest.fixture
def open_bus(unixcan_dir: Path, channel: str) -> Iterator[BusFactory]:
    """Open buses on this test's channel through ``can.Bus``; all are shut down afterwards."""
    buses: list[can.BusABC] = []

    def factory(**kwargs: Any) -> UnixCanBus:
        bus = can.Bus(interface="unixcan", channel=channel, **kwargs)
        buses.append(bus)
        assert isinstance(bus, UnixCanBus)
        return bus

    yield factory
    for bus in buses:
        bus.shutdown()


def frame(counter: int, arbitration_id: int = PING_ID) -> can.Message:
    """A classic 11-bit frame carrying a counter in its first four bytes."""
    return can.Message(
        arbitration_id=arbitration_id,
        is_extended_id=False,
        data=counter.to_bytes(4, "little") + b"\xa5\x5a",
    )


def counter_of(msg: can.Message | None) -> int:
    """The counter a `frame` carries."""
    assert msg is not None
    return int.from_bytes(msg.data[:4], "little")


def assert_same_frame(received: can.Message | None, sent: can.Message, channel: str) -> None:
    """Every CAN field survived; channel and direction are the receiver's."""
    assert received is not None
    for field in FIELDS:
        assert getattr(received, field) == getattr(sent, field), field
    assert received.channel == channel
    assert received.is_rx


def socket_files(directory: Path) -> list[Path]:
    """Socket files currently in a channel directory."""
    return sorted(directory.glob(f"*{wire.SOCKET_SUFFIX}"))


@st.composite
def messages(draw: st.DrawFn) -> can.Message:
    """Any frame the bus must carry: data, remote, error and CAN FD frames."""
    kind = draw(st.sampled_from(["data", "remote", "error", "fd"]))
    extended = draw(st.booleans())
    max_id = wire.MAX_EXTENDED_ID if extended or kind == "error" else wire.MAX_STANDARD_ID
    arbitration_id = draw(st.integers(0, max_id))
    if kind == "remote":
        return can.Message(
            arbitration_id=arbitration_id,
            is_extended_id=extended,
            is_remote_frame=True,
            dlc=draw(st.integers(0, 8)),
        )
    is_fd = kind == "fd"
    data = draw(st.binary(max_size=64 if is_fd else 8))
    # Classic frames may carry a dlc that disagrees with the data, as fault injection does.
    dlc = len(data) if is_fd else draw(st.one_of(st.just(len(data)), st.integers(0, 15)))
    return can.Message(
        arbitration_id=arbitration_id,
        is_extended_id=extended,
        is_error_frame=kind == "error",
        dlc=dlc,
        data=data,
        is_fd=is_fd,
        bitrate_switch=is_fd and draw(st.booleans()),
        error_state_indicator=is_fd and draw(st.booleans()),
    )


def test_plugin_opens_a_unixcan_bus(open_bus: BusFactory, channel: str) -> None:
    bus = open_bus()
    assert bus.channel == channel
    assert bus.state is can.BusState.ACTIVE
    assert bus.protocol is can.CanProtocol.CAN_FD
    assert bus.fileno() >= 0


@pytest.mark.parametrize("bus_count", [2, 3])
def test_broadcast_reaches_all_others_not_self(open_bus: BusFactory, bus_count: int) -> None:
    buses = [open_bus() for _ in range(bus_count)]
    for index, sender in enumerate(buses):
        sender.send(frame(index))
        for receiver in buses:
            if receiver is sender:
                assert receiver.recv(0) is None
            else:
                assert counter_of(receiver.recv(RECV_TIMEOUT_S)) == index
    assert all(bus.stats.peers_now == bus_count - 1 for bus in buses)


def test_receive_own_messages(open_bus: BusFactory, channel: str) -> None:
    sender = open_bus(receive_own_messages=True)
    other = open_bus()
    sender.send(frame(7))
    own = sender.recv(RECV_TIMEOUT_S)
    assert counter_of(own) == 7
    assert own is not None and not own.is_rx and own.channel == channel
    assert counter_of(other.recv(RECV_TIMEOUT_S)) == 7
    assert sender.stats.peers_now == 1


def test_a_bus_opened_after_a_send_gets_the_next_frame(open_bus: BusFactory) -> None:
    sender = open_bus()
    sender.send(frame(1))
    late = open_bus()
    sender.send(frame(2))
    assert counter_of(late.recv(RECV_TIMEOUT_S)) == 2
    assert late.recv(0) is None


def test_every_field_round_trips(open_bus: BusFactory, channel: str) -> None:
    sender, receiver = open_bus(), open_bus()

    @settings(max_examples=300, deadline=None)
    @given(msg=messages())
    def check(msg: can.Message) -> None:
        before_s = time.time()
        sender.send(msg)
        received = receiver.recv(RECV_TIMEOUT_S)
        assert_same_frame(received, msg, channel)
        assert received is not None and before_s <= received.timestamp <= time.time()

    check()
    assert receiver.stats.receive_gaps == 0


@settings(max_examples=300, deadline=None)
@given(
    msg=messages(),
    sender_id=st.integers(0, 2**64 - 1),
    sequence=st.integers(0, wire.SEQUENCE_MODULUS - 1),
    timestamp_s=st.floats(0.0, wire.MAX_TIMESTAMP_S),
)
def test_codec_round_trips(
    msg: can.Message, sender_id: int, sequence: int, timestamp_s: float
) -> None:
    decoded = wire.decode(wire.encode(msg, sender_id, sequence, timestamp_s), "ch")
    assert decoded is not None
    assert decoded[:2] == (sender_id, sequence)
    assert_same_frame(decoded[2], msg, "ch")
    assert decoded[2].timestamp == timestamp_s


@pytest.mark.parametrize(
    ("msg", "field"),
    [
        (can.Message(arbitration_id=0x800, is_extended_id=False), "arbitration_id"),
        (can.Message(arbitration_id=0x2000_0000), "arbitration_id"),
        (can.Message(arbitration_id=1, data=bytes(9)), "data"),
        (can.Message(arbitration_id=1, data=bytes(65), is_fd=True), "data"),
        (can.Message(arbitration_id=1, dlc=16), "dlc"),
        (can.Message(arbitration_id=1, is_remote_frame=True, is_fd=True), "remote"),
    ],
)
def test_impossible_frames_are_refused_by_name(
    open_bus: BusFactory, msg: can.Message, field: str
) -> None:
    bus = open_bus()
    with pytest.raises(UnixCanFrameError, match=field):
        bus.send(msg)
    assert bus.stats.frames_sent == 0


def _echo_child(directory: str, channel: str, count: int, results: Any) -> None:
    with UnixCanBus(channel, directory=directory) as bus:
        bus.send(can.Message(arbitration_id=READY_ID, is_extended_id=False))
        for _ in range(count):
            msg = bus.recv(RECV_TIMEOUT_S)
            if msg is None:
                break
            msg.arbitration_id = ECHO_ID
            bus.send(msg)
        results.put(bus.stats)


def test_frames_cross_processes_in_order(
    open_bus: BusFactory, unixcan_dir: Path, channel: str
) -> None:
    count, window = 1000, 8  # the window stays below the 11-frame Linux queue
    bus = open_bus()
    context = multiprocessing.get_context("spawn")
    results: multiprocessing.queues.Queue[UnixCanStats] = context.Queue()
    child = context.Process(target=_echo_child, args=(str(unixcan_dir), channel, count, results))
    child.start()
    try:
        ready = bus.recv(CHILD_START_TIMEOUT_S)
        assert ready is not None and ready.arbitration_id == READY_ID
        sent, echoed = 0, list[int]()
        while len(echoed) < count:
            while sent < count and sent - len(echoed) < window:
                bus.send(frame(sent))
                sent += 1
            echo = bus.recv(RECV_TIMEOUT_S)
            assert echo is not None and echo.arbitration_id == ECHO_ID
            echoed.append(counter_of(echo))
        child_stats = results.get(timeout=RECV_TIMEOUT_S)
    finally:
        child.join(RECV_TIMEOUT_S)
        if child.is_alive():
            child.kill()
    assert child.exitcode == 0
    assert echoed == list(range(count))
    assert (child_stats.frames_received, child_stats.receive_gaps) == (count, 0)
    assert child_stats.send_dropped == 0
    stats = bus.stats
    assert (stats.frames_received, stats.receive_gaps, stats.send_dropped) == (count + 1, 0, 0)


def _abandon_bus_child(directory: str, channel: str) -> None:
    bus = UnixCanBus(channel, directory=directory)
    assert bus.fileno() >= 0  # keep the bus referenced until the process dies
    os._exit(0)  # die without shutdown or atexit: the socket file stays behind


def test_stale_socket_of_dead_process_is_removed(
    open_bus: BusFactory, unixcan_dir: Path, channel: str
) -> None:
    sender, receiver = open_bus(), open_bus()
    context = multiprocessing.get_context("spawn")
    child = context.Process(target=_abandon_bus_child, args=(str(unixcan_dir), channel))
    child.start()
    child.join(CHILD_START_TIMEOUT_S)
    assert child.exitcode == 0
    stale = list((unixcan_dir / channel).glob(f"{child.pid}-*{wire.SOCKET_SUFFIX}"))
    assert len(stale) == 1
    sender.send(frame(1))
    assert counter_of(receiver.recv(RECV_TIMEOUT_S)) == 1
    assert not stale[0].exists()
    stats = sender.stats
    assert (stats.stale_peers_removed, stats.peers_now, stats.send_dropped) == (1, 1, 0)
    sender.send(frame(2))
    assert counter_of(receiver.recv(RECV_TIMEOUT_S)) == 2


def test_shutdown_removes_its_socket_and_is_idempotent(
    open_bus: BusFactory, unixcan_dir: Path, channel: str
) -> None:
    keeper, bus = open_bus(), open_bus()
    assert len(socket_files(unixcan_dir / channel)) == 2
    bus.shutdown()
    assert len(socket_files(unixcan_dir / channel)) == 1
    bus.shutdown()
    assert bus.state is can.BusState.ERROR
    with pytest.raises(can.CanOperationError):
        bus.send(frame(0))
    keeper.send(frame(0))
    assert keeper.stats == UnixCanStats(1, 0, 0, 0, 0, 0, 0)
    with UnixCanBus(channel) as scoped:
        assert len(socket_files(unixcan_dir / channel)) == 2
        assert scoped.stats.peers_now == 1
    assert len(socket_files(unixcan_dir / channel)) == 1


def test_peers_coming_and_going_leave_no_sockets_open(open_bus: BusFactory) -> None:
    """A sender keeps one socket per peer (connected to it, for a cheaper send): peers that
    come and go, each sent to once, leave the sender's open files where they were, and the
    peer that stays still gets every frame."""
    sender, keeper = open_bus(), open_bus()
    sender.send(frame(0))
    assert counter_of(keeper.recv(RECV_TIMEOUT_S)) == 0
    open_before = len(os.listdir("/proc/self/fd"))
    for index in range(1, 31):
        visitor = open_bus()
        sender.send(frame(index))
        assert counter_of(visitor.recv(RECV_TIMEOUT_S)) == index
        visitor.shutdown()
        assert counter_of(keeper.recv(RECV_TIMEOUT_S)) == index
    sender.send(frame(31))
    assert counter_of(keeper.recv(RECV_TIMEOUT_S)) == 31
    assert sender.stats.peers_now == 1
    assert len(os.listdir("/proc/self/fd")) <= open_before


@pytest.mark.timeout(60)
def test_full_peer_queue_drops_without_blocking(open_bus: BusFactory) -> None:
    sender, sleeper = open_bus(), open_bus()
    sent = 0
    while sender.stats.send_dropped == 0:
        assert sent < 1_000_000, "the receiver queue never filled"
        sender.send(frame(sent))
        sent += 1
    for _ in range(10):
        sender.send(frame(sent))
        sent += 1
    dropped = sender.stats.send_dropped
    queued = []
    while (msg := sleeper.recv(0)) is not None:
        queued.append(counter_of(msg))
    assert queued == list(range(len(queued)))
    assert len(queued) + dropped == sent
    assert sleeper.stats.receive_gaps == 0  # not visible until a later frame arrives
    sender.send(frame(sent))
    assert counter_of(sleeper.recv(RECV_TIMEOUT_S)) == sent
    assert sleeper.stats.receive_gaps == dropped
    assert sender.stats.frames_sent == sent + 1


def test_filters(open_bus: BusFactory) -> None:
    sender = open_bus()
    receiver = open_bus(can_filters=[{"can_id": 0x180, "can_mask": 0x7F0, "extended": False}])
    for arbitration_id in (0x181, 0x201, 0x18F):
        sender.send(frame(arbitration_id, arbitration_id))
    assert counter_of(receiver.recv(RECV_TIMEOUT_S)) == 0x181
    assert counter_of(receiver.recv(RECV_TIMEOUT_S)) == 0x18F
    assert receiver.recv(0) is None
    receiver.set_filters([{"can_id": 0x1ABCDE, "can_mask": 0x1FFFFFFF, "extended": True}])
    sender.send(frame(1, 0x181))
    sender.send(can.Message(arbitration_id=0x1ABCDE, data=b"\x02"))
    received = receiver.recv(RECV_TIMEOUT_S)
    assert received is not None and received.arbitration_id == 0x1ABCDE
    assert receiver.recv(0) is None
    assert receiver.stats.frames_received == 5


def test_notifier_in_a_thread(open_bus: BusFactory) -> None:
    sender, receiver = open_bus(), open_bus()
    reader = can.BufferedReader()
    notifier = can.Notifier(receiver, [reader], timeout=0.05)
    try:
        sender.send(frame(3))
        assert counter_of(reader.get_message(RECV_TIMEOUT_S)) == 3
    finally:
        notifier.stop()


def test_notifier_in_asyncio_watches_the_file_descriptor(open_bus: BusFactory) -> None:
    sender, receiver = open_bus(), open_bus()

    async def scenario() -> list[int]:
        reader = can.AsyncBufferedReader()
        notifier = can.Notifier(receiver, [reader], loop=asyncio.get_running_loop())
        try:
            assert notifier._readers == [receiver.fileno()]
            for counter in range(3):
                sender.send(frame(counter))
            return [
                counter_of(await asyncio.wait_for(reader.get_message(), RECV_TIMEOUT_S))
                for _ in range(3)
            ]
        finally:
            notifier.stop()

    assert asyncio.run(scenario()) == [0, 1, 2]


def test_malformed_datagrams_are_counted_and_ignored(
    open_bus: BusFactory, unixcan_dir: Path, channel: str
) -> None:
    receiver = open_bus()
    good = wire.encode(frame(9), sender_id=1, sequence=0, timestamp_s=0.0)
    bad_version = good[:2] + b"\x09" + good[3:]
    junk = [b"", b"junk", b"XX" + good[2:], good[:-1], good + b"\x00", bad_version]
    (path,) = socket_files(unixcan_dir / channel)
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as raw:
        for datagram in [*junk, good]:
            raw.sendto(datagram, str(path))
    assert counter_of(receiver.recv(RECV_TIMEOUT_S)) == 9
    stats = receiver.stats
    assert (stats.malformed_received, stats.frames_received) == (len(junk), 1)


def _with_header(datagram: bytes, offset: int, fmt: str, value: float) -> bytes:
    out = bytearray(datagram)
    struct.pack_into(fmt, out, offset, value)
    return bytes(out)


def test_datagrams_with_impossible_fields_are_counted_as_malformed(
    open_bus: BusFactory, unixcan_dir: Path, channel: str
) -> None:
    """A timestamp that is NaN, infinite, absurd or negative, a dlc or id out of range, BRS
    without FD, a remote frame with data: refused at decode, counted, never delivered (each
    read as it is sent: more than ``net.unix.max_dgram_qlen`` unread would block the sender)."""
    receiver = open_bus()
    good = wire.encode(frame(9), sender_id=1, sequence=0, timestamp_s=1.0)
    timestamp_at, id_at, dlc_at, flags_at = 16, 24, 28, 3
    bad = [
        *(_with_header(good, timestamp_at, "<d", t) for t in (math.nan, math.inf, -math.inf,
                                                              1e300, -1e300, -1.0)),
        _with_header(good, dlc_at, "<B", 16),  # classic dlc above 15
        _with_header(good, id_at, "<I", 0x800),  # 12 bits, not marked extended
        _with_header(good, flags_at, "<B", wire.FLAG_BRS),  # bit rate switch without FD
        _with_header(good, flags_at, "<B", wire.FLAG_REMOTE),  # remote, with 6 data bytes
        _with_header(
            wire.encode(can.Message(arbitration_id=1, data=bytes(64), is_fd=True), 1, 0, 1.0),
            dlc_at, "<B", 65),  # FD dlc above 64
    ]
    (path,) = socket_files(unixcan_dir / channel)
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as raw:
        for datagram in bad:
            assert wire.decode(datagram, channel) is None
            raw.sendto(datagram, str(path))
            assert receiver.recv(0.0) is None
        raw.sendto(good, str(path))
    received = receiver.recv(RECV_TIMEOUT_S)
    assert counter_of(received) == 9
    assert received is not None and received.timestamp == 1.0
    assert receiver.recv(0.0) is None
    stats = receiver.stats
    assert (stats.malformed_received, stats.frames_received) == (len(bad), 1)


@pytest.mark.parametrize("name", ["bench/main", "", "..", "x" * 120])
def test_bad_channel_name_is_named_in_the_error(unixcan_dir: Path, name: str) -> None:
    with pytest.raises(UnixCanChannelError, match=re.escape(repr(name))) as info:
        can.Bus(interface="unixcan", channel=name)
    assert isinstance(info.value, can.CanInitializationError)
    assert not list(unixcan_dir.iterdir())


def test_missing_channel_is_refused(unixcan_dir: Path) -> None:
    with pytest.raises(UnixCanChannelError, match="channel"):
        UnixCanBus()


def test_detect_available_configs_lists_open_channels(open_bus: BusFactory, channel: str) -> None:
    open_bus()
    configs = can.detect_available_configs("unixcan")
    assert {"interface": "unixcan", "channel": channel} in configs


def test_default_directory_follows_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(ENV_DIRECTORY, "/srv/can")
    monkeypatch.setenv("XDG_RUNTIME_DIR", "/run/user/1000")
    assert default_directory() == Path("/srv/can")
    monkeypatch.delenv(ENV_DIRECTORY)
    assert default_directory() == Path("/run/user/1000/unixcan")
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    assert default_directory() == Path(f"/tmp/unixcan-{os.getuid()}")
