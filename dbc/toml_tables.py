"""Frozen dataclasses from TOML tables and back, checked key by key.

Shared by the machine description (:mod:`dbc.machine`) and the firmware configuration
(``controller_fw.config_file``). A nested dataclass is a table, a tuple of dataclasses an
array of tables, a tuple of numbers an array; ``"none"`` stands for None (TOML has no null);
integers are accepted for floats. Every key may be left out and keeps its default; a table
overrides only the keys it names.

Whatever is wrong is refused with the reader's error class, naming the full dotted key: an
unknown key (with the closest valid one), a wrong type, or a value the dataclass itself refuses
(its own ``__post_init__`` check, re-addressed to the key). The mapping introspects the
dataclasses (``dataclasses.fields`` and their type hints), so a field added to a dataclass is
read, written and documented without touching this module.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import re
import types
from collections.abc import Callable, Mapping
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

T = TypeVar("T")

NONE_TOKEN = "none"
"""The string that stands for None in a file."""

Describe = Callable[[type[Any], str], str | None]
"""Returns the description of a field (class, field name), for comments in a dump."""

_FIELDS_CACHE: dict[Any, dict[str, dataclasses.Field[Any]]] = {}
_HINTS_CACHE: dict[Any, dict[str, Any]] = {}
_TOKEN = re.compile(r"[A-Za-z_][\w.]*")
_INDEXED = re.compile(r"\[\d+\]$")


def dataclass_fields(cls: Any) -> dict[str, dataclasses.Field[Any]]:
    """The init fields of dataclass ``cls`` by name (cached), but those whose metadata says
    ``{"toml": False}`` (set in code, never read from or written to a file)."""
    found = _FIELDS_CACHE.get(cls)
    if found is None:
        if not (dataclasses.is_dataclass(cls) and isinstance(cls, type)):
            raise TypeError(f"{cls!r} is not a dataclass")
        found = _FIELDS_CACHE[cls] = {f.name: f for f in dataclasses.fields(cls)
                                       if f.init and f.metadata.get("toml", True)}
    return found


def type_hints(cls: Any) -> dict[str, Any]:
    """The resolved type hints of ``cls`` (cached)."""
    found = _HINTS_CACHE.get(cls)
    if found is None:
        found = _HINTS_CACHE[cls] = get_type_hints(cls)
    return found


class TomlTables:
    """Reads and writes the dataclasses of one file format.

    Args:
        error: the exception raised for anything wrong in a file.
        refusals: exceptions a dataclass's own checks raise; re-raised as ``error`` with the key.
        hex_keys: integer keys that :meth:`dump` writes in hexadecimal (any form is read).
    """

    def __init__(self, error: type[Exception], refusals: tuple[type[Exception], ...],
                 hex_keys: frozenset[str] = frozenset()) -> None:
        self.error = error
        self.refusals = refusals
        self.hex_keys = hex_keys

    # ------------------------------------------------------------------------------ loading
    def build(self, cls: type[T], table: Mapping[str, Any], path: str = "",
              base: T | None = None) -> T:
        """Build dataclass ``cls`` from a table, key by key, over ``base`` (or the defaults).

        Args:
            cls: the dataclass to build.
            table: values by field name, as TOML gives them.
            path: the dotted key of the table, for messages (``""`` at the top).
            base: the instance whose values the table overrides; None builds from the class's
                own defaults (then every field without a default must be given).
        """
        if not isinstance(table, Mapping):
            raise self.error(f"{path or 'the file'}: expected a table, got {_describe(table)}")
        fields = dataclass_fields(cls)
        hints = type_hints(cls)
        for key in table:
            if key not in fields:
                raise self.error(_unknown_key(path, key, fields))
        values: dict[str, Any] = {}
        for name, field in fields.items():
            key = _join(path, name)
            if name in table:
                current = getattr(base, name) if base is not None else _default(field)
                values[name] = self._convert(hints[name], table[name], key, current)
            elif base is None and _default(field) is dataclasses.MISSING:
                raise self.error(f"{key}: missing (this key has no default)")
        try:
            if base is not None:
                return dataclasses.replace(base, **values)  # type: ignore[type-var]
            return cls(**values)
        except self.refusals as exc:
            raise self.error(_locate(cls, path, str(exc))) from exc

    def _convert(self, hint: Any, value: Any, key: str, current: Any) -> Any:
        """``value`` from TOML as a value of type ``hint`` (``current``: what it overrides)."""
        origin, args = get_origin(hint), get_args(hint)
        if origin is Union or origin is types.UnionType:
            if value == NONE_TOKEN and type(None) in args:
                return None
            mismatch = f"{key}: expected {toml_kind(hint)}, got {_describe(value)}"
            for option in (arg for arg in args if arg is not type(None)):
                try:
                    return self._convert(option, value, key, current)
                except self.error as exc:
                    if not str(exc).startswith(f"{key}: expected "):
                        raise  # a problem inside a table or array, already addressed
            raise self.error(mismatch)
        if hint is Any:
            return value
        if dataclasses.is_dataclass(hint) and isinstance(hint, type):
            if not isinstance(value, Mapping):
                raise self.error(f"{key}: expected a table, got {_describe(value)}")
            return self.build(hint, value, key, current if isinstance(current, hint) else None)
        if origin is tuple:
            return self._convert_tuple(hint, args, value, key)
        if origin is Literal:
            if value not in args:
                raise self.error(f"{key}: must be one of {', '.join(map(repr, args))}, "
                                 f"got {_describe(value)}")
            return value
        if hint is bool:
            ok = isinstance(value, bool)
        elif hint is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif hint is float:
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            value = float(value) if ok else value
        elif hint is str:
            ok = isinstance(value, str)
        else:
            raise TypeError(f"{key}: fields of type {hint!r} cannot be read from TOML")
        if not ok:
            raise self.error(f"{key}: expected {toml_kind(hint)}, got {_describe(value)}")
        return value

    def _convert_tuple(self, hint: Any, args: tuple[Any, ...], value: Any,
                       key: str) -> tuple[Any, ...]:
        if not isinstance(value, list | tuple):
            raise self.error(f"{key}: expected {toml_kind(hint)}, got {_describe(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            element_types = [args[0]] * len(value)
        elif len(value) != len(args):
            raise self.error(f"{key}: expected {toml_kind(hint)}, got an array of {len(value)}")
        else:
            element_types = list(args)
        return tuple(self._convert(element, item, f"{key}[{index}]", None)
                     for index, (element, item) in enumerate(zip(element_types, value,
                                                                 strict=True)))

    # ------------------------------------------------------------------------------ dumping
    def dump(self, obj: Any, describe: Describe | None = None) -> str:
        """``obj`` as TOML text that :meth:`build` reads back equal.

        Args:
            obj: the dataclass instance to write.
            describe: optional source of a comment line above each key.
        """
        lines: list[str] = []
        self._dump_table(obj, "", lines, describe, header="")
        return "\n".join(lines).strip("\n") + "\n"

    def _dump_table(self, obj: Any, path: str, lines: list[str], describe: Describe | None,
                    header: str) -> None:
        cls = type(obj)
        scalars: list[tuple[str, Any]] = []
        tables: list[tuple[str, Any]] = []
        arrays: list[tuple[str, tuple[Any, ...]]] = []
        for name in dataclass_fields(cls):
            value = getattr(obj, name)
            if dataclasses.is_dataclass(value):
                tables.append((name, value))
            elif isinstance(value, tuple) and value and all(
                    dataclasses.is_dataclass(item) for item in value):
                arrays.append((name, value))
            else:
                scalars.append((name, value))
        if header and (scalars or header.startswith("[[")):
            lines.extend(["", header])
        for name, value in scalars:
            note = describe(cls, name) if describe else None
            if note:
                lines.extend(f"# {line}".rstrip() for line in note.splitlines())
            lines.append(f"{name} = {self.format_value(value, name)}")
        for name, value in tables:
            key = _join(path, name)
            self._dump_table(value, key, lines, describe, header=f"[{key}]")
        for name, items in arrays:
            key = _join(path, name)
            for item in items:
                self._dump_table(item, key, lines, describe, header=f"[[{key}]]")

    def format_value(self, value: Any, name: str = "") -> str:
        """One value in TOML syntax; integers of ``hex_keys`` fields in hexadecimal."""
        if value is None:
            return f'"{NONE_TOKEN}"'
        if isinstance(value, bool):
            return "true" if value else "false"
        if isinstance(value, int):
            if name in self.hex_keys and value >= 0:
                return f"0x{value:04X}" if value <= 0xFFFF else f"0x{value:08X}"
            return str(value)
        if isinstance(value, float):
            return repr(value)  # shortest round trip; inf, -inf and nan are TOML too
        if isinstance(value, str):
            return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
        if isinstance(value, tuple | list):
            return "[" + ", ".join(self.format_value(item, name) for item in value) + "]"
        raise TypeError(f"{name}: a {type(value).__name__} cannot be written as TOML")


def toml_kind(hint: Any) -> str:
    """What a value of type ``hint`` looks like in the file, for messages and docs."""
    origin, args = get_origin(hint), get_args(hint)
    if origin is Union or origin is types.UnionType:
        kinds = [toml_kind(arg) for arg in args if arg is not type(None)]
        if type(None) in args:
            kinds.append(f'"{NONE_TOKEN}"')
        return " or ".join(kinds)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            if dataclasses.is_dataclass(args[0]):
                return "an array of tables"
            return f"an array of {_plural(args[0])}"
        return f"an array of {len(args)} {_plural(args[0])}"
    if origin is Literal:
        return "one of " + ", ".join(map(repr, args))
    if dataclasses.is_dataclass(hint):
        return "a table"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}.get(
        hint, repr(hint))


def _plural(hint: Any) -> str:
    return toml_kind(hint).removeprefix("an ").removeprefix("a ") + "s"


def _default(field: dataclasses.Field[Any]) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return dataclasses.MISSING


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _unknown_key(path: str, key: str, fields: Mapping[str, Any]) -> str:
    message = f"unknown key '{_join(path, key)}'"
    close = difflib.get_close_matches(key, list(fields), n=1, cutoff=0.6)
    if close:
        message += f" (did you mean '{_join(path, close[0])}'?)"
    return message


def _describe(value: Any) -> str:
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, int):
        return f"the integer {value}"
    if isinstance(value, float):
        return f"the number {value!r}"
    if isinstance(value, str):
        return f"the string {json.dumps(value, ensure_ascii=False)}"
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list | tuple):
        return "an array"
    return f"a {type(value).__name__}"


def _locate(cls: type[Any], path: str, message: str) -> str:
    """Address a check's message to the dotted key of the field it is about.

    A message starting with a (possibly prefixed) field name, such as ``asmpid.gamma_p must
    be >= 0``, becomes ``<path>.gamma_p: must be >= 0``; otherwise the first field name in
    the message is the key; otherwise the table itself.
    """
    first, _, rest = message.partition(" ")
    parts = first.rstrip(":").split(".")
    for start in range(len(parts)):
        resolved = _resolve(cls, parts[start:])
        if resolved == parts[start:] and rest:
            return f"{_join(path, '.'.join(resolved))}: {rest.strip()}"
    names = dataclass_fields(cls)
    for word in _TOKEN.findall(message):
        head = word.split(".")[0]
        if head in names:
            return f"{_join(path, head)}: {message}"
    return f"{path}: {message}" if path else message


def _resolve(cls: type[Any], parts: list[str]) -> list[str]:
    """The longest prefix of ``parts`` that names nested fields of ``cls`` (an element of an
    array of tables written ``name[index]``)."""
    resolved: list[str] = []
    current: Any = cls
    for part in parts:
        name = _INDEXED.sub("", part)
        if not (dataclasses.is_dataclass(current) and name in dataclass_fields(current)):
            break
        resolved.append(part)
        hint = type_hints(current)[name]
        current = next((arg for arg in get_args(hint) if dataclasses.is_dataclass(arg)), hint)
    return resolved
