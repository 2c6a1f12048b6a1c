"""Hot-path frame codec compiled once from a cantools message.

A `FrameCodec` converts between data bytes and physical values with cantools'
rounding, range checks and int/float result types, at a fraction of the cost.
`decode` returns a NamedTuple per frame whose fields are the signal names in
snake case (`PositionActual` -> `position_actual`), so callers read values by
name at the cost of a tuple; `decode_into` stores them as attributes of an
object instead. Each frame gets one generated straight-line encoder and decoder:

* struct path: every signal is little-endian, byte-aligned and 8/16/32/64 bits
  wide, so one precompiled `struct.Struct` packs the whole frame;
* bit path: anything else (a 40-bit field, big-endian signals): a precomputed
  shift and mask per signal over `int.from_bytes`.

Input the generated encoder cannot take goes to a checked reference path, which
encodes it if cantools would (a value outside [minimum, maximum] whose raw value
is in the value table) or raises `CodecError` naming the frame and the signal.
Multiplexed and container messages are not supported.
"""

from __future__ import annotations

import keyword
import math
import re
import struct
from collections import namedtuple
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeAlias, cast

from cantools.database.can import Message, Signal

from dbc.errors import CodecError

__all__ = ["FrameCodec", "Number", "snake_case"]

Number: TypeAlias = int | float
Encoder: TypeAlias = Callable[[Sequence[Number]], bytes]
Decoder: TypeAlias = Callable[[bytes | bytearray], Any]
DecoderInto: TypeAlias = Callable[[object, bytes | bytearray], None]
_WORDS = re.compile(r"(?<=[a-z0-9])(?=[A-Z])|(?<=[A-Z])(?=[A-Z][a-z])")


def snake_case(name: str) -> str:
    """``PositionActual`` -> ``position_actual``, ``GainKP`` -> ``gain_kp``."""
    return _WORDS.sub("_", name).lower()

_INT_CODES = {8: "b", 16: "h", 32: "i", 64: "q"}
_FLOAT_CODES = {16: "e", 32: "f", 64: "d"}
_RANGE_TOLERANCE = 1e-6  # cantools accepts values this many scales outside [min, max]
_ENCODE_ERRORS = (TypeError, ValueError, OverflowError, struct.error)


@dataclass(frozen=True, slots=True)
class _SignalSpec:
    """Everything the codec needs to know about one signal, computed once."""

    name: str
    unit: str
    length_bits: int
    is_signed: bool
    is_float: bool
    is_big_endian: bool
    shift_bits: int  # LSB position in the little- or big-endian payload integer
    scale: Number  # as cantools' conversion stores it: int for integer scalings
    offset: Number
    is_identity: bool  # the raw value is the physical value
    is_integer_scaling: bool  # integer scale and offset, so results stay int
    minimum: Number | None
    maximum: Number | None
    lower_bound: float  # minimum minus cantools' tolerance, or -inf
    upper_bound: float
    choices: frozenset[int]
    raw_min: int
    raw_max: int

    @classmethod
    def from_signal(cls, signal: Signal, frame_length_bytes: int) -> _SignalSpec:
        conversion = signal.conversion
        scale, offset, is_float = conversion.scale, conversion.offset, conversion.is_float
        is_identity = scale == 1 and offset == 0
        is_integer_scaling = not (is_identity or is_float) and all(
            isinstance(x, int) or x.is_integer() for x in (scale, offset)
        )
        if is_identity:
            scale, offset = 1, 0
        elif is_integer_scaling:
            scale, offset = int(scale), int(offset)
        tolerance = abs(scale) * _RANGE_TOLERANCE
        length = signal.length
        half = 1 << (length - 1)
        raw_min, raw_max = (-half, half - 1) if signal.is_signed else (0, 2 * half - 1)
        is_big_endian = signal.byte_order == "big_endian"
        shift_bits = signal.start
        if is_big_endian:
            msb_network_bit = 8 * (signal.start // 8) + 7 - signal.start % 8
            shift_bits = 8 * frame_length_bytes - msb_network_bit - length
        minimum, maximum = signal.minimum, signal.maximum
        return cls(
            name=signal.name,
            unit=signal.unit or "",
            length_bits=length,
            is_signed=signal.is_signed,
            is_float=is_float,
            is_big_endian=is_big_endian,
            shift_bits=shift_bits,
            scale=scale,
            offset=offset,
            is_identity=is_identity,
            is_integer_scaling=is_integer_scaling,
            minimum=minimum,
            maximum=maximum,
            lower_bound=-math.inf if minimum is None else minimum - tolerance,
            upper_bound=math.inf if maximum is None else maximum + tolerance,
            choices=frozenset(conversion.choices or ()),
            raw_min=raw_min,
            raw_max=raw_max,
        )

    @property
    def mask(self) -> int:
        return (1 << self.length_bits) - 1

    def to_raw(self, value: Number) -> Number:
        """Physical to raw value, rounded exactly as cantools rounds."""
        if self.is_identity:
            return value if self.is_float else round(value)
        if self.is_integer_scaling:
            raw: Number = value - self.offset
            quotient, remainder = divmod(raw, self.scale)
            return round(quotient if remainder == 0 else raw / self.scale)
        raw = (value - self.offset) / self.scale
        return raw if self.is_float else round(raw)

    def to_bits(self, raw: Number) -> int:
        """Raw value to the unsigned bit pattern stored in the frame."""
        if self.is_float:
            packed = struct.pack("<" + _FLOAT_CODES[self.length_bits], raw)
            return int.from_bytes(packed, "little")
        if not self.raw_min <= raw <= self.raw_max:
            raise OverflowError(f"raw value {raw} does not fit {self.length_bits} bits")
        return int(raw) & self.mask

    def from_bits(self, bits: int) -> Number:
        """Unsigned bit pattern to the raw value."""
        if self.is_float:
            data = bits.to_bytes(self.length_bits // 8, "little")
            value: float = struct.unpack("<" + _FLOAT_CODES[self.length_bits], data)[0]
            return value
        if self.is_signed and bits >> (self.length_bits - 1):
            return bits - (1 << self.length_bits)
        return bits

    @property
    def takes_raw_ints(self) -> bool:
        """Whether every int in the raw range passes [minimum, maximum] unchanged."""
        return (
            self.is_identity
            and not self.is_float
            and (self.minimum is None or self.minimum <= self.raw_min)
            and (self.maximum is None or self.maximum >= self.raw_max)
        )

    def struct_code(self) -> str | None:
        """The struct format character of this signal, or None if it has none."""
        code = (_FLOAT_CODES if self.is_float else _INT_CODES).get(self.length_bits)
        if code is None or self.is_big_endian or self.shift_bits % 8:
            return None
        return code if self.is_float or self.is_signed else code.upper()

    def checked_raw(self, frame_name: str, value: Number) -> Number:
        """Reference physical-to-raw conversion, with cantools' range rules."""
        where = f"frame {frame_name}: signal {self.name} = {value!r}"
        if not isinstance(value, int | float):
            raise CodecError(f"{where} is a {type(value).__name__}, not a number")
        try:
            raw = self.to_raw(value)
        except (ValueError, OverflowError):
            raise CodecError(f"{where} is not a finite number") from None
        outside = value < self.lower_bound or value > self.upper_bound  # NaN is not outside
        if outside and raw not in self.choices:
            unit = f" {self.unit}" if self.unit else ""
            raise CodecError(f"{where}{unit} is outside [{self.minimum}, {self.maximum}]")
        return raw


@dataclass(frozen=True, slots=True)
class _Layout:
    """A frame's signals and packing, with the checked reference encoder."""

    name: str
    length: int
    specs: tuple[_SignalSpec, ...]
    packer: struct.Struct | None  # None: bit path

    def encode_checked(self, values: Sequence[Number]) -> bytes:
        if len(values) != len(self.specs):
            names = ", ".join(spec.name for spec in self.specs)
            raise CodecError(
                f"frame {self.name}: expected {len(self.specs)} values ({names}), got {len(values)}"
            )
        raws = [spec.checked_raw(self.name, v) for spec, v in zip(self.specs, values, strict=True)]
        words = {False: 0, True: 0}  # keyed by is_big_endian
        for spec, raw in zip(self.specs, raws, strict=True):
            try:
                words[spec.is_big_endian] |= spec.to_bits(raw) << spec.shift_bits
            except (OverflowError, struct.error):
                kind = "float" if spec.is_float else "signed" if spec.is_signed else "unsigned"
                raise CodecError(
                    f"frame {self.name}: signal {spec.name} = {raw!r} (raw) does not fit "
                    f"its {spec.length_bits}-bit {kind} field"
                ) from None
        if self.packer is not None:
            return self.packer.pack(*raws)
        data = words[False].to_bytes(self.length, "little")
        big = int.from_bytes(data, "big") | words[True]
        return big.to_bytes(self.length, "big")

    def short_data(self, data: bytes | bytearray) -> CodecError:
        return CodecError(f"frame {self.name}: {len(data)} data bytes, expected {self.length}")


def _struct_format(specs: Sequence[_SignalSpec], length_bytes: int) -> str | None:
    """The struct format of the whole frame, or None if a signal needs the bit path."""
    parts = ["<"]
    position_bits = 0
    for spec in specs:
        code = spec.struct_code()
        if code is None:
            return None
        if spec.shift_bits > position_bits:
            parts.append(f"{(spec.shift_bits - position_bits) // 8}x")
        parts.append(code)
        position_bits = spec.shift_bits + spec.length_bits
    if 8 * length_bytes > position_bits:
        parts.append(f"{length_bytes - position_bits // 8}x")
    return "".join(parts)


def _raw_expression(i: int, spec: _SignalSpec) -> str:
    """Source of the physical-to-raw conversion of value `v{i}`."""
    if spec.is_integer_scaling:
        return f"_spec{i}.to_raw(v{i})"
    raw = f"v{i}" if spec.is_identity else f"(v{i} - _offset{i}) / _scale{i}"
    return raw if spec.is_float else f"round({raw})"


def _generate(layout: _Layout, fields: type[tuple[Any, ...]]
              ) -> tuple[Encoder, Decoder, Decoder, DecoderInto]:
    """Generates the frame's straight-line encode, decode (NamedTuple), decode to a plain
    tuple and decode-into functions."""
    specs = layout.specs
    namespace: dict[str, object] = {
        "_errors": _ENCODE_ERRORS,
        "_struct_error": struct.error,
        "_checked": layout.encode_checked,
        "_short": layout.short_data,
        "_from_bytes": int.from_bytes,
        "_new": tuple.__new__,
        "_fields": fields,
    }
    for i, spec in enumerate(specs):
        namespace[f"_spec{i}"] = spec
        namespace[f"_scale{i}"] = spec.scale
        namespace[f"_offset{i}"] = spec.offset
        namespace[f"_lo{i}"] = spec.lower_bound
        namespace[f"_hi{i}"] = spec.upper_bound
    values = "".join(f"v{i}, " for i in range(len(specs)))
    bounds = " and ".join(f"_lo{i} <= v{i} <= _hi{i}" for i in range(len(specs)))
    encode = ["def encode(values):", "    try:", f"        ({values}) = values"]
    if layout.packer is not None and specs and all(spec.takes_raw_ints for spec in specs):
        # ints need no rounding or range check here: struct rejects what does not fit
        types = "".join(f" is type(v{i})" for i in range(len(specs)))
        encode += [f"        if _int{types}:", f"            return _pack({values})"]
        namespace["_int"] = int
    encode.append(f"        if {bounds or 'True'}:")
    if layout.packer is None:
        encode += _bit_encode_body(specs, layout.length)
        decode = _bit_decode_source(specs, layout.length)
    else:
        namespace["_pack"] = layout.packer.pack
        namespace["_unpack_from"] = layout.packer.unpack_from
        converted = "".join(f"{_raw_expression(i, s)}, " for i, s in enumerate(specs))
        encode.append(f"            return _pack({converted})")
        decode = _struct_decode_source(specs)
    encode += ["    except _errors:", "        pass", "    return _checked(values)"]
    source = "\n".join(encode + decode + _decode_into_source(layout, fields)) + "\n"
    exec(compile(source, f"<FrameCodec {layout.name}>", "exec"), namespace)
    return (cast(Encoder, namespace["encode"]), cast(Decoder, namespace["decode"]),
            cast(Decoder, namespace["decode_raw"]), cast(DecoderInto, namespace["decode_into"]))


def _decode_into_source(layout: _Layout, fields: type[tuple[Any, ...]]) -> list[str]:
    """Source of `decode_into`: the raw values read as `decode_raw` reads them, each physical
    value (the same expression as in `decode`'s tuple) stored as its field, in one call."""
    specs = layout.specs
    names: tuple[str, ...] = getattr(fields, "_fields", ())
    if not names:
        return ["def decode_into(obj, data):", "    decode_raw(data)"]
    if layout.packer is None:
        read = _bit_raw_values(specs, layout.length)
    else:
        raws = "".join(f"r{i}, " for i in range(len(specs)))
        read = _struct_unpack(f"({raws}) = _unpack_from(data)")
    return ["def decode_into(obj, data):", *read, *(
        f"    obj.{name} = {_physical_value(i, spec)}"
        for i, (name, spec) in enumerate(zip(names, specs, strict=True)))]


def _physical_value(i: int, spec: _SignalSpec) -> str:
    """Source of the physical value of raw value `r{i}`, as cantools scales."""
    return f"r{i}" if spec.is_identity else f"r{i} * _scale{i} + _offset{i}"


def _physical_tuple(specs: Sequence[_SignalSpec]) -> str:
    """Source of the tuple of physical values from raw values `r{i}`, as cantools scales."""
    return "(" + "".join(f"{_physical_value(i, s)}, " for i, s in enumerate(specs)) + ")"


def _struct_decode_source(specs: Sequence[_SignalSpec]) -> list[str]:
    raws = "".join(f"r{i}, " for i in range(len(specs)))
    identity = all(spec.is_identity for spec in specs)
    lines = []
    for name, wrap in (("decode", "_new(_fields, {})"), ("decode_raw", "{}")):
        unpack = (f"return {wrap.format('_unpack_from(data)')}" if identity
                  else f"({raws}) = _unpack_from(data)")
        lines += [f"def {name}(data):", *_struct_unpack(unpack),
                  f"    return {wrap.format(_physical_tuple(specs))}"]
    return lines


def _struct_unpack(statement: str) -> list[str]:
    """Source that runs `statement` (one that unpacks `data`), a frame cut short raising."""
    return ["    try:", f"        {statement}", "    except _struct_error:",
            "        raise _short(data) from None"]


def _bit_encode_body(specs: Sequence[_SignalSpec], length: int) -> list[str]:
    """Source that converts `v{i}` to raw values and packs them by shift and mask."""
    lines = [f"            r{i} = {_raw_expression(i, s)}" for i, s in enumerate(specs)]
    fits = " and ".join(
        f"{s.raw_min} <= r{i} <= {s.raw_max}" for i, s in enumerate(specs) if not s.is_float
    )
    words: dict[bool, list[str]] = {False: [], True: []}
    for i, spec in enumerate(specs):
        bits = f"_spec{i}.to_bits(r{i})" if spec.is_float else f"(r{i} & {spec.mask})"
        words[spec.is_big_endian].append(f"({bits} << {spec.shift_bits})")
    lines.append(f"            if {fits or 'True'}:")
    lines.append(
        f"                data = ({' | '.join(words[False]) or '0'}).to_bytes({length}, 'little')"
    )
    if words[True]:
        big = " | ".join(words[True])
        lines.append(f"                big = _from_bytes(data, 'big') | {big}")
        lines.append(f"                data = big.to_bytes({length}, 'big')")
    lines.append("                return data")
    return lines


def _bit_decode_source(specs: Sequence[_SignalSpec], length: int) -> list[str]:
    """Source that extracts every raw value by shift and mask."""
    return (_bit_decode_function("decode", "_new(_fields, {})", specs, length)
            + _bit_decode_function("decode_raw", "{}", specs, length))


def _bit_decode_function(name: str, wrap: str, specs: Sequence[_SignalSpec],
                         length: int) -> list[str]:
    return [f"def {name}(data):", *_bit_raw_values(specs, length),
            f"    return {wrap.format(_physical_tuple(specs))}"]


def _bit_raw_values(specs: Sequence[_SignalSpec], length: int) -> list[str]:
    """Source that checks the length of `data` and extracts every raw value `r{i}`."""
    lines = [
        f"    if len(data) < {length}:",
        "        raise _short(data)",
        f"    little = _from_bytes(data[:{length}], 'little')",
    ]
    if any(spec.is_big_endian for spec in specs):
        lines.append(f"    big = _from_bytes(data[:{length}], 'big')")
    for i, spec in enumerate(specs):
        word = "big" if spec.is_big_endian else "little"
        lines.append(f"    r{i} = ({word} >> {spec.shift_bits}) & {spec.mask}")
        if spec.is_float:
            lines.append(f"    r{i} = _spec{i}.from_bits(r{i})")
        elif spec.is_signed:
            lines.append(f"    r{i} -= (r{i} >> {spec.length_bits - 1}) << {spec.length_bits}")
    return lines


class FrameCodec:
    """Encoder and decoder of one frame, precompiled from a cantools message.

    Attributes:
        name: Frame name in the DBC.
        frame_id: Arbitration ID.
        length: Data length in bytes.
        signal_names: Signal names sorted by DBC start bit: the order of the
            values taken by `encode` and returned by `decode`.
        field_names: The same in snake case: the fields of `decode`'s NamedTuple.
        fields: The NamedTuple class of the decoded frame.
        struct_format: The `struct` format of the struct path, or None when the
            frame takes the bit path.
        encode: `encode(values)`: the data bytes of physical values given in
            `signal_names` order. Raises CodecError: wrong number of values, a value
            that is not a number, or a value outside its signal's range.
        decode: `decode(data)`: the frame's NamedTuple (`fields`) of physical values;
            bytes beyond the frame length are ignored, as cantools does. Raises
            CodecError: fewer data bytes than the frame length.
        decode_into: `decode_into(target, data)`: each value stored as the attribute
            `field_names[i]` of `target` (an object that keeps the latest values,
            without a tuple). Raises CodecError as `decode`.
    """

    def __init__(self, message: Message) -> None:
        """Compiles the codec.

        Args:
            message: The cantools message to compile.

        Raises:
            CodecError: The message is multiplexed or a container.
        """
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        if message.is_multiplexed() or message.is_container:
            raise CodecError(f"frame {self.name}: multiplexed/container frames are not supported")
        ordered = sorted(message.signals, key=lambda signal: signal.start)
        specs = tuple(_SignalSpec.from_signal(signal, self.length) for signal in ordered)
        self.signal_names: tuple[str, ...] = tuple(spec.name for spec in specs)
        self.field_names: tuple[str, ...] = tuple(_field_name(n) for n in self.signal_names)
        if len(set(self.field_names)) != len(self.field_names):
            raise CodecError(f"frame {self.name}: signal names {self.signal_names} repeat in "
                             "snake case")
        fields: type[tuple[Any, ...]] = namedtuple(  # type: ignore[misc]
            _class_name(self.name), self.field_names)
        self.fields = fields
        self.struct_format: str | None = _struct_format(specs, self.length)
        packer = None if self.struct_format is None else struct.Struct(self.struct_format)
        self._encode, self._decode, self._decode_raw, self._decode_into = _generate(
            _Layout(self.name, self.length, specs, packer), self.fields)
        # The generated functions themselves, not methods around them: one call less per frame.
        self.encode: Encoder = self._encode
        self.decode: Decoder = self._decode
        self.decode_into: DecoderInto = self._decode_into

    def __repr__(self) -> str:
        return f"FrameCodec({self.name!r}, frame_id=0x{self.frame_id:X}, length={self.length})"

    def encode_dict(self, values: Mapping[str, Number]) -> bytes:
        """Encodes a mapping holding exactly this frame's signals.

        Raises:
            CodecError: A signal is missing or unknown, or `encode` failed.
        """
        missing = [name for name in self.signal_names if name not in values]
        if missing or len(values) != len(self.signal_names):
            unknown = sorted(set(values) - set(self.signal_names))
            raise CodecError(
                f"frame {self.name}: missing signals {missing}, unknown signals {unknown}"
            )
        return self._encode([values[name] for name in self.signal_names])

    def decode_dict(self, data: bytes | bytearray) -> dict[str, Number]:
        """Decodes data bytes into a signal-name-to-physical-value dict."""
        return dict(zip(self.signal_names, self._decode(data), strict=True))


def _field_name(signal: str) -> str:
    name = snake_case(signal)
    return f"{name}_" if keyword.iskeyword(name) or not name.isidentifier() else name


def _class_name(frame: str) -> str:
    words = re.split(r"[^0-9A-Za-z]+", frame)
    name = "".join(word[:1].upper() + word[1:].lower() for word in words if word)
    return name if name.isidentifier() else f"Frame{name}"
