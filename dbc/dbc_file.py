"""The DBC of a machine, written from its description.

Every frame of the bus: NMT and SYNC; per axis its EMCY, its cyclic PDOs exactly as the
description maps them (one signal per object, with CANopenIndex / CANopenSubIndex and
CANopenTransmissionType attributes, GenMsgCycleTime from the SYNC period and transmission
type), its SDO channel and heartbeat; and the controller's own frames (heartbeat,
CTRL_STATUS, CTRL_ASMPID, CTRL_TIMING, CTRL_COMMAND). The checked-in ``dbc/broach.dbc`` is
``render_dbc`` of ``dbc/machine.toml`` (a test keeps them equal); ``python -m dbc`` writes it
again after the description changed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Final

from dbc.cia301 import SYNC_COB_ID, FunctionCode, NmtCommand, NmtState, PdoObject, cob_id
from dbc.machine import RESERVED_STEP_CODES, AxisSpec, MachineDescription, PdoSpec
from dbc.objects import CanObject

__all__ = ["CONTROLLER_FRAMES", "DBC_PATH", "frame_name", "render_dbc"]

DBC_PATH: Final = Path(__file__).with_name("broach.dbc")
"""The checked-in DBC: the paper machine's."""
CONTROLLER: Final = "CONTROLLER"

CONTROLLER_COMMANDS: Final = ((0, "none"), (1, "pause"), (2, "resume"), (3, "finish"),
                              (4, "estop"))
"""CTRL_COMMAND Command values."""


@dataclass(frozen=True)
class _Signal:
    name: str
    start: int
    bits: int
    signed: bool
    scale: str
    minimum: str
    maximum: str
    unit: str
    comment: str


@dataclass(frozen=True)
class _ControllerFrame:
    name: str
    function: FunctionCode
    period_ms: int
    comment: str
    signals: tuple[_Signal, ...]
    receivers: str = "drives"  # who receives it (drives, or the controller)


def _sig(name: str, start: int, bits: int, signed: bool, unit: str, comment: str,
         scale: str = "1", minimum: str | None = None, maximum: str | None = None) -> _Signal:
    if minimum is None or maximum is None:
        low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
        minimum, maximum = str(low), str(high)
    return _Signal(name, start, bits, signed, scale, minimum, maximum, unit, comment)


CONTROLLER_FRAMES: Final = (
    _ControllerFrame("CTRL_STATUS", FunctionCode.TPDO1, 10,
                     "Controller status (controller TPDO1), every 10 ms.", (
        _sig("CycleStep", 0, 8, False, "step",
             "Machine-cycle sequencer step (see value table). No SI scaling."),
        _sig("CycleCount", 8, 16, False, "cycles",
             "Completed machine cycles since power-up, wraps at 65535. No SI scaling."),
        _sig("TrackingError", 24, 16, True, "mm", "Cutting-axis position tracking error x_d - "
             "x, 0.0001 mm per bit = 1e-7 m per bit.", "0.0001", "-3.2768", "3.2767"),
        _sig("CuttingForceEstimate", 40, 16, True, "kN",
             "Estimated broaching force, 0.01 kN per bit = 10 N per bit.", "0.01", "-327.68",
             "327.67"),
        _sig("MachineFlags", 56, 8, False, "bitfield", "Controller status flags: bit0 homed, "
             "bit1 clamped, bit2 drives enabled, bit3 warning, bit4 fault. No SI scaling."),
    )),
    _ControllerFrame("CTRL_ASMPID", FunctionCode.TPDO2, 20,
                     "ASMPID adaptation state of the cutting axis (controller TPDO2), every "
                     "20 ms.", (
        _sig("SlidingSurface", 0, 16, True, "mm/s", "ASMPID sliding surface s = de/dt + "
             "lambda*e, 0.01 mm/s per bit = 1e-5 m/s per bit.", "0.01", "-327.68", "327.67"),
        _sig("GainKP", 16, 16, False, "permille/mm", "Adapted proportional gain KP, 0.01 "
             "permille/mm per bit = 10 permille/m per bit.", "0.01", "0", "655.35"),
        _sig("GainKI", 32, 16, False, "permille/(mm*s)", "Adapted integral gain KI, 0.1 "
             "permille/(mm*s) per bit = 100 permille/(m*s) per bit.", "0.1", "0", "6553.5"),
        _sig("GainKD", 48, 16, False, "permille*s/mm", "Adapted derivative gain KD, 0.0001 "
             "permille*s/mm per bit = 0.1 permille*s/m per bit.", "0.0001", "0", "6.5535"),
    )),
    _ControllerFrame("CTRL_TIMING", FunctionCode.TPDO3, 100,
                     "Controller timing statistics (controller TPDO3), every 100 ms.", (
        _sig("SyncJitterP99", 0, 16, False, "us", "99th percentile of the SYNC period "
             "deviation over the last window, 1 us per bit = 1e-6 s per bit."),
        _sig("SyncJitterMax", 16, 16, False, "us", "Maximum SYNC period deviation over the "
             "last window, 1 us per bit = 1e-6 s per bit."),
        _sig("Overruns", 32, 16, False, "count", "Control cycles that missed their deadline "
             "since start, wraps at 65535. No SI scaling."),
        _sig("MissedTpdo", 48, 16, False, "count", "SYNC cycles with a missing drive TPDO "
             "since start, wraps at 65535. No SI scaling."),
    )),
    _ControllerFrame("CTRL_COMMAND", FunctionCode.RPDO1, 0,
                     "Commands to the controller (controller RPDO1), from an HMI, a PLC or a "
                     "test: acted on when Sequence changes. Event frame.", (
        _sig("Command", 0, 8, False, "cmd", "What the controller is to do (see value "
             "table). No SI scaling."),
        _sig("Sequence", 8, 8, False, "count", "Incremented with every new command; a frame "
             "with the last sequence again is a repeat and ignored. No SI scaling."),
    ), receivers="controller"),
)
"""The controller's own frames: COB-ID ``function + controller node-ID``."""


def frame_name(kind: str, node_id: int) -> str:
    """``TPDO1_N1``: the DBC name of a per-node frame."""
    return f"{kind}_N{node_id}"


def _node(axis: AxisSpec) -> str:
    return f"{axis.name.upper()}_DRIVE"


def _quote(text: str) -> str:
    return text.replace('"', "'")


def _every(pdo: PdoSpec) -> str:
    kind = pdo.transmission_type
    if kind == 0:
        return "synchronous acyclic (on SYNC when changed)"
    if kind == 1:
        return "synchronous, every SYNC"
    if pdo.synchronous:
        return f"synchronous, every {kind}th SYNC"
    return "event-driven"


def _object_comment(obj: CanObject, axis: AxisSpec) -> str:
    text = f"{obj.key} {obj.comment}"
    scale = axis.scaling
    if obj.quantity == "position":
        return f"{text}, {axis.name} axis: {scale.metres_per_increment:g} m of travel per inc."
    if obj.quantity == "velocity":
        return f"{text}, {axis.name} axis: {scale.metres_per_increment:g} m/s per inc/s."
    if obj.quantity == "torque":
        return (f"{text}; {axis.name} axis: rated {scale.rated_torque_nm:g} N*m, 1 permille = "
                f"{scale.rated_torque_nm / 1000:g} N*m.")
    return f"{text}. No SI scaling."


class _Writer:
    """Collects the DBC's sections."""

    def __init__(self, machine: MachineDescription) -> None:
        self.machine = machine
        self.frames: list[str] = []
        self.comments: list[str] = []
        self.attributes: list[str] = []
        self.values: list[str] = []
        self.period_ms = machine.bus.sync_period_us / 1000

    def frame(self, frame_id: int, name: str, length: int, sender: str, comment: str,
              signals: list[tuple[_Signal, str]], cycle_ms: float | None,
              transmission: int | None = None) -> None:
        self.frames.append(f"BO_ {frame_id} {name}: {length} {sender}")
        for signal, receiver in signals:
            sign = "-" if signal.signed else "+"
            self.frames.append(
                f" SG_ {signal.name} : {signal.start}|{signal.bits}@1{sign} ({signal.scale},0) "
                f"[{signal.minimum}|{signal.maximum}] \"{signal.unit}\" {receiver}")
        self.frames.append("")
        self.comments.append(f'CM_ BO_ {frame_id} "{_quote(comment)}";')
        for signal, _ in signals:
            self.comments.append(f'CM_ SG_ {frame_id} {signal.name} "{_quote(signal.comment)}";')
        if cycle_ms is not None:
            self.attributes.append(f'BA_ "GenMsgCycleTime" BO_ {frame_id} {round(cycle_ms)};')
        if transmission is not None:
            self.attributes.append(
                f'BA_ "CANopenTransmissionType" BO_ {frame_id} {transmission};')

    def pdo(self, axis: AxisSpec, pdo: PdoSpec, transmit: bool) -> None:
        kind = f"{'T' if transmit else 'R'}PDO{pdo.number}"
        frame_id = pdo.frame_cob_id(transmit, axis.node_id)
        comm = (PdoObject.TPDO_COMMUNICATION if transmit else PdoObject.RPDO_COMMUNICATION)
        mapping = PdoObject.TPDO_MAPPING if transmit else PdoObject.RPDO_MAPPING
        receiver = CONTROLLER if transmit else _node(axis)
        sender = _node(axis) if transmit else CONTROLLER
        signals, start = [], 0
        for obj in pdo.mapped:
            signals.append((_sig(obj.signal, start, obj.bits, obj.signed, obj.unit,
                                 _object_comment(obj, axis)), receiver))
            start += obj.bits
        applied = "" if transmit else (", applied on the next SYNC" if pdo.synchronous
                                       else ", applied on reception")
        comment = (f"{kind} of node {axis.node_id} ({axis.name} axis): "
                   f"0x{comm.of(pdo.number):04X}/0x{mapping.of(pdo.number):04X}, "
                   f"{_every(pdo)}{applied}.")
        cycle = pdo.transmission_type * self.period_ms if pdo.synchronous else 0
        self.frame(frame_id, frame_name(kind, axis.node_id), pdo.length, sender, comment,
                   signals, cycle, pdo.transmission_type)
        for obj in pdo.mapped:
            self.attributes.append(f'BA_ "CANopenIndex" SG_ {frame_id} {obj.signal} {obj.index};')
            self.attributes.append(
                f'BA_ "CANopenSubIndex" SG_ {frame_id} {obj.signal} {obj.subindex};')
            if obj.choices:
                self.choices(frame_id, obj.signal, obj.choices)

    def choices(self, frame_id: int, signal: str, pairs: tuple[tuple[int, str], ...]) -> None:
        body = " ".join(f'{value} "{name}"' for value, name in pairs)
        self.values.append(f"VAL_ {frame_id} {signal} {body} ;")


def _sdo_signals(receiver: str, server: bool) -> list[tuple[_Signal, str]]:
    who = "server command specifier" if server else "client command specifier"
    return [
        (_sig("SdoCommand", 0, 8, False, "cmd", f"SDO command specifier byte ({who}, CiA 301). "
              "No SI scaling."), receiver),
        (_sig("SdoIndex", 8, 16, False, "index", "Object index addressed by the transfer. No SI "
              "scaling."), receiver),
        (_sig("SdoSubIndex", 24, 8, False, "subindex", "Object sub-index addressed by the "
              "transfer. No SI scaling."), receiver),
        (_sig("SdoData", 32, 32, False, "raw", "Expedited data or size / abort code, "
              "little-endian; scaling is that of the addressed object."), receiver),
    ]


_NMT_STATES: Final = tuple((int(state), state.label.replace("-", "_")) for state in
                           (NmtState.INITIALISING, NmtState.STOPPED, NmtState.OPERATIONAL,
                            NmtState.PRE_OPERATIONAL))


def _nmt_state_signal(receiver: str, whose: str) -> list[tuple[_Signal, str]]:
    states = ", ".join(f"{code} {name.replace('_', ' ')}" for code, name in _NMT_STATES)
    return [(_sig("NmtState", 0, 8, False, "state",
                  f"NMT state{whose} (CiA 301): {states}. No SI scaling."), receiver)]


def _axis_frames(out: _Writer, axis: AxisSpec) -> None:
    machine, node = out.machine, _node(axis)
    where = f"node {axis.node_id} ({axis.name} axis)"
    emcy = cob_id(FunctionCode.EMCY, axis.node_id)
    out.frame(emcy, frame_name("EMCY", axis.node_id), 8, node,
              f"Emergency message of {where}, COB-ID 0x1014 = 0x80+{axis.node_id}. Event frame, "
              "sent on each error change.", [
                  (_sig("ErrorCode", 0, 16, False, "code", "Emergency error code (CiA 301/402), "
                        "the value of 0x603F; 0 = error reset / no error. No SI scaling."),
                   CONTROLLER),
                  (_sig("ErrorRegister", 16, 8, False, "bitfield", "Error register 0x1001 at "
                        "the time of the event. No SI scaling."), CONTROLLER),
                  (_sig("ManufacturerError", 24, 40, False, "code", "Manufacturer-specific "
                        "error field (5 bytes). No SI scaling."), CONTROLLER)], 0)
    for pdo in axis.tpdos:
        out.pdo(axis, pdo, transmit=True)
    for pdo in axis.rpdos:
        out.pdo(axis, pdo, transmit=False)
    out.frame(cob_id(FunctionCode.SDO_TX, axis.node_id), frame_name("SDO_TX", axis.node_id), 8,
              node, f"SDO server to client (response) of node {axis.node_id}. Event frame.",
              _sdo_signals(CONTROLLER, server=True), 0)
    out.frame(cob_id(FunctionCode.SDO_RX, axis.node_id), frame_name("SDO_RX", axis.node_id), 8,
              CONTROLLER, f"SDO client to server (request) for node {axis.node_id}. Event "
              "frame.", _sdo_signals(node, server=False), 0)
    heartbeat = cob_id(FunctionCode.HEARTBEAT, axis.node_id)
    out.frame(heartbeat, frame_name("HEARTBEAT", axis.node_id), 1, node,
              f"Heartbeat of {where}, producer time 0x1017 = "
              f"{machine.bus.drive_heartbeat_ms} ms.", _nmt_state_signal(CONTROLLER, ""),
              machine.bus.drive_heartbeat_ms)
    out.choices(heartbeat, "NmtState", _NMT_STATES)


def render_dbc(machine: MachineDescription) -> str:
    """The DBC text of ``machine``'s bus."""
    out = _Writer(machine)
    bus = machine.bus
    drives = ",".join(_node(axis) for axis in machine.axes)
    out.frame(0, "NMT", 2, CONTROLLER, "NMT node control (CiA 301), sent by the controller as "
              "NMT master. Event frame.", [
                  (_sig("NmtCommand", 0, 8, False, "cmd", "NMT command specifier (CiA 301): "
                        "1 start, 2 stop, 0x80 enter pre-operational, 0x81 reset node, 0x82 "
                        "reset communication. No SI scaling."), drives),
                  (_sig("NmtNodeId", 8, 8, False, "node", "Addressed node-ID, 0 = all nodes. "
                        "No SI scaling."), drives)], 0)
    out.choices(0, "NmtCommand", tuple((int(c), c.name.lower()) for c in NmtCommand))
    out.choices(0, "NmtNodeId", ((0, "all_nodes"),))
    out.frame(SYNC_COB_ID, "SYNC", 0, CONTROLLER,
              f"SYNC without counter (CiA 301, COB-ID 0x1005), produced by the controller at "
              f"absolute {bus.sync_period_us} us deadlines (0x1006 = {bus.sync_period_us} us). "
              "The machine clock: drives latch RPDOs and sample on it.", [],
              bus.sync_period_us / 1000)
    for axis in machine.axes:
        _axis_frames(out, axis)
    ctrl = bus.controller_node_id
    heartbeat = cob_id(FunctionCode.HEARTBEAT, ctrl)
    out.frame(heartbeat, "HEARTBEAT_CTRL", 1, CONTROLLER,
              f"Heartbeat of the controller (NMT master, node-ID 0x{ctrl:02X}), "
              f"{bus.controller_heartbeat_ms} ms; the drives consume it via 0x1016 with a "
              f"{bus.master_heartbeat_timeout_ms} ms timeout.",
              _nmt_state_signal(drives, " of the controller"), bus.controller_heartbeat_ms)
    out.choices(heartbeat, "NmtState", _NMT_STATES)
    steps = dict(RESERVED_STEP_CODES) | {s.code: s.name for s in machine.cycle.steps}
    for frame in CONTROLLER_FRAMES:
        frame_id = cob_id(frame.function, ctrl)
        receiver = drives if frame.receivers == "drives" else CONTROLLER
        sender = CONTROLLER if frame.receivers == "drives" else "Vector__XXX"
        length = (frame.signals[-1].start + frame.signals[-1].bits) // 8
        out.frame(frame_id, frame.name, length, sender, frame.comment,
                  [(signal, receiver) for signal in frame.signals], frame.period_ms)
        if frame.name == "CTRL_STATUS":
            out.choices(frame_id, "CycleStep", tuple(sorted(steps.items())))
        if frame.name == "CTRL_COMMAND":
            out.choices(frame_id, "Command", CONTROLLER_COMMANDS)
    head = [
        'VERSION "broach 1.0"', "", "NS_ :", "\tCM_", "\tBA_DEF_", "\tBA_", "\tVAL_",
        "\tBA_DEF_DEF_", "", "BS_:", "",
        f"BU_: {CONTROLLER} {' '.join(_node(axis) for axis in machine.axes)}", "", "",
    ]
    axes = ", ".join(f"node {a.node_id} {a.name} ({a.mode.upper()})" for a in machine.axes)
    comments = [
        f'CM_ "Bus contract of {_quote(machine.name)}: classical CAN, 11-bit IDs, '
        f'{bus.bitrate_bit_s // 1000} kbit/s, CANopen predefined connection set. {axes}; '
        f'controller = NMT master node-ID 0x{ctrl:02X}. All signals little-endian. '
        f'GenMsgCycleTime 0 = event frame, not in the default schedule. Generated from the '
        f'machine description.";',
        f'CM_ BU_ {CONTROLLER} "Machine controller: NMT master (node-ID 0x{ctrl:02X}), SYNC '
        'producer, SDO client.";',
        *(f'CM_ BU_ {_node(a)} "{a.name} axis servo drive, CiA 402, node-ID {a.node_id}, '
          f'{a.mode.upper()}; {a.scaling.describe()}.";' for a in machine.axes),
    ]
    definitions = [
        'BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;',
        'BA_DEF_ BO_ "CANopenTransmissionType" INT 0 255;',
        'BA_DEF_ SG_ "CANopenIndex" INT 0 65535;',
        'BA_DEF_ SG_ "CANopenSubIndex" INT 0 255;',
        'BA_DEF_  "BusType" STRING ;',
        'BA_DEF_DEF_ "GenMsgCycleTime" 0;',
        'BA_DEF_DEF_ "CANopenTransmissionType" 0;',
        'BA_DEF_DEF_ "CANopenIndex" 0;',
        'BA_DEF_DEF_ "CANopenSubIndex" 0;',
        'BA_DEF_DEF_ "BusType" "CAN";',
        'BA_ "BusType" "CAN";',
    ]
    lines = [*head, *out.frames, "", *comments, *out.comments, "", *definitions,
             *out.attributes, "", *out.values]
    return "\n".join(lines) + "\n"

