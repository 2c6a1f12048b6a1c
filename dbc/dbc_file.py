"""The DBC of a machine, written from its description.

Every frame of the bus: NMT and SYNC; per axis its EMCY, its cyclic PDOs exactly as the
description maps them (one signal per object, with CANopenIndex / CANopenSubIndex and
CANopenTransmissionType attributes, GenMsgCycleTime from the SYNC period and transmission
type), its SDO channel and heartbeat; and the controller's own frames (heartbeat,
CTRL_STATUS, CTRL_ASMPID, CTRL_TIMING, CTRL_COMMAND). The checked-in ``dbc/broach.dbc`` is
``render_dbc`` of ``dbc/machine.toml`` (a test keeps them equal); ``python -m dbc`` writes it
again after the description changed.

``render_dbc(machine, si=True)`` is the same bus for tools that show engineering units
(``dbc/broach_si.dbc``, for cantools): every position in mm, velocity in mm/s and torque in
N*m through its node's factor group, the force estimate in N, and the SDO frames multiplexed
on their command specifier (index, sub-index, data, size or abort code as the specifier says;
the index named from the drive product's EDS, ``0x6064 Position actual value``).
Frames, IDs, lengths and the bit layout of every other signal are those of the raw DBC; the
project's codecs compile the raw one (they take no multiplexed frames).
"""

from __future__ import annotations

import configparser
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Final

from dbc.cia301 import (
    SYNC_COB_ID,
    FunctionCode,
    NmtCommand,
    NmtState,
    PdoObject,
    SdoAbortCode,
    cob_id,
)
from dbc.eds import eds_path
from dbc.errors import ContractError
from dbc.machine import RESERVED_STEP_CODES, AxisSpec, MachineDescription, PdoSpec
from dbc.objects import CanObject

__all__ = ["CONTROLLER_FRAMES", "DBC_PATH", "SI_DBC_PATH", "frame_name", "render_dbc"]

DBC_PATH: Final = Path(__file__).with_name("broach.dbc")
"""The checked-in DBC: the paper machine's."""
SI_DBC_PATH: Final = Path(__file__).with_name("broach_si.dbc")
"""The checked-in DBC of the paper machine in engineering units (``render_dbc(..., si=True)``)."""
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
    multiplexer: bool = False
    multiplexer_ids: tuple[int, ...] = ()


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
             "Machine-cycle sequencer step (see value table); the phase column of a bench "
             "trace holds the same codes. No SI scaling."),
        _sig("CycleCount", 8, 16, False, "cycles",
             "Completed machine cycles since power-up, wraps at 65535. No SI scaling."),
        _sig("TrackingError", 24, 16, True, "mm", "Cutting-axis position tracking error x_d - "
             "x, 0.0001 mm per bit = 1e-7 m per bit.", "0.0001", "-3.2768", "3.2767"),
        _sig("CuttingForceEstimate", 40, 16, True, "kN",
             "Estimated broaching force, 0.01 kN per bit = 10 N per bit.", "0.01", "-327.68",
             "327.67"),
        _sig("MachineFlags", 56, 8, False, "bitfield", "Controller status flags: bit0 homed "
             "(bring-up homed every axis that homes), bit1 clamped (clamp sensor closed; the "
             "valve commanded closed without a sensor), bit2 drives enabled (every drive in "
             "operation enabled), bit3 warning (a drive statusword warning bit), bit4 fault "
             "(the controller stopped on a fault, or a drive is in fault). No SI scaling."),
    )),
    _ControllerFrame("CTRL_ASMPID", FunctionCode.TPDO2, 20,
                     "ASMPID adaptation state of the cutting axis (controller TPDO2), every "
                     "20 ms.", (
        _sig("SlidingSurface", 0, 16, True, "mm/s", "ASMPID sliding surface s = de/dt + "
             "lambda*e, 0.01 mm/s per bit = 1e-5 m/s per bit.", "0.01", "-327.68", "327.67"),
        _sig("GainKP", 16, 16, False, "permille*s/mm", "Adapted proportional gain KP of "
             "u = KP*s + KI*int(s) + KD*ds/dt (u in permille of rated torque, s in mm/s), "
             "0.02 permille*s/mm per bit = 20 permille*s/m per bit.", "0.02", "0", "1310.7"),
        _sig("GainKI", 32, 16, True, "permille/mm", "Adapted integral gain KI (int(s) in mm), "
             "2 permille/mm per bit = 2000 permille/m per bit; signed, as the plain law can "
             "drive it below 0.", "2", "-65536", "65534"),
        _sig("GainKD", 48, 16, True, "permille*s^2/mm", "Adapted derivative gain KD (ds/dt in "
             "mm/s^2), 5e-06 permille*s^2/mm per bit = 0.005 permille*s^2/m per bit; signed, "
             "as the plain law can drive it below 0.", "5e-06", "-0.16384", "0.163835"),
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


def _runs(values: tuple[int, ...]) -> list[tuple[int, int]]:
    """Sorted ``values`` as (first, last) runs of consecutive integers."""
    runs: list[tuple[int, int]] = []
    for value in sorted(values):
        if runs and runs[-1][1] == value - 1:
            runs[-1] = (runs[-1][0], value)
        else:
            runs.append((value, value))
    return runs


def _number(value: float) -> str:
    """A DBC number: 12 significant digits, ``5e-06`` rather than ``5.000000000000001e-06``."""
    return f"{value:.12g}"


def _scaled(signal: _Signal, factor: float, unit: str) -> _Signal:
    """``signal`` in another unit, ``factor`` units per raw bit (same bits, same raw range)."""
    scale = float(signal.scale) * factor
    minimum = float(signal.minimum) / float(signal.scale) * scale
    maximum = float(signal.maximum) / float(signal.scale) * scale
    return replace(signal, scale=_number(scale), minimum=_number(minimum),
                   maximum=_number(maximum), unit=unit)


_SI_UNITS: Final = {"kN": (1000.0, "N")}
"""Controller-frame units the SI DBC converts: unit -> (factor, SI unit)."""


def _si_object_signal(signal: _Signal, obj: CanObject, axis: AxisSpec) -> _Signal:
    """A PDO signal in engineering units through the axis's factor group."""
    scaling = axis.scaling
    mm_per_inc = scaling.metres_per_increment * 1e3
    if obj.quantity == "position":
        return _scaled(signal, mm_per_inc, "mm")
    if obj.quantity == "velocity":
        return _scaled(signal, mm_per_inc, "mm/s")
    if obj.quantity == "torque":
        return _scaled(signal, scaling.rated_torque_nm / 1000, "N*m")
    return signal


class _Writer:
    """Collects the DBC's sections; ``si``: engineering units and multiplexed SDO frames."""

    def __init__(self, machine: MachineDescription, si: bool = False) -> None:
        self.machine = machine
        self.si = si
        self.frames: list[str] = []
        self.comments: list[str] = []
        self.attributes: list[str] = []
        self.values: list[str] = []
        self.multiplexing: list[str] = []
        self.period_ms = machine.bus.sync_period_us / 1000

    def frame(self, frame_id: int, name: str, length: int, sender: str, comment: str,
              signals: list[tuple[_Signal, str]], cycle_ms: float | None,
              transmission: int | None = None) -> None:
        self.frames.append(f"BO_ {frame_id} {name}: {length} {sender}")
        multiplexer = next((signal.name for signal, _ in signals if signal.multiplexer), None)
        for signal, receiver in signals:
            sign = "-" if signal.signed else "+"
            mux = (" M" if signal.multiplexer
                   else f" m{signal.multiplexer_ids[0]}" if signal.multiplexer_ids else "")
            self.frames.append(
                f" SG_ {signal.name}{mux} : {signal.start}|{signal.bits}@1{sign} "
                f"({signal.scale},0) [{signal.minimum}|{signal.maximum}] \"{signal.unit}\" "
                f"{receiver}")
            if len(signal.multiplexer_ids) > 1:
                ranges = ", ".join(f"{low}-{high}"
                                   for low, high in _runs(signal.multiplexer_ids))
                self.multiplexing.append(
                    f"SG_MUL_VAL_ {frame_id} {signal.name} {multiplexer} {ranges};")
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
            signal = _sig(obj.signal, start, obj.bits, obj.signed, obj.unit,
                          _object_comment(obj, axis))
            signals.append((_si_object_signal(signal, obj, axis) if self.si else signal,
                            receiver))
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


_SEGMENTS: Final = tuple(range(0x20))
"""Command bytes of a segment (toggle bit, unused-byte count, last-segment bit)."""

def _segment_commands(kind: str) -> tuple[tuple[int, str], ...]:
    """Every segment command byte named ``kind``, ``kind_last`` with the last-segment bit."""
    return tuple((code, f"{kind}_last" if code & 1 else kind) for code in _SEGMENTS)


_SDO_CLIENT_COMMANDS: Final = (
    *_segment_commands("download_segment"), (0x21, "download_segmented"),
    (0x22, "download_expedited"),
    (0x23, "download_4_bytes"), (0x27, "download_3_bytes"), (0x2B, "download_2_bytes"),
    (0x2F, "download_1_byte"), (0x40, "upload_request"), (0x60, "upload_segment_request"),
    (0x70, "upload_segment_request_toggled"), (0x80, "abort"), (0xA0, "block_upload"),
    (0xA4, "block_upload_crc"), (0xC0, "block_download"), (0xC2, "block_download_size"),
    (0xC4, "block_download_crc"), (0xC6, "block_download_crc_size"),
)
"""Client command specifiers (CiA 301 7.2.4.3): the first byte of an SDO request."""

_SDO_SERVER_COMMANDS: Final = (
    *_segment_commands("upload_segment"), (0x20, "download_segment_ok"),
    (0x30, "download_segment_ok_toggled"), (0x41, "upload_segmented"),
    (0x42, "upload_expedited"), (0x43, "upload_4_bytes"), (0x47, "upload_3_bytes"),
    (0x4B, "upload_2_bytes"), (0x4F, "upload_1_byte"), (0x60, "download_ok"), (0x80, "abort"),
    (0xA0, "block_download_ok"), (0xA4, "block_download_ok_crc"), (0xC0, "block_upload_ok"),
    (0xC2, "block_upload_ok_size"), (0xC4, "block_upload_ok_crc"),
    (0xC6, "block_upload_ok_crc_size"),
)
"""Server command specifiers (CiA 301 7.2.4.3): the first byte of an SDO response."""

_SDO_ADDRESSED: Final = {
    False: (0x21, 0x22, 0x23, 0x27, 0x2B, 0x2F, 0x40, 0x80, 0xA0, 0xA4, 0xC0, 0xC2, 0xC4, 0xC6),
    True: (0x41, 0x42, 0x43, 0x47, 0x4B, 0x4F, 0x60, 0x80, 0xA0, 0xA4, 0xC0, 0xC2, 0xC4, 0xC6),
}
"""Command specifiers whose frame carries index and sub-index, per direction (server?)."""

_SDO_SIZED: Final = {False: (0x21, 0xC0, 0xC2, 0xC4, 0xC6), True: (0x41, 0xC0, 0xC2, 0xC4, 0xC6)}
"""Command specifiers whose bytes 4-7 are the transfer size, per direction."""


def _index_names(axis: AxisSpec) -> tuple[tuple[int, str], ...]:
    """``(0x6064, "0x6064 Position actual value")`` for every object of the EDS of the axis's
    drive product; none for a product without an EDS in ``dbc/eds``."""
    code = axis.identity.product_code
    try:
        path = eds_path(code) if code is not None else None
    except ContractError:
        path = None
    if path is None:
        return ()
    eds = configparser.ConfigParser(interpolation=None)
    eds.read_string(path.read_text(encoding="utf-8"))
    return tuple((int(section, 16), _quote(f"0x{int(section, 16):04X} "
                                           f"{eds[section].get('ParameterName', '')}".strip()))
                 for section in eds.sections() if re.fullmatch(r"[0-9A-Fa-f]{4}", section))


def _sdo_multiplexed_signals(receiver: str, server: bool) -> list[tuple[_Signal, str]]:
    """The SDO frame multiplexed on its command specifier: what each specifier carries."""
    who = "server" if server else "client"
    upload_or_download = 0x40 if server else 0x20
    data = [(f"SdoData{'' if size == 4 else size}", size, upload_or_download | 3 | (4 - size) << 2)
            for size in (4, 3, 2, 1)]
    signals = [
        replace(_sig("SdoCommand", 0, 8, False, "cmd", f"SDO {who} command specifier byte "
                     "(CiA 301): selects what the other bytes carry. No SI scaling."),
                multiplexer=True),
        replace(_sig("SdoIndex", 8, 16, False, "index", "Object index addressed by the "
                     "transfer. No SI scaling."), multiplexer_ids=_SDO_ADDRESSED[server]),
        replace(_sig("SdoSubIndex", 24, 8, False, "subindex", "Object sub-index addressed by "
                     "the transfer. No SI scaling."), multiplexer_ids=_SDO_ADDRESSED[server]),
        *(replace(_sig(name, 32, size * 8, False, "raw", f"Expedited data, {size} byte"
                       f"{'s' if size > 1 else ''}, little-endian; scaling is that of the "
                       "addressed object."),
                  multiplexer_ids=(command, upload_or_download | 2) if size == 4 else (command,))
          for name, size, command in data),
        replace(_sig("SdoSize", 32, 32, False, "bytes", "Size of a segmented or block "
                     "transfer, bytes. No SI scaling."), multiplexer_ids=_SDO_SIZED[server]),
        replace(_sig("SdoAbortCode", 32, 32, False, "code", "SDO abort code (CiA 301, see "
                     "value table). No SI scaling."), multiplexer_ids=(0x80,)),
        replace(_sig("SdoSegmentData", 8, 56, False, "raw", "Segment data, up to 7 bytes "
                     "(the command byte says how many are unused). No SI scaling."),
                multiplexer_ids=_SEGMENTS),
    ]
    return [(signal, receiver) for signal in signals]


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
    sdo_signals = _sdo_multiplexed_signals if out.si else _sdo_signals
    sdo_tx = cob_id(FunctionCode.SDO_TX, axis.node_id)
    out.frame(sdo_tx, frame_name("SDO_TX", axis.node_id), 8,
              node, f"SDO server to client (response) of node {axis.node_id}. Event frame.",
              sdo_signals(CONTROLLER, server=True), 0)
    sdo_rx = cob_id(FunctionCode.SDO_RX, axis.node_id)
    out.frame(sdo_rx, frame_name("SDO_RX", axis.node_id), 8,
              CONTROLLER, f"SDO client to server (request) for node {axis.node_id}. Event "
              "frame.", sdo_signals(node, server=False), 0)
    if out.si:
        aborts = tuple((int(code), code.name.lower()) for code in SdoAbortCode)
        for frame_id, commands in ((sdo_tx, _SDO_SERVER_COMMANDS), (sdo_rx, _SDO_CLIENT_COMMANDS)):
            out.choices(frame_id, "SdoCommand", commands)
            out.choices(frame_id, "SdoAbortCode", aborts)
            if names := _index_names(axis):
                out.choices(frame_id, "SdoIndex", names)
    heartbeat = cob_id(FunctionCode.HEARTBEAT, axis.node_id)
    out.frame(heartbeat, frame_name("HEARTBEAT", axis.node_id), 1, node,
              f"Heartbeat of {where}, producer time 0x1017 = "
              f"{machine.bus.drive_heartbeat_ms} ms.", _nmt_state_signal(CONTROLLER, ""),
              machine.bus.drive_heartbeat_ms)
    out.choices(heartbeat, "NmtState", _NMT_STATES)


_SI_NOTE: Final = (" Engineering units through each node's factor group: positions mm, "
                   "velocities mm/s, torques N*m, forces N; SDO frames multiplexed on the "
                   "command specifier. The raw DBC (broach.dbc) has the same frames and bit "
                   "layout in drive units.")


def render_dbc(machine: MachineDescription, si: bool = False) -> str:
    """The DBC text of ``machine``'s bus; ``si``: in engineering units, SDO multiplexed."""
    out = _Writer(machine, si)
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
        signals = [_scaled(signal, *_SI_UNITS[signal.unit])
                   if si and signal.unit in _SI_UNITS else signal for signal in frame.signals]
        out.frame(frame_id, frame.name, length, sender, frame.comment,
                  [(signal, receiver) for signal in signals], frame.period_ms)
        if frame.name == "CTRL_STATUS":
            out.choices(frame_id, "CycleStep", tuple(sorted(steps.items())))
        if frame.name == "CTRL_COMMAND":
            out.choices(frame_id, "Command", CONTROLLER_COMMANDS)
    head = [
        'VERSION "broach 1.0"', "", "NS_ :", "\tCM_", "\tBA_DEF_", "\tBA_", "\tVAL_",
        "\tBA_DEF_DEF_", *(["\tSG_MUL_VAL_"] if si else []), "", "BS_:", "",
        f"BU_: {CONTROLLER} {' '.join(_node(axis) for axis in machine.axes)}", "", "",
    ]
    axes = ", ".join(f"node {a.node_id} {a.name} ({a.mode.upper()})" for a in machine.axes)
    comments = [
        f'CM_ "Bus contract of {_quote(machine.name)}: classical CAN, 11-bit IDs, '
        f'{bus.bitrate_bit_s // 1000} kbit/s, CANopen predefined connection set. {axes}; '
        f'controller = NMT master node-ID 0x{ctrl:02X}. All signals little-endian. '
        f'GenMsgCycleTime 0 = event frame, not in the default schedule. Generated from the '
        f'machine description.{_SI_NOTE if si else ""}";',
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
             *out.attributes, "", *out.values, *(["", *out.multiplexing] if si else [])]
    return "\n".join(lines) + "\n"

