"""The bench's shared resources belong to the user who runs it, and the host is left as found.

- `unixcan` channels: directories 0700 and sockets 0600 whatever the umask, a directory that
  another user owns or may write is refused, sharing with a group only on request;
- the real-time session lock: a 0600 file in a 0700 per-user directory, no symbolic links,
  and a session that has to wait is told who holds it;
- ``net.unix.max_dgram_qlen``: raised around opening a session's bus, put back by the last
  session, also after one was killed with SIGKILL (on a stand-in file, never the host's).
"""

from __future__ import annotations

import importlib
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import can
import pytest

import rig.host_state as host_state
from rig.host_state import (
    LOCK_FILE,
    QLEN_RECORD_FILE,
    MachineLock,
    RuntimeDirError,
    raise_unix_dgram_qlen,
    runtime_directory,
    session_queue_depth,
)
from tools.bus.options import BusOpenError
from tools.cli import main as broach
from transports import unixcan_wire as wire
from transports.unixcan import ENV_DIRECTORY, ENV_SHARED_GROUP, UnixCanBus, UnixCanDirectoryError

RECV_TIMEOUT_S = 5.0
HOST_DEFAULT_QLEN = 10
REPO = Path(__file__).resolve().parents[1]


def mode_of(path: Path) -> int:
    """Permission bits of ``path`` itself (a link is not followed)."""
    return stat.S_IMODE(os.lstat(path).st_mode)


@pytest.fixture
def short_dir() -> Iterator[Path]:
    """A fresh 0700 directory with a path short enough for socket names under it."""
    directory = Path(tempfile.mkdtemp(prefix="sec-", dir="/tmp"))
    yield directory
    shutil.rmtree(directory)


@pytest.fixture
def umask_zero() -> Iterator[None]:
    """The most permissive umask, so that no mode comes out right by accident."""
    previous = os.umask(0)
    yield
    os.umask(previous)


@pytest.fixture(autouse=True)
def no_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """Neither the caller's bus directory, sharing setting nor runtime directory applies."""
    for name in (ENV_DIRECTORY, ENV_SHARED_GROUP, "XDG_RUNTIME_DIR"):
        monkeypatch.delenv(name, raising=False)


def channel_name() -> str:
    return f"s{uuid.uuid4().hex[:8]}"


# ------------------------------------------------------------------------- 2. unixcan


@pytest.mark.parametrize("umask", [0o000, 0o022, 0o277])
def test_channel_directories_are_0700_whatever_the_umask_and_the_bus_works(
    short_dir: Path, monkeypatch: pytest.MonkeyPatch, umask: int
) -> None:
    base = short_dir / "new" / "bus"  # neither exists yet
    monkeypatch.setenv(ENV_DIRECTORY, str(base))
    channel = channel_name()
    previous = os.umask(umask)
    try:
        with UnixCanBus(channel) as first, UnixCanBus(channel) as second:
            first.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
            received = second.recv(RECV_TIMEOUT_S)
    finally:
        os.umask(previous)
    assert received is not None and received.arbitration_id == 0x123  # still a working bus
    for directory in (short_dir / "new", base, base / channel):
        info = os.stat(directory)
        assert (stat.S_IMODE(info.st_mode), info.st_uid) == (0o700, os.geteuid()), directory
    generation = os.stat(base / channel / wire.GENERATION_FILE)
    assert (stat.S_IMODE(generation.st_mode), generation.st_uid) == (0o600, os.geteuid())


def test_open_sockets_are_0600(short_dir: Path, umask_zero: None) -> None:
    channel = channel_name()
    with UnixCanBus(channel, directory=short_dir), UnixCanBus(channel, directory=short_dir):
        sockets = sorted((short_dir / channel).glob(f"*{wire.SOCKET_SUFFIX}"))
        infos = [os.stat(path) for path in sockets]
    assert len(infos) == 2
    for info in infos:
        assert stat.S_ISSOCK(info.st_mode)
        assert (stat.S_IMODE(info.st_mode), info.st_uid) == (0o600, os.geteuid())


@pytest.mark.parametrize(("mode", "words"), [
    (0o777, "writable by everyone (mode 0777)"),
    (0o1777, "writable by everyone (mode 1777)"),
    (0o770, "writable by its group (mode 0770)"),
])
def test_a_directory_others_may_write_is_refused(
    short_dir: Path, monkeypatch: pytest.MonkeyPatch, mode: int, words: str
) -> None:
    os.chmod(short_dir, mode)
    monkeypatch.setenv(ENV_DIRECTORY, str(short_dir))
    with pytest.raises(UnixCanDirectoryError) as refused:
        can.Bus(interface="unixcan", channel="bench")
    text = str(refused.value)
    assert str(short_dir) in text and ENV_DIRECTORY in text and words in text
    assert os.listdir(short_dir) == []  # no channel made in it


def test_a_group_writable_directory_names_the_opt_in(short_dir: Path) -> None:
    os.chmod(short_dir, 0o770)
    with pytest.raises(UnixCanDirectoryError, match=f"{ENV_SHARED_GROUP}=1"):
        UnixCanBus("bench", directory=short_dir)


def test_a_directory_of_another_user_is_refused(
    short_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    owner = os.stat(short_dir).st_uid
    monkeypatch.setattr(os, "geteuid", lambda: owner + 1000)  # as seen by another user
    with pytest.raises(UnixCanDirectoryError) as refused:
        UnixCanBus("bench", directory=short_dir)
    assert f"is owned by uid {owner}, not by you (uid {owner + 1000})" in str(refused.value)
    assert "the directory argument" in str(refused.value)
    assert os.listdir(short_dir) == []


def test_a_channel_directory_of_another_user_is_refused(
    short_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (short_dir / "bench").mkdir(mode=0o700)
    real_lstat = os.lstat

    def lstat(path: Any, *args: Any, **kwargs: Any) -> os.stat_result:
        info = real_lstat(path, *args, **kwargs)
        if Path(path) == short_dir / "bench":
            fields = list(info)
            fields[stat.ST_UID] = info.st_uid + 1000
            return os.stat_result(fields)
        return info

    monkeypatch.setattr(os, "lstat", lstat)
    with pytest.raises(UnixCanDirectoryError, match=r"channel directory .*bench is owned by uid"):
        UnixCanBus("bench", directory=short_dir)


def test_a_default_directory_that_is_a_link_is_refused(
    short_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (short_dir / "elsewhere").mkdir(mode=0o700)
    (short_dir / "unixcan").symlink_to(short_dir / "elsewhere")
    monkeypatch.setattr(wire, "_tmp_directory", lambda: short_dir / "unixcan")
    with pytest.raises(UnixCanDirectoryError, match=r"default directory\) is a symbolic link"):
        UnixCanBus("bench")
    assert os.listdir(short_dir / "elsewhere") == []


def test_a_channel_directory_or_counter_that_is_a_link_is_refused(short_dir: Path) -> None:
    (short_dir / "elsewhere").mkdir(mode=0o700)
    (short_dir / "linked").symlink_to(short_dir / "elsewhere")
    with pytest.raises(UnixCanDirectoryError, match="linked is a symbolic link"):
        UnixCanBus("linked", directory=short_dir)
    (short_dir / "bench").mkdir(mode=0o700)
    (short_dir / "bench" / wire.GENERATION_FILE).symlink_to(short_dir / "elsewhere" / "x")
    with pytest.raises(UnixCanDirectoryError, match=r"\.generation is a symbolic link"):
        UnixCanBus("bench", directory=short_dir)
    assert os.listdir(short_dir / "elsewhere") == []


def test_an_own_channel_directory_readable_by_others_is_made_private(short_dir: Path) -> None:
    (short_dir / "bench").mkdir()
    os.chmod(short_dir / "bench", 0o755)  # as an older version left it
    with UnixCanBus("bench", directory=short_dir):
        assert mode_of(short_dir / "bench") == 0o700


@pytest.mark.parametrize("how", ["argument", "environment"])
def test_sharing_with_the_group_is_an_explicit_choice(
    short_dir: Path, monkeypatch: pytest.MonkeyPatch, umask_zero: None, how: str
) -> None:
    os.chmod(short_dir, 0o2770)
    kwargs: dict[str, Any] = {}
    if how == "argument":
        kwargs["shared_group"] = True
    else:
        monkeypatch.setenv(ENV_SHARED_GROUP, "1")
    group = os.stat(short_dir).st_gid
    with UnixCanBus("bench", directory=short_dir, **kwargs):
        entries = [short_dir / "bench", *sorted((short_dir / "bench").iterdir())]
        infos = {path.name: os.lstat(path) for path in entries}
    assert len(infos) == 3  # the channel directory, .generation and the socket
    for name, info in infos.items():
        expected = 0o770 if stat.S_ISDIR(info.st_mode) else 0o660
        assert (stat.S_IMODE(info.st_mode) & 0o777, info.st_gid) == (expected, group), name


def test_sharing_never_accepts_a_world_writable_directory(short_dir: Path) -> None:
    os.chmod(short_dir, 0o777)
    with pytest.raises(UnixCanDirectoryError, match="writable by everyone"):
        UnixCanBus("bench", directory=short_dir, shared_group=True)


def test_a_sharing_setting_that_is_not_yes_or_no_is_named(
    short_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(ENV_SHARED_GROUP, "maybe")
    with pytest.raises(UnixCanDirectoryError, match=f"{ENV_SHARED_GROUP}='maybe'"):
        UnixCanBus("bench", directory=short_dir)


# ------------------------------------------------------------------ 3. the session lock


def test_the_lock_is_a_private_file_in_a_private_runtime_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, umask_zero: None
) -> None:
    os.chmod(tmp_path, 0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    lock = MachineLock()
    lock.acquire(timeout_s=0.0)
    try:
        assert lock.path == tmp_path / host_state.RUNTIME_SUBDIR / LOCK_FILE
        directory, lock_file = os.stat(lock.path.parent), os.stat(lock.path)
        assert (stat.S_IMODE(directory.st_mode), directory.st_uid) == (0o700, os.geteuid())
        assert (stat.S_IMODE(lock_file.st_mode), lock_file.st_uid) == (0o600, os.geteuid())
    finally:
        lock.release()


@pytest.mark.parametrize("mode", [0o777, 0o755])
def test_a_runtime_directory_others_may_enter_is_not_used(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, mode: int
) -> None:
    xdg = tmp_path / "xdg"
    xdg.mkdir()
    os.chmod(xdg, mode)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(xdg))
    monkeypatch.setattr(host_state, "FALLBACK_RUNTIME_PARENT", tmp_path)
    directory = runtime_directory()
    assert directory == tmp_path / f"broach-{os.geteuid()}"
    assert mode_of(directory) == 0o700


@pytest.mark.parametrize("kind", ["world-writable", "foreign", "link"])
def test_an_unsafe_fallback_runtime_directory_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, kind: str
) -> None:
    monkeypatch.setattr(host_state, "FALLBACK_RUNTIME_PARENT", tmp_path)
    if kind == "foreign":  # planted by the real user, seen by a user with another uid
        fake_uid = os.geteuid() + 1000
        monkeypatch.setattr(os, "geteuid", lambda: fake_uid)
    planted = tmp_path / f"broach-{os.geteuid()}"
    if kind == "link":
        (tmp_path / "theirs").mkdir(mode=0o700)
        planted.symlink_to(tmp_path / "theirs")
        expected = "is a symbolic link"
    else:
        planted.mkdir()
        os.chmod(planted, 0o777 if kind == "world-writable" else 0o700)
        expected = "has mode 0777" if kind == "world-writable" else "is owned by uid"
    with pytest.raises(RuntimeDirError, match=expected) as refused:
        MachineLock().acquire(timeout_s=0.0)
    assert str(planted) in str(refused.value)


def test_a_link_at_the_lock_path_is_refused(tmp_path: Path) -> None:
    target = tmp_path / "victim"
    target.write_text("keep\n")
    (tmp_path / LOCK_FILE).symlink_to(target)
    with pytest.raises(RuntimeDirError, match="symbolic link"):
        MachineLock(tmp_path / LOCK_FILE).acquire(timeout_s=0.0)
    assert target.read_text() == "keep\n"


def test_a_waiting_session_is_told_who_holds_the_lock(tmp_path: Path) -> None:
    path = tmp_path / LOCK_FILE
    holder, waiter = MachineLock(path), MachineLock(path)  # two open files: two sessions
    holder.acquire(timeout_s=0.0)
    messages: list[str] = []
    try:
        with pytest.raises(TimeoutError) as refused:
            waiter.acquire(timeout_s=0.0, on_wait=messages.append)
    finally:
        holder.release()
    command = Path("/proc/self/cmdline").read_bytes().split(b"\0")[0].decode()
    for text in (str(refused.value), *messages):
        assert f"pid {os.getpid()} (" in text and command in text
    assert len(messages) == 1 and "waiting up to 0 s" in messages[0]
    assert waiter.acquire(timeout_s=0.0) < 1.0  # free once the holder let go
    waiter.release()


def test_a_killed_holder_frees_the_lock_and_is_named_while_it_runs(tmp_path: Path) -> None:
    path = tmp_path / LOCK_FILE
    child = subprocess.Popen(
        [sys.executable, "-c", "import sys; from pathlib import Path; "
         "from rig.host_state import MachineLock; "
         f"MachineLock(Path({str(path)!r})).acquire(0.0); print('held', flush=True); "
         "sys.stdin.read()", "holder-marker"],
        cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline() == "held\n"
        with pytest.raises(TimeoutError, match=rf"pid {child.pid} \(.*holder-marker"):
            MachineLock(path).acquire(timeout_s=0.0)
    finally:
        child.kill()
        child.wait()
    lock = MachineLock(path)
    lock.acquire(timeout_s=0.0)
    lock.release()


# ------------------------------------------------------------ 4. net.unix.max_dgram_qlen


@pytest.fixture
def sysctl(tmp_path: Path) -> Path:
    """A stand-in for /proc/sys/net/unix/max_dgram_qlen at the host's usual default."""
    path = tmp_path / "max_dgram_qlen"
    path.write_text(f"{HOST_DEFAULT_QLEN}\n")
    return path


@pytest.fixture
def state_dir(tmp_path: Path) -> Path:
    directory = tmp_path / "state"
    directory.mkdir(mode=0o700)
    return directory


def qlen(path: Path) -> int:
    return int(path.read_text())


def test_a_session_raises_the_queue_depth_and_puts_it_back(sysctl: Path, state_dir: Path) -> None:
    change = raise_unix_dgram_qlen(256, sysctl, state_dir)
    assert (change.before, change.after, qlen(sysctl)) == (HOST_DEFAULT_QLEN, 256, 256)
    assert mode_of(state_dir / QLEN_RECORD_FILE) == 0o600
    change.restore()
    change.restore()
    assert qlen(sysctl) == HOST_DEFAULT_QLEN
    assert not (state_dir / QLEN_RECORD_FILE).exists()


def test_the_last_session_to_end_puts_it_back(sysctl: Path, state_dir: Path) -> None:
    first = raise_unix_dgram_qlen(256, sysctl, state_dir)
    second = raise_unix_dgram_qlen(256, sysctl, state_dir)
    first.restore()
    assert qlen(sysctl) == 256  # the second session may still open sockets
    second.restore()
    assert qlen(sysctl) == HOST_DEFAULT_QLEN


def test_a_value_changed_by_someone_else_is_left_alone(sysctl: Path, state_dir: Path) -> None:
    change = raise_unix_dgram_qlen(256, sysctl, state_dir)
    sysctl.write_text("512\n")
    change.restore()
    assert qlen(sysctl) == 512


def _killed_session(sysctl: Path, state_dir: Path) -> None:
    """A session that raised the value and was then killed with SIGKILL."""
    child = subprocess.Popen(
        [sys.executable, "-c", "import sys; from pathlib import Path; "
         "from rig.host_state import raise_unix_dgram_qlen; "
         f"c = raise_unix_dgram_qlen(256, Path({str(sysctl)!r}), Path({str(state_dir)!r})); "
         "print(c.after, flush=True); sys.stdin.read()"],
        cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline() == "256\n"
    finally:
        child.send_signal(signal.SIGKILL)
        assert child.wait() == -signal.SIGKILL
    assert qlen(sysctl) == 256  # nothing ran at its end


def test_the_next_session_puts_back_what_a_killed_one_left(sysctl: Path, state_dir: Path) -> None:
    _killed_session(sysctl, state_dir)
    next_session = raise_unix_dgram_qlen(8, sysctl, state_dir)  # needs no raise itself
    assert qlen(sysctl) == HOST_DEFAULT_QLEN
    next_session.restore()
    assert qlen(sysctl) == HOST_DEFAULT_QLEN


def test_a_session_after_a_killed_one_restores_the_true_original(
    sysctl: Path, state_dir: Path
) -> None:
    _killed_session(sysctl, state_dir)
    change = raise_unix_dgram_qlen(256, sysctl, state_dir)
    assert qlen(sysctl) == 256
    change.restore()
    assert qlen(sysctl) == HOST_DEFAULT_QLEN


class _ReadOnlySysctl(type(Path())):  # type: ignore[misc]
    """A sysctl file on a read-only /proc/sys."""

    def write_text(self, *args: Any, **kwargs: Any) -> int:
        raise OSError(30, "Read-only file system")


def test_a_read_only_sysctl_is_named_once_and_the_session_carries_on(
    sysctl: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(host_state, "QLEN_PATH", _ReadOnlySysctl(sysctl))
    monkeypatch.setattr(host_state, "FALLBACK_RUNTIME_PARENT", tmp_path)
    monkeypatch.setattr(host_state, "_qlen_noted", False)
    for _ in range(2):
        with session_queue_depth("unixcan", "broach emulate") as change:
            assert change is not None and change.after == HOST_DEFAULT_QLEN
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1
    assert err[0].startswith("broach emulate: note: net.unix.max_dgram_qlen stays 10")
    assert "Read-only file system" in err[0]
    assert qlen(sysctl) == HOST_DEFAULT_QLEN
    assert not list((tmp_path / f"broach-{os.geteuid()}").glob(QLEN_RECORD_FILE))


def test_other_interfaces_leave_the_queue_depth_alone(
    sysctl: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(host_state, "QLEN_PATH", sysctl)
    with session_queue_depth("socketcan", "broach emulate") as change:
        assert change is None and qlen(sysctl) == HOST_DEFAULT_QLEN


def _write_candump(path: Path) -> Path:
    path.write_text("(1700000000.000000) unixcan0 080#\n")
    return path


@pytest.mark.parametrize("command", ["emulate", "control", "dashboard", "replay", "bench"])
def test_every_session_kind_opens_its_bus_with_the_same_queue_depth(
    command: str, sysctl: Path, short_dir: Path, tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(host_state, "QLEN_PATH", sysctl)
    monkeypatch.setattr(host_state, "FALLBACK_RUNTIME_PARENT", tmp_path)
    monkeypatch.setenv(ENV_DIRECTORY, str(short_dir))
    seen: list[int] = []

    def open_bus(*args: Any, **kwargs: Any) -> can.BusABC:
        seen.append(qlen(sysctl))  # what a socket created now would get
        raise BusOpenError("stand-in bus: not opened")

    module = {"emulate": "tools.session.emulate_cmd", "control": "tools.control_cmd",
              "dashboard": "tools.dashboard.command", "replay": "tools.bus.replay",
              "bench": "rig.session"}[command]
    target = importlib.import_module(module)
    # imported before the patch: a module first imported under it (``broach`` imports its
    # commands as they run) would keep the stand-in as its own ``open_bus`` for good
    importlib.import_module("tools.bench_cmd")
    if command == "bench":  # its check that the bus opens keeps no socket: not counted
        monkeypatch.setattr("tools.bench_cmd.open_bus",
                            lambda args: SimpleNamespace(shutdown=lambda: None))
        monkeypatch.setattr(target.can, "Bus", open_bus)
    else:  # every command opens its bus through tools.bus.options.open_session_bus
        monkeypatch.setattr("tools.bus.options.open_bus", open_bus)
    argv = {
        "emulate": ["emulate", "-i", "unixcan", "-c", "q", "--no-rt",
                    "--parameter-dir", str(tmp_path / "parameters")],
        "control": ["control", "-i", "unixcan", "-c", "q", "--no-rt"],
        "dashboard": ["dashboard", "-i", "unixcan", "-c", "q"],
        "replay": ["replay", str(_write_candump(tmp_path / "in.log")), "-i", "unixcan",
                   "-c", "q"],
        "bench": ["bench", "--realtime", "--interface", "unixcan", "--channel", "q",
                  "--out", str(tmp_path / "run")],
    }[command]
    code = broach(argv)
    assert code != 0  # the stand-in bus refused to open
    assert seen == [host_state.SESSION_QLEN]
    assert qlen(sysctl) == HOST_DEFAULT_QLEN
