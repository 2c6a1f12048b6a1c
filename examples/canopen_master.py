# mypy: disable-error-code="no-untyped-call"
"""A generic CANopen master (python ``canopen``) driving an emulated drive as it ships.

Start the drives, then the master, on any python-can bus::

    broach emulate -i unixcan -c bench                  # terminal 1
    python examples/canopen_master.py -i unixcan -c bench  # terminal 2

:func:`main` is the whole recipe, on one drive (default node 1, the main drive, EDS
``dbc/eds/broach_sd14.eds``), with nothing prepared on the drive first:

1. NMT reset node, wait for the boot-up.
2. Map TPDO1 to statusword and position actual value, sent on every SYNC (the factory TPDO1
   is event-driven, statusword only); the factory RPDO1 (controlword) and RPDO2 (controlword,
   target position) are kept, applied on reception.
3. Cyclic synchronous position (0x6060 = 8) holding where it stands, NMT start, SYNC every
   10 ms (no 0x1006 is written: a drive as shipped has no SYNC watchdog).
4. ``node.state = "OPERATION ENABLED"``: the controlword over RPDO1.
5. ``rpdo.start``: RPDO2 sent every 10 ms while its target position ramps up ``move_mm``.
6. The controlword over SDO (0x6040 = 0x06, shutdown): READY TO SWITCH ON.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import can
import canopen

EDS_DIR = Path(__file__).resolve().parents[1] / "dbc" / "eds"
EDS_BY_NODE = {1: EDS_DIR / "broach_sd14.eds", 2: EDS_DIR / "broach_sd4.eds"}
"""The EDS of each emulated drive (BROACH-SD14 main drive, BROACH-SD4 lift drive)."""

SYNC_PERIOD_S = 0.01
CSP = 8
SHUTDOWN = 0x06
ENABLE_OPERATION = 0x0F
RAMP_PERIODS = 50
SETTLE_PERIODS = 30
TIMEOUT_S = 2.0
STATE_TIMEOUT_S = 2.0
"""How long a CiA 402 transition may take to show in the statusword; canopen's defaults
(0.2 s for a TPDO, 0.4 s per transition) are tight on a loaded host."""


@dataclass(frozen=True)
class Outcome:
    """What the master saw.

    Attributes:
        enabled_state: the CiA 402 state after ``node.state = "OPERATION ENABLED"``.
        increments_per_mm: position increments per mm of travel, from the drive's factor
            group (0x608F, 0x6091, 0x6092).
        start_inc: position actual value before the move (TPDO1), increments.
        target_inc: the last target position sent (RPDO2), increments.
        reached_inc: position actual value after the move (TPDO1), increments.
        final_state: the CiA 402 state after the controlword written over SDO.
    """

    enabled_state: str
    increments_per_mm: float
    start_inc: int
    target_inc: int
    reached_inc: int
    final_state: str


def _increments_per_mm(node: canopen.BaseNode402) -> float:
    """Increments per mm of load travel, read from the drive's factor group over SDO."""
    sdo = node.sdo
    increments_per_motor_rev = sdo[0x608F][1].raw / sdo[0x608F][2].raw
    motor_revs_per_shaft_rev = sdo[0x6091][1].raw / sdo[0x6091][2].raw
    feed_mm_per_shaft_rev = sdo[0x6092][1].raw / sdo[0x6092][2].raw / 1000
    return float(increments_per_motor_rev * motor_revs_per_shaft_rev / feed_mm_per_shaft_rev)


def _position_inc(node: canopen.BaseNode402) -> int:
    if node.tpdo[1].wait_for_reception(TIMEOUT_S) is None:
        raise TimeoutError(f"no TPDO1 from node {node.id} within {TIMEOUT_S} s")
    return int(node.tpdo[1]["Position actual value"].raw)


def main(bus: can.BusABC, node_id: int = 1, move_mm: float = 1.0) -> Outcome:
    """Enable drive ``node_id`` on ``bus``, move it ``move_mm`` in CSP, and disable it.

    The bus stays the caller's (it is not shut down).

    Raises:
        canopen.SdoAbortedError, canopen.SdoCommunicationError: an SDO transfer failed.
        canopen.nmt.NmtError: no boot-up.
        RuntimeError: a CiA 402 state was not reached (canopen's ``BaseNode402``).
        TimeoutError: a TPDO did not come.
    """
    network = canopen.Network(bus)
    network.connect()
    try:
        node = canopen.BaseNode402(node_id, str(EDS_BY_NODE[node_id]))
        node.TIMEOUT_CHECK_TPDO = node.TIMEOUT_SWITCH_STATE_SINGLE = STATE_TIMEOUT_S
        node.TIMEOUT_SWITCH_STATE_FINAL = 2 * STATE_TIMEOUT_S
        network.add_node(node)
        with node.nmt.state_update:
            node.nmt.state = "RESET"
            node.nmt.wait_for_bootup(TIMEOUT_S)

        node.tpdo.read()
        node.rpdo.read()
        tpdo1 = node.tpdo[1]
        tpdo1.clear()
        tpdo1.add_variable(0x6041)
        tpdo1.add_variable(0x6064)
        tpdo1.trans_type = 1
        tpdo1.enabled = True
        tpdo1.save()  # the CiA 301 procedure: COB-ID invalid, mapping, COB-ID valid
        node.setup_402_state_machine(read_pdos=False)
        increments_per_mm = _increments_per_mm(node)

        node.sdo[0x6060].raw = CSP
        node.sdo[0x607A].raw = node.sdo[0x6064].raw
        node.nmt.state = "OPERATIONAL"
        network.sync.start(SYNC_PERIOD_S)
        try:
            node.state = "OPERATION ENABLED"
            enabled_state = node.state

            start_inc = _position_inc(node)
            rpdo2 = node.rpdo[2]
            rpdo2["Controlword"].raw = ENABLE_OPERATION
            rpdo2["Target position"].raw = start_inc
            rpdo2.start(SYNC_PERIOD_S)
            step_inc = round(move_mm * increments_per_mm / RAMP_PERIODS)
            target_inc = start_inc
            for _ in range(RAMP_PERIODS):
                _position_inc(node)  # one setpoint per SYNC
                target_inc += step_inc
                rpdo2["Target position"].raw = target_inc
                rpdo2.update()
            for _ in range(SETTLE_PERIODS):
                reached_inc = _position_inc(node)
            rpdo2.stop()

            node.sdo[0x6040].raw = SHUTDOWN
            _position_inc(node)  # the next TPDO1 carries the new statusword
            final_state = node.state
        finally:
            network.sync.stop()
        return Outcome(enabled_state, increments_per_mm, start_inc, target_inc, reached_inc,
                       final_state)
    finally:
        if network.notifier is not None:
            network.notifier.stop()


def _cli() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-i", "--interface", default="unixcan")
    parser.add_argument("-c", "--channel", default="bench")
    parser.add_argument("--node", type=int, choices=sorted(EDS_BY_NODE), default=1)
    parser.add_argument("--move-mm", type=float, default=1.0)
    args = parser.parse_args()
    with can.Bus(interface=args.interface, channel=args.channel) as bus:
        outcome = main(bus, args.node, args.move_mm)
    mm = (outcome.reached_inc - outcome.start_inc) / outcome.increments_per_mm
    print(f"node {args.node}: {outcome.enabled_state}, moved {mm:.3f} mm "
          f"(asked {args.move_mm:g}), then {outcome.final_state}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_cli())
