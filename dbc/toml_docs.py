"""The reference of a TOML file format, generated from its dataclasses.

Descriptions come from each dataclass's ``Attributes:`` docstring section (or notes given for
classes without one); units from the field names' unit suffixes; ranges from a field's
``metadata["range"]`` or a table of ranges (the checks in each ``__post_init__``, in words).
Used for the firmware configuration (``docs/configuration.md``) and the machine description
(``docs/machine.md``).
"""

from __future__ import annotations

import dataclasses
import re
import textwrap
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Union, get_args, get_origin

from dbc.toml_tables import TomlTables, dataclass_fields, toml_kind, type_hints

UNIT_SUFFIXES: tuple[tuple[str, str], ...] = (
    ("_permille_per_mm_s2", "‰/(mm/s²)"), ("_permille_s_per_mm", "‰·s/mm"),
    ("_permille_per_mm_per_s", "‰/(mm·s)"), ("_permille_per_mm", "‰/mm"), ("_permille", "‰"),
    ("_mm_s2", "mm/s²"), ("_m_s2", "m/s²"), ("_m_s3", "m/s³"), ("_mm_s", "mm/s"),
    ("_m_s", "m/s"), ("_1_s", "1/s"), ("_cycles", "cycles"), ("_ns", "ns"), ("_ms", "ms"),
    ("_us", "µs"), ("_100us", "100 µs"), ("_bit_s", "bit/s"), ("_mnm", "mN·m"),
    ("_kgm2", "kg·m²"), ("_nm", "N·m"), ("_rpm", "rpm"), ("_um", "µm"), ("_hz", "Hz"),
    ("_kg", "kg"), ("_mm", "mm"), ("_m", "m"), ("_s", "s"),
)
"""Unit of a field from the end of its name, longest suffix first."""

_ATTRIBUTE = re.compile(r"^(\s*)(\w+)(?: \([^)]*\))?: (.*)$")


@dataclass(frozen=True)
class Reference:
    """How to document one file format.

    Attributes:
        root: the dataclass the file is.
        tables: its reader (for value formatting).
        notes: field descriptions by class name, for classes whose docstring has none.
        ranges: the range of each checked field, by class name.
        units: units of fields whose names carry none, by class name.
        begin: the marker line opening the generated block in the reference.
        end: the marker line closing it.
    """

    root: type[Any]
    tables: TomlTables
    begin: str
    end: str
    notes: Mapping[str, Mapping[str, str]] = field(default_factory=dict)
    ranges: Mapping[str, Mapping[str, str]] = field(default_factory=dict)
    units: Mapping[str, Mapping[str, str]] = field(default_factory=dict)

    def field_docs(self, cls: type[Any]) -> dict[str, str]:
        """Description of each field: the ``Attributes:`` section of the docstring, else the
        notes."""
        found: dict[str, str] = {}
        lines = (cls.__doc__ or "").splitlines()
        inside, indent, current = False, 0, ""
        for line in lines:
            if line.strip() == "Attributes:":
                inside, indent = True, len(line) - len(line.lstrip()) + 4
                continue
            if not inside:
                continue
            if line.strip() and len(line) - len(line.lstrip()) < indent:
                break
            match = _ATTRIBUTE.match(line)
            if match and len(match.group(1)) == indent:
                current = match.group(2)
                found[current] = match.group(3).strip()
            elif current and line.strip():
                found[current] += " " + line.strip()
        return {**self.notes.get(cls.__name__, {}), **found}

    def describe(self, cls: type[Any], name: str) -> str | None:
        """Description and range of one field, for an example file's comments."""
        text = self.field_docs(cls).get(name, "")
        limits = self.field_range(cls, name)
        text = f"{text} Range: {limits}." if limits else text
        return "\n".join(textwrap.wrap(text, 96)) if text else None

    def field_range(self, cls: type[Any], name: str) -> str:
        """The documented range of a field, or "" when any value of its type is accepted."""
        metadata = dataclass_fields(cls)[name].metadata
        if "range" in metadata:
            return str(metadata["range"])
        return self.ranges.get(cls.__name__, {}).get(name, "")

    def field_unit(self, cls: type[Any], name: str) -> str:
        """The unit of a field from the units table or its name's suffix, "" if it has none."""
        if name in self.units.get(cls.__name__, {}):
            return self.units[cls.__name__][name]
        return next((unit for suffix, unit in UNIT_SUFFIXES if name.endswith(suffix)), "")

    def classes(self) -> list[type[Any]]:
        """Every dataclass of the format, the root first."""
        found = [self.root]
        for _, cls, _ in self._sections(self.root, ""):
            if cls not in found:
                found.append(cls)
        return found

    def _sections(self, cls: type[Any], path: str) -> list[tuple[str, type[Any], str]]:
        """(TOML header, class, note) of every table below ``cls``, depth first."""
        out: list[tuple[str, type[Any], str]] = []
        for name in dataclass_fields(cls):
            hint = type_hints(cls)[name]
            inner = _dataclass_of(hint)
            if inner is None:
                continue
            key = f"{path}.{name}" if path else name
            origin = get_origin(hint)
            if origin is tuple:
                out.append((f"[[{key}]]", inner, "an array of tables, one table per entry; "
                            "giving it replaces the whole default list"))
                out += self._sections(inner, f"{key}[]")
            else:
                optional = origin is Union or origin is types.UnionType
                out.append((f"[{key}]", inner, f'or `{name} = "none"`' if optional else ""))
                out += self._sections(inner, key)
        return out

    def _table(self, cls: type[Any], default: Any) -> list[str]:
        rows = ["| Key | Type | Unit | Default | Range | Description |",
                "|---|---|---|---|---|---|"]
        docs = self.field_docs(cls)
        for name, spec in dataclass_fields(cls).items():
            hint = type_hints(cls)[name]
            inner = _dataclass_of(hint)
            if inner is not None and get_origin(hint) is not tuple and get_args(hint) == ():
                continue  # a plain sub-table: documented in its own section
            if default is not None:
                value_text = self._default_text(getattr(default, name), name)
            elif spec.default is not dataclasses.MISSING:
                value_text = self._default_text(spec.default, name)
            elif spec.default_factory is not dataclasses.MISSING:
                value_text = self._default_text(spec.default_factory(), name)
            else:
                value_text = "required"
            rows.append("| " + " | ".join([
                f"`{name}`", _cell(toml_kind(hint)), _cell(self.field_unit(cls, name)),
                _cell(value_text), _cell(self.field_range(cls, name)),
                _cell(docs.get(name, "")),
            ]) + " |")
        return rows

    def _default_text(self, value: Any, name: str) -> str:
        if dataclasses.is_dataclass(value):
            return "the table below"
        if isinstance(value, tuple) and value and dataclasses.is_dataclass(value[0]):
            return f"{len(value)} entries (see the example)"
        return f"`{self.tables.format_value(value, name)}`"

    def markdown(self, defaults: Any | None) -> str:
        """The generated reference: one table per TOML table, defaults of ``defaults`` (None:
        the classes' own defaults)."""
        sections = [("(top level)", self.root, ""), *self._sections(self.root, "")]
        lines = [self.begin, ""]
        for header, cls, note in sections:
            lines.append(f"### `{header}`" if header.startswith("[") else f"### {header}")
            lines.append("")
            lines.append(f"{cls.__name__} (`{cls.__module__}`){'; ' + note if note else ''}.")
            lines.append("")
            lines.extend(self._table(cls, _default_at(defaults, header)))
            lines.append("")
        lines.append(self.end)
        return "\n".join(lines)

    def render(self, existing: str, defaults: Any | None) -> str:
        """``existing`` with its generated block replaced (appended when it has none)."""
        block = self.markdown(defaults)
        if self.begin in existing and self.end in existing:
            head, _, rest = existing.partition(self.begin)
            _, _, tail = rest.partition(self.end)
            return head + block + tail
        return existing.rstrip("\n") + "\n\n" + block + "\n"


def _dataclass_of(hint: Any) -> type[Any] | None:
    """The dataclass a field holds (directly, optionally or as a tuple element)."""
    candidates = [hint, *get_args(hint)]
    return next((c for c in candidates if dataclasses.is_dataclass(c) and isinstance(c, type)),
                None)


def _cell(text: str) -> str:
    return text.replace("|", "\\|") if text else "—"


def _default_at(defaults: Any | None, header: str) -> Any:
    """The default instance a table header stands for, None inside arrays of tables."""
    if defaults is None:
        return None
    key = header.strip("[]")
    if header.startswith("[[") or "[]" in key or key == "(top level)":
        return defaults if key == "(top level)" else None
    value = defaults
    for part in key.split("."):
        value = getattr(value, part, None)
    return value
