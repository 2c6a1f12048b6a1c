# mypy: disable-error-code="no-untyped-call"
"""A generic CANopen master (python canopen: RemoteNode + BaseNode402) against ``broach emulate``
started as its own process on the cross-process ``unixcan`` bus: the drives in factory state
need nothing the master would not write to any CiA 402 drive.

No SYNC period (0x1006) is written: a drive as shipped has no SYNC watchdog. The master reads
the factory PDOs (TPDO1 statusword, event-driven; RPDO1 controlword), enables the drive through
the CiA 402 states, stores a parameter (0x1010), reads 0x1008 by SDO block upload, and finds the
stored parameter again after the emulator process restarts.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import canopen
import pytest

from dbc.eds import eds_path

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(300)]

MAIN_NODE, MAIN_PRODUCT = 1, 0x0014_0001
READY_TIMEOUT_S = 60.0


@contextmanager
def emulate(channel: str, out: Path) -> Iterator[None]:
    """``broach emulate`` on ``channel``, its stored parameters in ``out/parameters``."""
    ready = out / f"ready-{uuid.uuid4().hex[:6]}"
    process = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "emulate", "--interface", "unixcan", "--channel",
         channel, "--no-rt", "--parameter-dir", str(out / "parameters"), "--ready-file",
         str(ready)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        waiter = threading.Event()
        for _ in range(round(READY_TIMEOUT_S / 0.05)):
            if ready.exists() or process.poll() is not None:
                break
            waiter.wait(0.05)
        assert ready.exists(), process.communicate(timeout=10)[0].decode(errors="replace")
        yield
    finally:
        process.terminate()
        process.communicate(timeout=30)


@contextmanager
def master(channel: str) -> Iterator[canopen.BaseNode402]:
    network = canopen.Network()
    network.connect(interface="unixcan", channel=channel)
    node = canopen.BaseNode402(MAIN_NODE, str(eds_path(MAIN_PRODUCT)))
    network.add_node(node)
    try:
        yield node
    finally:
        network.disconnect()


def test_python_canopen_enables_broach_emulate_stores_and_block_uploads(
        tmp_path: Path, unixcan_dir: Path) -> None:
    channel = f"t{uuid.uuid4().hex[:10]}"
    with emulate(channel, tmp_path), master(channel) as node:
        with node.nmt.state_update:  # reset node; the boot-up says pre-operational
            node.nmt.state = "RESET"
            node.nmt.wait_for_bootup(5.0)
        assert node.sdo[0x1018][2].raw == MAIN_PRODUCT  # the identity of its EDS
        node.setup_402_state_machine()  # reads the factory PDOs over SDO
        assert [var.index for var in node.tpdo[1]] == [0x6041]
        assert [var.index for var in node.rpdo[1]] == [0x6040]
        node.sdo[0x6060].raw = 8  # CSP, holding where it stands
        node.sdo[0x607A].raw = node.sdo[0x6064].raw
        node.nmt.state = "OPERATIONAL"
        node.state = "OPERATION ENABLED"
        assert node.state == "OPERATION ENABLED"
        assert node.sdo[0x1006].raw == 0  # nobody wrote it: no SYNC watchdog faulted it
        for _ in range(20):  # over SDO: the event-driven TPDO1 comes only when it changes
            assert node.sdo[0x6041].raw & 0x6F == 0x27  # still enabled, no fault
        node.sdo[0x6072].raw = 2500
        node.store()
        stored = json.loads((tmp_path / "parameters" / f"node-{MAIN_NODE}.json").read_text())
        assert "2500" in json.dumps(stored)
        with node.sdo.open(0x1008, 0, "rb", block_transfer=True) as device_name:
            assert device_name.read() == b"BROACH-SD14 servo drive"
        node.state = "SWITCH ON DISABLED"
    with emulate(channel, tmp_path), master(channel) as node:
        assert node.sdo[0x6072].raw == 2500  # stored values survive a process restart
