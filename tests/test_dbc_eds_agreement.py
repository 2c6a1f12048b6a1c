"""The DBC, the machine description and each product's EDS agree, and both load with their tools.

The DBC's cyclic frames are the PDOs the description maps (the master writes them); the EDS
files are the drives' factory state: the identity each node answers, PDOs in the style of the
CiA 402 predefined connection set, no SYNC watchdog.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import canopen
import cantools
import pytest
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable, datatypes
from cantools.database.can import Database, Message

from dbc import DBC_PATH, EDS_PATH, load_contract, load_machine
from dbc.cia301 import FunctionCode, cob_id
from dbc.eds import PRODUCTS, render_eds
from drive_emulator.machine import drive_configs

DATA_DIR = Path(__file__).resolve().parents[1] / "dbc"
DBC_FILE = DATA_DIR / "broach.dbc"
MACHINE = load_machine()
AXES = {axis.node_id: axis for axis in MACHINE.axes}
PDO_NAME = re.compile(r"^(?P<dir>[RT])PDO(?P<number>\d)_N(?P<node>\d+)$")


def _db() -> Database:
    db = cantools.database.load_file(DBC_FILE)
    assert isinstance(db, Database)
    return db


def _od(node_id: int) -> ObjectDictionary:
    product = AXES[node_id].identity.product_code
    assert product is not None
    path = next(p.path for p in PRODUCTS if p.code == product)
    od: ObjectDictionary = canopen.import_od(str(path), node_id)
    return od


def _attribute(owner: Message | object, name: str) -> int:
    specifics = getattr(owner, "dbc", None)
    assert specifics is not None and name in specifics.attributes, f"{owner}: no {name}"
    return int(specifics.attributes[name].value)


def _entry(od: ObjectDictionary, index: int, subindex: int) -> ODVariable:
    obj = od[index]
    if isinstance(obj, ODRecord | ODArray):
        obj = obj[subindex]
    else:
        assert subindex == 0, f"0x{index:04X} is a variable, mapped with sub {subindex}"
    assert isinstance(obj, ODVariable)
    return obj


def _default(od: ObjectDictionary, index: int, subindex: int = 0) -> int:
    value = _entry(od, index, subindex).default
    assert isinstance(value, int), f"0x{index:04X}:{subindex} has no integer default"
    return value


def test_paths_point_at_the_data_files() -> None:
    assert DBC_PATH == DBC_FILE
    assert EDS_PATH == DATA_DIR / "eds" / "broach_sd14.eds"


@pytest.mark.parametrize("node_id", AXES)
def test_every_dbc_pdo_is_a_description_pdo_in_frame_order(node_id: int) -> None:
    db, axis = _db(), AXES[node_id]
    found = {(m["dir"], int(m["number"])): message for message in db.messages
             if (m := PDO_NAME.match(message.name)) and int(m["node"]) == node_id}
    described = {("T", p.number): p for p in axis.tpdos} | {("R", p.number): p
                                                            for p in axis.rpdos}
    assert set(found) == set(described)
    for key, message in found.items():
        pdo = described[key]
        assert message.frame_id == pdo.frame_cob_id(key[0] == "T", node_id)
        assert _attribute(message, "CANopenTransmissionType") == pdo.transmission_type
        signals = sorted(message.signals, key=lambda signal: signal.start)
        entries = [_attribute(s, "CANopenIndex") << 16 | _attribute(s, "CANopenSubIndex") << 8
                   | s.length for s in signals]
        assert entries == [obj.entry for obj in pdo.mapped], message.name
        assert list(load_contract().pdo_mapping(message.name)) == entries
        position_bits = 0
        for signal in signals:  # contiguous from bit 0, little-endian, filling the DLC
            assert signal.byte_order == "little_endian"
            assert signal.start == position_bits, f"{message.name}.{signal.name}"
            position_bits += signal.length
        assert position_bits == 8 * message.length, message.name


@pytest.mark.parametrize("node_id", AXES)
def test_mapped_objects_exist_in_the_eds_with_matching_types(node_id: int) -> None:
    od, axis = _od(node_id), AXES[node_id]
    for transmit, pdos in ((True, axis.tpdos), (False, axis.rpdos)):
        for pdo in pdos:
            for obj in pdo.mapped:
                where = f"{axis.name} PDO{pdo.number} -> {obj.key}"
                entry = _entry(od, obj.index, obj.subindex)
                assert entry.pdo_mappable, where
                assert len(entry) == obj.bits, where
                assert (entry.data_type in datatypes.SIGNED_TYPES) == obj.signed, where
                assert entry.data_type in datatypes.INTEGER_TYPES, where
                assert entry.readable if transmit else entry.writable, where


@pytest.mark.parametrize("node_id", AXES)
def test_the_eds_is_the_factory_state(node_id: int) -> None:
    od = _od(node_id)
    assert _default(od, 0x1006) == 0  # no SYNC watchdog until a master configures one
    assert _default(od, 0x1016, 1) == 0 and _default(od, 0x1017) == 0
    assert _default(od, 0x1029, 1) == 0  # CiA 301: pre-operational on a communication error
    factory = {  # CiA 402 predefined connection set style; every PDO event-driven
        0x1600: [0x6040_0010], 0x1601: [0x6040_0010, 0x607A_0020],
        0x1602: [0x6040_0010, 0x60FF_0020], 0x1603: [0x6040_0010, 0x6071_0010],
        0x1A00: [0x6041_0010], 0x1A01: [0x6041_0010, 0x6064_0020],
        0x1A02: [0x6041_0010, 0x606C_0020],
    }
    for mapping, entries in factory.items():
        count = _default(od, mapping, 0)
        assert [_default(od, mapping, sub) for sub in range(1, count + 1)] == entries
        assert _default(od, mapping - 0x200, 2) == 255
    assert not _default(od, 0x1800, 1) & 0x8000_0000
    assert _default(od, 0x1801, 1) & 0x8000_0000 and _default(od, 0x1802, 1) & 0x8000_0000
    assert _default(od, 0x1400, 1) == cob_id(FunctionCode.RPDO1, node_id)
    assert od.device_information.nr_of_RXPDO == 4
    assert od.device_information.nr_of_TXPDO == 3


@pytest.mark.parametrize("node_id", AXES)
def test_each_node_answers_the_identity_and_motor_defaults_of_its_eds(node_id: int) -> None:
    od = _od(node_id)
    config = next(c for c in drive_configs(MACHINE) if c.node_id == node_id)
    assert _default(od, 0x1018, 2) == od.device_information.product_number
    assert _default(od, 0x1018, 2) == config.product_code == AXES[node_id].identity.product_code
    assert _default(od, 0x1018, 1) == AXES[node_id].identity.vendor_id
    assert _default(od, 0x1000) == AXES[node_id].identity.device_type
    assert _default(od, 0x6076) == config.rated_torque_mnm
    assert _default(od, 0x6072) == config.max_torque_permille


def test_every_product_eds_but_the_first_is_written_from_it() -> None:
    source = PRODUCTS[0].path.read_text(encoding="utf-8")
    for product in PRODUCTS[1:]:
        assert product.path.read_text(encoding="utf-8") == render_eds(source, product), (
            f"{product.path.name} is stale: run python -m dbc")


@pytest.mark.parametrize("node_id", AXES)
def test_every_default_lies_within_its_limits(node_id: int) -> None:
    od = _od(node_id)
    limited = 0
    for obj in od.values():
        entries = list(obj.values()) if isinstance(obj, ODRecord | ODArray) else [obj]
        for entry in entries:
            assert entry.access_type in {"ro", "wo", "rw", "rwr", "rww", "const"}, entry.name
            if entry.min is not None or entry.max is not None:
                limited += 1
                assert isinstance(entry.default, int), entry.name
                assert entry.min is None or entry.min <= entry.default, entry.name
                assert entry.max is None or entry.default <= entry.max, entry.name
    assert limited >= 20  # LowLimit/HighLimit parse (canopen drops malformed ones silently)
    assert (_entry(od, 0x605A, 0).min, _entry(od, 0x605A, 0).max) == (0, 8)


def test_cantools_loads_and_dumps_the_dbc() -> None:
    db = _db()
    assert len(db.messages) == len(load_contract().codecs)
    cantools_script = Path(sys.executable).with_name("cantools")
    command = (
        [str(cantools_script)] if cantools_script.exists() else [sys.executable, "-m", "cantools"]
    )
    result = subprocess.run(
        [*command, "dump", str(DBC_FILE)], capture_output=True, text=True, timeout=60, check=False
    )
    assert result.returncode == 0, result.stderr
    assert "CTRL_ASMPID" in result.stdout and "TPDO1_N2" in result.stdout


def test_every_signal_has_a_unit_and_a_comment_naming_its_object() -> None:
    db = _db()
    for message in db.messages:
        assert message.comment, message.name
        for signal in message.signals:
            where = f"{message.name}.{signal.name}"
            assert signal.unit and signal.comment, where
            specifics = signal.dbc
            if specifics is not None and "CANopenIndex" in specifics.attributes:
                index = _attribute(signal, "CANopenIndex")
                subindex = _attribute(signal, "CANopenSubIndex")
                assert signal.comment.startswith(f"0x{index:04X}:{subindex:02X} "), where


def test_the_dbc_scaling_comments_are_the_description_s_factor_group() -> None:
    db = _db()
    for node_id, axis in AXES.items():
        feedback = db.get_message_by_name(f"TPDO1_N{node_id}")
        position = feedback.get_signal_by_name("PositionActual")
        metres = f"{axis.scaling.metres_per_increment:g} m of travel per inc"
        assert position.comment is not None and metres in position.comment
        torque = feedback.get_signal_by_name("TorqueActual")
        assert torque.comment is not None
        assert f"rated {axis.scaling.rated_torque_nm:g} N*m" in torque.comment
