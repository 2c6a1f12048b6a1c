"""FrameCodec against cantools, over every frame and the full range of every signal."""

from __future__ import annotations

import math
import re
from pathlib import Path
from types import SimpleNamespace
from typing import Literal, cast

import cantools
import pytest
from cantools.database.can import Database, Message, Signal
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import DBC_PATH, CodecError, ContractError, FrameCodec, Number, load_contract
from dbc.cia301 import MAX_NODE_ID, FunctionCode, cob_id

DBC_FILE = Path(__file__).resolve().parents[1] / "dbc" / "broach.dbc"

# Layouts the project DBC does not use, so the bit path and the cantools
# conversion rules are covered too: big-endian, odd widths, offsets, integer
# scaling, floats, unbounded signals, gaps, a choice outside [min, max].
ODD_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 256 MIXED: 8 A
 SG_ Motorola12 : 7|12@0+ (1,0) [0|4095] "" B
 SG_ Intel4 : 8|4@1- (1,0) [-8|7] "" B
 SG_ Offset10 : 16|10@1+ (0.5,-100) [-100|411.5] "deg" B
 SG_ IntScale : 26|9@1- (2,3) [-509|513] "x" B
 SG_ MotorolaSigned : 47|16@0- (0.25,0) [0|0] "A" B
 SG_ Narrow : 56|8@1+ (1,0) [10|20] "" B
BO_ 257 FLOATS: 8 A
 SG_ F32 : 0|32@1- (1,0) [0|0] "" B
 SG_ F32Scaled : 32|32@1- (0.5,1) [0|0] "" B
BO_ 258 BEFLOAT: 8 A
 SG_ D64 : 7|64@0- (1,0) [0|0] "" B
BO_ 259 GAPPED: 8 A
 SG_ First : 8|16@1+ (1,0) [0|65535] "" B
 SG_ Last : 48|8@1+ (1,0) [0|255] "" B
BO_ 260 EMPTY8: 8 A
BO_ 261 INT64: 8 A
 SG_ Big : 0|64@1- (1,0) [0|0] "" B
SIG_VALTYPE_ 257 F32 : 1;
SIG_VALTYPE_ 257 F32Scaled : 1;
SIG_VALTYPE_ 258 D64 : 2;
VAL_ 256 Narrow 0 "off" 255 "invalid" ;
"""

MUX_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 300 MUXED: 8 A
 SG_ Selector M : 0|8@1+ (1,0) [0|255] "" B
 SG_ Value m1 : 8|16@1+ (1,0) [0|65535] "" B
"""


def _load_odd() -> Database:
    db = cantools.database.load_string(ODD_DBC, database_format="dbc")
    assert isinstance(db, Database)
    return db


PROJECT_DB = load_contract().db
ODD_DB = _load_odd()
MESSAGES = [*PROJECT_DB.messages, *ODD_DB.messages]
MESSAGE_IDS = [message.name for message in MESSAGES]


def _raw_limits(signal: Signal) -> tuple[int, int]:
    """The raw range of a signal: its bit range, narrowed by [minimum, maximum]."""
    half = 1 << (signal.length - 1)
    low, high = (-half, half - 1) if signal.is_signed else (0, 2 * half - 1)
    if signal.minimum is not None:
        low = max(low, math.ceil((signal.minimum - signal.offset) / signal.scale - 1e-9))
    if signal.maximum is not None:
        high = min(high, math.floor((signal.maximum - signal.offset) / signal.scale + 1e-9))
    return low, high


def _raw_values(signal: Signal) -> st.SearchStrategy[Number]:
    """Every raw value a signal can carry; for floats, every finite float of its width."""
    if signal.is_float:
        width = cast(Literal[16, 32, 64], signal.length)
        return st.floats(width=width, allow_nan=False, allow_infinity=False)
    low, high = _raw_limits(signal)
    in_range = st.integers(low, high)
    choices = [raw for raw in (signal.choices or {}) if not low <= raw <= high]
    return st.one_of(in_range, st.sampled_from(choices)) if choices else in_range


def _number(value: object) -> Number:
    assert isinstance(value, int | float), value
    return value


def _physical(signal: Signal, raw: Number) -> Number:
    return _number(signal.conversion.raw_to_scaled(raw, decode_choices=False))


def _cantools_decode(message: Message, data: bytes) -> tuple[Number, ...]:
    decoded = message.decode(data, decode_choices=False)
    assert isinstance(decoded, dict)
    return tuple(_number(decoded[name]) for name in FrameCodec(message).signal_names)


def _same(a: tuple[Number, ...], b: tuple[Number, ...]) -> bool:
    """Equal value for value and type; NaN equals NaN."""
    return len(a) == len(b) and all(
        type(x) is type(y) and (x == y or (x != x and y != y)) for x, y in zip(a, b, strict=True)
    )


def _message(name: str) -> Message:
    return next(message for message in MESSAGES if message.name == name)


def test_project_dbc_is_the_package_dbc() -> None:
    assert DBC_FILE == DBC_PATH
    assert len(PROJECT_DB.messages) == len(load_contract().codecs)


@pytest.mark.parametrize("name", MESSAGE_IDS)
@settings(deadline=None)  # wall time per example depends on the host's load
@given(data=st.data())
def test_encode_decode_match_cantools_over_full_range(name: str, data: st.DataObject) -> None:
    message = _message(name)
    codec = FrameCodec(message)
    signals = {signal.name: signal for signal in message.signals}
    raws = [data.draw(_raw_values(signals[n]), label=n) for n in codec.signal_names]
    values = [_physical(signals[n], raw) for n, raw in zip(codec.signal_names, raws, strict=True)]
    expected = message.encode(dict(zip(codec.signal_names, values, strict=True)))
    encoded = codec.encode(values)
    assert encoded == expected
    decoded = codec.decode(encoded)
    assert _same(decoded, _cantools_decode(message, expected))
    if not any(signal.is_float for signal in message.signals):
        assert _same(decoded, tuple(values))  # round trip


@pytest.mark.parametrize("name", MESSAGE_IDS)
@settings(deadline=None)  # wall time per example depends on the host's load
@given(data=st.data())
def test_off_grid_values_round_like_cantools(name: str, data: st.DataObject) -> None:
    message = _message(name)
    codec = FrameCodec(message)
    signals = {signal.name: signal for signal in message.signals}
    values: list[Number] = []
    for signal_name in codec.signal_names:
        signal = signals[signal_name]
        if signal.is_float:
            values.append(_physical(signal, data.draw(_raw_values(signal), label=signal_name)))
            continue
        low, high = sorted(_physical(signal, raw) for raw in _raw_limits(signal))
        low_f, high_f = float(low), float(high)
        if low_f < low:  # float(2**63 - 1) rounds up: stay inside the raw range
            low_f = math.nextafter(low_f, math.inf)
        if high_f > high:
            high_f = math.nextafter(high_f, -math.inf)
        values.append(data.draw(st.floats(low_f, high_f), label=signal_name))
    assert codec.encode(values) == message.encode(
        dict(zip(codec.signal_names, values, strict=True))
    )


@pytest.mark.parametrize("name", MESSAGE_IDS)
@settings(deadline=None)  # wall time per example depends on the host's load
@given(data=st.data())
def test_random_bytes_decode_like_cantools(name: str, data: st.DataObject) -> None:
    message = _message(name)
    codec = FrameCodec(message)
    payload = data.draw(st.binary(min_size=message.length, max_size=message.length + 2))
    decoded = codec.decode(payload)
    assert _same(decoded, _cantools_decode(message, payload))
    assert _same(decoded, tuple(codec.decode_dict(bytearray(payload)).values()))
    target = SimpleNamespace()
    codec.decode_into(target, bytearray(payload))
    assert tuple(vars(target)) == codec.field_names
    assert _same(tuple(vars(target).values()), decoded)
    try:  # decoded bytes may hold values outside [minimum, maximum]
        expected: bytes | None = message.encode(dict(zip(codec.signal_names, decoded, strict=True)))
    except cantools.database.EncodeError:
        expected = None
    if expected is None:
        with pytest.raises(CodecError, match=f"frame {name}: signal "):
            codec.encode(decoded)
    else:
        assert codec.encode(decoded) == expected


@pytest.mark.parametrize("name", MESSAGE_IDS)
@settings(deadline=None)  # wall time per example depends on the host's load
@given(data=st.data())
def test_out_of_range_values_raise_naming_frame_and_signal(name: str, data: st.DataObject) -> None:
    message = _message(name)
    codec = FrameCodec(message)
    bounded = [s for s in message.signals if s.minimum is not None and not s.choices]
    if not bounded:
        return
    signal = data.draw(st.sampled_from(bounded))
    assert signal.minimum is not None and signal.maximum is not None
    margin = abs(signal.scale) * data.draw(st.floats(1e-3, 1e6))
    bad = data.draw(st.sampled_from([signal.minimum - margin, signal.maximum + margin]))
    values = {
        s.name: _physical(s, max(_raw_limits(s)[0], 0) if not s.is_float else 0.0)
        for s in message.signals
    }
    values[signal.name] = bad
    with pytest.raises(cantools.database.EncodeError):
        message.encode(values)
    with pytest.raises(CodecError, match=rf"frame {name}: signal {signal.name} = "):
        codec.encode_dict(values)


@pytest.mark.parametrize(
    ("name", "values"),
    [
        ("RPDO1_N1", (0.5, 2.5)),
        ("RPDO1_N1", (1.5, -2.5)),
        ("RPDO1_N1", (65535.4, -32768.4)),
        ("RPDO1_N1", (65535.5, 32767.5)),
        ("RPDO1_N1", (-0.5, 0.0)),
        ("CTRL_ASMPID", (0.005, 0.01, 0.5, 0.0000025)),
        ("CTRL_ASMPID", (-327.685, 1310.704, -32768.4, -0.163842)),
        ("CTRL_ASMPID", (-327.68, 1310.7, 32767, 0.163835)),
        ("CTRL_ASMPID", (327.67, 0.0, -32768, -0.16384)),
        ("CTRL_ASMPID", (-327.6800001, 1310.7000001, 32767.0000001, 0.1638350000001)),
        ("CTRL_STATUS", (2.5, 3.5, -0.00005, 0.125, 254.5)),
    ],
)
def test_ties_and_edges_round_like_cantools(name: str, values: tuple[float, ...]) -> None:
    codec, message = load_contract().codec(name), PROJECT_DB.get_message_by_name(name)
    try:
        expected: bytes | None = message.encode(dict(zip(codec.signal_names, values, strict=True)))
    except cantools.database.EncodeError:
        expected = None
    if expected is None:
        with pytest.raises(CodecError, match=f"frame {name}: signal "):
            codec.encode(values)
    else:
        assert codec.encode(values) == expected


def test_struct_path_covers_every_byte_aligned_frame() -> None:
    contract = load_contract()
    bit_path = {codec.name for codec in contract.codecs if codec.struct_format is None}
    assert bit_path == {"EMCY_N1", "EMCY_N2"}  # the 40-bit ManufacturerError
    assert contract.codec("TPDO1_N1").struct_format == "<Hih"
    assert contract.codec("CTRL_ASMPID").struct_format == "<hHhh"


def test_signal_names_are_sorted_by_start_bit() -> None:
    codec = load_contract().codec("TPDO3_N2")
    assert codec.signal_names == (
        "ErrorCode",
        "FollowingErrorActual",
        "ModesDisplay",
        "ThermalLoad",
    )
    assert (codec.frame_id, codec.length) == (cob_id(FunctionCode.TPDO3, 2), 8)


def test_scaled_decode_returns_float_and_identity_returns_int() -> None:
    contract = load_contract()
    status = contract.codec("CTRL_STATUS").decode_dict(bytes([5, 2, 0, 0x10, 0x27, 0x40, 0x1F, 3]))
    assert status == {
        "CycleStep": 5,
        "CycleCount": 2,
        "TrackingError": pytest.approx(1.0),
        "CuttingForceEstimate": pytest.approx(80.0),
        "MachineFlags": 3,
    }
    assert isinstance(status["CycleStep"], int)
    assert isinstance(status["TrackingError"], float)


def test_wrong_value_count_names_frame_and_signals() -> None:
    codec = load_contract().codec("TPDO1_N1")
    with pytest.raises(CodecError, match=r"frame TPDO1_N1: expected 3 values .*got 2"):
        codec.encode([1, 2])
    with pytest.raises(CodecError, match=r"TPDO1_N1.*got 4"):
        codec.encode([1, 2, 3, 4])


def test_raw_overflow_and_non_numbers_name_the_signal() -> None:
    contract = load_contract()
    with pytest.raises(CodecError, match=r"frame TPDO1_N1: signal PositionActual = 2147483648"):
        contract.codec("TPDO1_N1").encode([0, 2**31, 0])
    with pytest.raises(CodecError, match=r"frame EMCY_N2: signal ManufacturerError = "):
        contract.codec("EMCY_N2").encode([0, 0, 2**40])
    with pytest.raises(CodecError, match=r"frame RPDO1_N1: signal TargetTorque = 'x' is a str"):
        contract.codec("RPDO1_N1").encode([0, "x"])  # type: ignore[list-item]
    with pytest.raises(CodecError, match=r"frame RPDO1_N1: signal TargetTorque = nan"):
        contract.codec("RPDO1_N1").encode([0, math.nan])
    with pytest.raises(CodecError, match=r"frame CTRL_ASMPID: signal GainKD = inf"):
        contract.codec("CTRL_ASMPID").encode([0, 0, 0, math.inf])


def test_short_data_names_frame_and_lengths() -> None:
    contract = load_contract()
    for name in ("TPDO1_N1", "EMCY_N1"):
        with pytest.raises(CodecError, match=rf"frame {name}: 7 data bytes, expected 8"):
            contract.codec(name).decode(bytes(7))
        target = SimpleNamespace()
        with pytest.raises(CodecError, match=rf"frame {name}: 7 data bytes, expected 8"):
            contract.codec(name).decode_into(target, bytes(7))
        assert not vars(target)  # nothing stored from a frame cut short
    for message in ODD_DB.messages:  # the bit path
        codec = FrameCodec(message)
        short = codec.length - 1
        with pytest.raises(CodecError, match=rf"frame {codec.name}: {short} data bytes"):
            codec.decode_into(SimpleNamespace(), bytes(short))


def test_encode_dict_rejects_missing_and_unknown_signals() -> None:
    codec = load_contract().codec("RPDO2_N2")
    assert codec.encode_dict({"Controlword": 0x0F, "TargetPosition": -5}) == bytes.fromhex(
        "0f00fbffffff"
    )
    with pytest.raises(CodecError, match=r"frame RPDO2_N2: missing signals \['TargetPosition'\]"):
        codec.encode_dict({"Controlword": 0x0F})
    with pytest.raises(CodecError, match=r"frame RPDO2_N2: .*unknown signals \['Bogus'\]"):
        codec.encode_dict({"Controlword": 0x0F, "TargetPosition": 0, "Bogus": 1})


def test_choice_outside_range_encodes_like_cantools() -> None:
    message = ODD_DB.get_message_by_name("MIXED")
    codec = FrameCodec(message)
    values = dict.fromkeys(codec.signal_names, 0) | {"Offset10": 0.0, "IntScale": 3}
    values["Narrow"] = 255  # outside [10, 20] but in the value table
    assert codec.encode_dict(values) == message.encode(values)
    values["Narrow"] = 21
    with pytest.raises(CodecError, match=r"frame MIXED: signal Narrow = 21 is outside \[10, 20\]"):
        codec.encode_dict(values)


def test_multiplexed_frames_are_rejected_by_name() -> None:
    db = cantools.database.load_string(MUX_DBC, database_format="dbc")
    assert isinstance(db, Database)
    with pytest.raises(CodecError, match="frame MUXED"):
        FrameCodec(db.get_message_by_name("MUXED"))
    assert issubclass(CodecError, ContractError)
    assert issubclass(ContractError, ValueError)


def test_contract_lookups() -> None:
    contract = load_contract()
    assert load_contract() is contract
    assert load_contract(DBC_FILE) is contract
    assert contract.pdo("RPDO2", 2) is contract.codec("RPDO2_N2")
    heartbeat_ctrl = cob_id(FunctionCode.HEARTBEAT, MAX_NODE_ID)
    assert contract.codec_for_id(heartbeat_ctrl) is contract.codec("HEARTBEAT_CTRL")
    assert contract.codec_for_id(0x123) is None
    assert contract.cycle_time_ms("TPDO3_N1") == 100
    assert contract.cycle_time_ms("RPDO4_N1") == 0  # event-driven
    assert not contract.has("RPDO1_N2")  # the lift's command is its RPDO2
    assert contract.transmission_type("RPDO4_N1") == 255
    assert contract.transmission_type("SYNC") is None
    assert contract.pdo_mapping("RPDO4_N1") == (0x60FE0120,)
    assert contract.pdo_mapping("SDO_RX_N1") == ()


def test_contract_errors_name_the_frame_or_file(tmp_path: Path) -> None:
    contract = load_contract()
    with pytest.raises(ContractError, match="no frame named 'TPDO9_N1'"):
        contract.codec("TPDO9_N1")
    with pytest.raises(ContractError, match="no frame named 'TPDO1_N3'"):
        contract.pdo("TPDO1", 3)
    with pytest.raises(ContractError, match="unknown frame kind 'PDO1'"):
        contract.pdo("PDO1", 1)
    with pytest.raises(ContractError, match="no frame named 'NOPE'"):
        contract.cycle_time_ms("NOPE")
    missing = tmp_path / "missing.dbc"
    with pytest.raises(ContractError, match=f"cannot read DBC file {re.escape(str(missing))}"):
        load_contract(missing)
    broken = tmp_path / "broken.dbc"
    broken.write_text('VERSION ""\nBO_ 1 X: 1 A\n SG_ a : 0|16@1+ (1,0) [0|0] "" A\n')
    with pytest.raises(ContractError, match=f"cannot parse DBC file {re.escape(str(broken))}"):
        load_contract(broken)
    muxed = tmp_path / "muxed.dbc"
    muxed.write_text(MUX_DBC)
    with pytest.raises(ContractError, match=f"{re.escape(str(muxed))}: frame MUXED"):
        load_contract(muxed)


def test_decode_names_every_value_after_its_signal() -> None:
    contract = load_contract()
    codec = contract.codec("TPDO1_N1")
    data = codec.encode((0x0637, -123_456, 500))
    frame = codec.decode(data)
    assert frame == (0x0637, -123_456, 500)  # still the tuple of values, in signal order
    assert (frame.statusword, frame.position_actual, frame.torque_actual) == (
        0x0637, -123_456, 500)
    assert type(frame)._fields == codec.field_names
    target = SimpleNamespace()
    codec.decode_into(target, data)
    assert vars(target) == frame._asdict()
    status = contract.codec("CTRL_STATUS")
    decoded = status.decode(status.encode((5, 2, 0.0125, 80.5, 0)))
    assert (decoded.cycle_step, decoded.tracking_error, decoded.cutting_force_estimate) == (
        5, pytest.approx(0.0125), pytest.approx(80.5))
    with pytest.raises(CodecError, match="frame TPDO1_N1: 2 data bytes, expected 8"):
        codec.decode_into(target, data[:2])
