"""What the master reads from and writes to one drive before it starts it, from the machine
description alone.

In order, each transfer judged as soon as its answer comes (so nothing is written to a drive
whose identity is wrong, and the first refusal stops the rest):

1. identity: device type 0x1000 and 0x1018:1..3, as the description expects them;
2. factor group 0x608F / 0x6091 / 0x6092 and rated torque 0x6076, equal to the description's
   scaling (the firmware converts every value through it);
3. the DCF's ParameterValue entries, then the standard writes (0x1006 SYNC period, 0x1017
   heartbeat, 0x1016:1 the master's heartbeat, 0x6085 quick stop, 0x607C home offset, 0x6098
   homing method), then the axis's own ``writes``;
4. every PDO of the predefined set (1-4) the description does not use is disabled (COB-ID
   bit 31); every PDO it uses is configured by the CiA 301 procedure: disable (COB-ID bit 31),
   transmission type, inhibit time and event timer, mapping count 0, the entries, the count,
   enable;
5. the PDO parameters read back and compared with what was written;
6. the mode of operation (homing first where the axis homes).

With ``pdo_configuration = "verify"`` step 4 is left out and step 5 refuses a drive whose own
PDO parameters (from its DCF tool or stored parameters) differ from the description.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable

from controller_fw.errors import ConfigError
from dbc.cia301 import (
    COB_ID_INVALID,
    PDO_COMM_SUB_COB_ID,
    PDO_COMM_SUB_EVENT_TIMER,
    PDO_COMM_SUB_INHIBIT_TIME,
    PDO_COMM_SUB_TRANSMISSION_TYPE,
    PdoObject,
    SdoAbortCode,
    pdo_cob_id,
)
from dbc.cia402 import MODE_HOMING
from dbc.machine import AxisSpec, MachineDescription, PdoSpec, SdoWrite
from dbc.scaling import FACTOR_GROUP_OBJECTS

PREDEFINED_PDOS = range(1, 5)
_ABSENT = frozenset({SdoAbortCode.NO_OBJECT, SdoAbortCode.NO_SUBINDEX})


@dataclass(frozen=True)
class SdoStep:
    """One transfer of the configuration.

    Attributes:
        what: what it is about, for messages (``product code 0x1018:2``).
        index: object index.
        subindex: object sub-index.
        write: the value written; None reads.
        size: bytes of a write.
        expect: a read's required value; None accepts any.
        tolerate: abort codes that are not a failure (disabling a PDO the drive lacks).
        signed: a read's value is signed.
    """

    what: str
    index: int
    subindex: int
    write: int | None = None
    size: int = 4
    expect: int | None = None
    tolerate: frozenset[int] = frozenset()
    signed: bool = False


def _read(what: str, index: int, subindex: int, expect: int | None) -> SdoStep:
    return SdoStep(what, index, subindex, expect=expect)


def _write(what: str, index: int, subindex: int, value: int, size: int,
           tolerate: frozenset[int] = frozenset()) -> SdoStep:
    return SdoStep(what, index, subindex, write=value, size=size, tolerate=tolerate)


def identity_steps(axis: AxisSpec) -> list[SdoStep]:
    """The identity and factor-group checks."""
    identity = axis.identity
    steps = [_read("device type 0x1000", 0x1000, 0, identity.device_type)]
    for sub, what, expect in ((1, "vendor id", identity.vendor_id),
                              (2, "product code", identity.product_code),
                              (3, "revision", identity.revision)):
        if sub < 3 or expect is not None:
            steps.append(_read(f"{what} 0x1018:{sub}", 0x1018, sub, expect))
    for name, index, sub in FACTOR_GROUP_OBJECTS:
        steps.append(_read(f"factor group {name} 0x{index:04X}:{sub}", index, sub,
                           getattr(axis.scaling, name)))
    return steps


def dcf_writes(machine: MachineDescription, axis: AxisSpec) -> tuple[SdoWrite, ...]:
    """The ParameterValue entries of the axis's DCF, in file order.

    Raises:
        ConfigError: the DCF cannot be read, or an entry is not an integer of 1, 2 or 4 bytes.
    """
    if axis.dcf is None:
        return ()
    base = machine.source.parent if machine.source is not None else Path.cwd()
    path = (base / axis.dcf).resolve()
    try:
        dictionary = canopen.import_od(str(path), axis.node_id)
    except Exception as exc:  # canopen raises several unrelated parse error types
        raise ConfigError(f"{axis.name}.dcf: cannot read {path}: {exc}") from exc
    writes = []
    for obj in dictionary.values():
        entries = list(obj.values()) if isinstance(obj, ODRecord | ODArray) else [obj]
        for var in entries:
            if not isinstance(var, ODVariable) or getattr(var, "value", None) is None:
                continue
            where = f"{axis.name}.dcf {path.name}: 0x{var.index:04X}:{var.subindex:02X}"
            size = len(var) // 8
            if not isinstance(var.value, int) or size not in (1, 2, 4):
                raise ConfigError(f"{where}: the master writes integers of 1, 2 or 4 bytes, "
                                  f"got {var.value!r}")
            writes.append(SdoWrite(var.index, var.subindex, int(var.value), size))
    return tuple(writes)


def standard_writes(machine: MachineDescription, axis: AxisSpec) -> list[SdoStep]:
    """The writes every drive gets from the description's bus and axis settings."""
    bus, scale = machine.bus, axis.scaling
    consumer = (bus.controller_node_id << 16 | bus.master_heartbeat_timeout_ms
                if bus.master_heartbeat_timeout_ms else 0)
    steps = [
        _write("communication cycle period 0x1006", 0x1006, 0, bus.sync_period_us, 4),
        _write("producer heartbeat time 0x1017", 0x1017, 0, bus.drive_heartbeat_ms, 2),
        _write("consumer heartbeat time 0x1016:1", 0x1016, 1, consumer, 4),
        _write("quick-stop deceleration 0x6085", 0x6085, 0,
               scale.m_to_increments(axis.quick_stop_deceleration_m_s2), 4),
    ]
    if axis.homing is not None:
        steps += [_write("home offset 0x607C", 0x607C, 0,
                         scale.m_to_increments(axis.homing.offset_m), 4),
                  _write("homing method 0x6098", 0x6098, 0, axis.homing.method, 1)]
    return steps


def _comm_steps(pdo: PdoSpec, transmit: bool) -> list[SdoStep]:
    comm = (PdoObject.TPDO_COMMUNICATION if transmit else PdoObject.RPDO_COMMUNICATION)
    index = comm.of(pdo.number)
    kind = f"{'T' if transmit else 'R'}PDO{pdo.number}"
    steps = [_write(f"{kind} transmission type 0x{index:04X}:02", index,
                    PDO_COMM_SUB_TRANSMISSION_TYPE, pdo.transmission_type, 1)]
    if transmit:
        steps.append(_write(f"{kind} inhibit time 0x{index:04X}:03", index,
                            PDO_COMM_SUB_INHIBIT_TIME, pdo.inhibit_time_100us, 2))
    timer = "event timer" if transmit else "deadline"
    steps.append(_write(f"{kind} {timer} 0x{index:04X}:05", index, PDO_COMM_SUB_EVENT_TIMER,
                        pdo.event_timer_ms, 2))
    return steps


def pdo_steps(axis: AxisSpec) -> list[SdoStep]:
    """Disable the unused predefined PDOs; configure each used one by the CiA 301 procedure."""
    steps: list[SdoStep] = []
    for transmit, pdos in ((False, axis.rpdos), (True, axis.tpdos)):
        comm = PdoObject.TPDO_COMMUNICATION if transmit else PdoObject.RPDO_COMMUNICATION
        mapping = PdoObject.TPDO_MAPPING if transmit else PdoObject.RPDO_MAPPING
        kind = "TPDO" if transmit else "RPDO"
        used = {pdo.number for pdo in pdos}
        for number in PREDEFINED_PDOS:
            if number not in used:
                cob = pdo_cob_id(transmit, number, axis.node_id) or 0
                steps.append(_write(f"{kind}{number} disabled 0x{comm.of(number):04X}:01",
                                    comm.of(number), PDO_COMM_SUB_COB_ID, cob | COB_ID_INVALID,
                                    4, _ABSENT))
        for pdo in pdos:
            name, cob = f"{kind}{pdo.number}", pdo.frame_cob_id(transmit, axis.node_id)
            comm_index, map_index = comm.of(pdo.number), mapping.of(pdo.number)
            steps.append(_write(f"{name} disabled 0x{comm_index:04X}:01", comm_index,
                                PDO_COMM_SUB_COB_ID, cob | COB_ID_INVALID, 4))
            steps += _comm_steps(pdo, transmit)
            steps.append(_write(f"{name} mapping count 0x{map_index:04X}:00", map_index, 0, 0, 1))
            for sub, obj in enumerate(pdo.mapped, start=1):
                steps.append(_write(f"{name} mapping 0x{map_index:04X}:{sub:02X} ({obj.name})",
                                    map_index, sub, obj.entry, 4))
            steps.append(_write(f"{name} mapping count 0x{map_index:04X}:00", map_index, 0,
                                len(pdo.mapped), 1))
            steps.append(_write(f"{name} enabled 0x{comm_index:04X}:01", comm_index,
                                PDO_COMM_SUB_COB_ID, cob, 4))
    return steps


def readback_steps(axis: AxisSpec) -> list[SdoStep]:
    """Every used PDO's parameters read back, each with the value it must have."""
    steps: list[SdoStep] = []
    for transmit, pdos in ((False, axis.rpdos), (True, axis.tpdos)):
        comm = PdoObject.TPDO_COMMUNICATION if transmit else PdoObject.RPDO_COMMUNICATION
        mapping = PdoObject.TPDO_MAPPING if transmit else PdoObject.RPDO_MAPPING
        kind = "TPDO" if transmit else "RPDO"
        for pdo in pdos:
            name, cob = f"{kind}{pdo.number}", pdo.frame_cob_id(transmit, axis.node_id)
            comm_index, map_index = comm.of(pdo.number), mapping.of(pdo.number)
            steps.append(_read(f"{name} COB-ID 0x{comm_index:04X}:01", comm_index,
                               PDO_COMM_SUB_COB_ID, cob))
            steps += [_read(step.what, step.index, step.subindex, step.write)
                      for step in _comm_steps(pdo, transmit)]
            steps.append(_read(f"{name} mapping count 0x{map_index:04X}:00", map_index, 0,
                               len(pdo.mapped)))
            for sub, obj in enumerate(pdo.mapped, start=1):
                steps.append(_read(f"{name} mapping 0x{map_index:04X}:{sub:02X} ({obj.name})",
                                   map_index, sub, obj.entry))
    return steps


def mode_step(axis: AxisSpec) -> SdoStep:
    """The mode of operation to start in: homing where the axis homes, else its mode."""
    mode = MODE_HOMING if axis.homing is not None else axis.mode_code
    return _write("modes of operation 0x6060", 0x6060, 0, mode, 1)


def configuration(machine: MachineDescription, axis: AxisSpec,
                  write_pdos: bool = True) -> list[SdoStep]:
    """Every transfer that configures the drive of ``axis``, in order.

    Raises:
        ConfigError: the axis's DCF cannot be read or holds an entry the master cannot write.
    """
    extra = [_write(f"DCF entry 0x{w.index:04X}:{w.subindex:02X}", w.index, w.subindex,
                    w.value, w.size) for w in dcf_writes(machine, axis)]
    extra += standard_writes(machine, axis)
    extra += [_write(f"0x{w.index:04X}:{w.subindex:02X} (axis writes)", w.index, w.subindex,
                     w.value, w.size) for w in axis.writes]
    pdos = pdo_steps(axis) if write_pdos else []
    return [*identity_steps(axis), *extra, *pdos, *readback_steps(axis), mode_step(axis)]
