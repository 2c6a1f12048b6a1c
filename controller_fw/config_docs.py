"""The configuration reference and the example file, generated from the dataclasses.

``python -m controller_fw.config_docs`` rewrites the generated part of
``docs/configuration.md`` and ``examples/firmware.toml``; ``--check`` only reports whether they
are up to date. Descriptions come from each dataclass's ``Attributes:`` docstring section,
with :data:`NOTES` for classes that have none; units from the field names' unit suffixes;
ranges from a field's ``metadata["range"]`` or :data:`RANGES` (the checks in each
``__post_init__``, in words).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import textwrap
import types
from pathlib import Path
from typing import Any, Union, get_args, get_origin

from controller_fw.config import FirmwareConfig
from controller_fw.config_file import (
    dataclass_fields,
    dump_config,
    format_value,
    toml_kind,
    type_hints,
)

ROOT = Path(__file__).resolve().parents[1]
DOCS_PATH = ROOT / "docs" / "configuration.md"
EXAMPLE_PATH = ROOT / "examples" / "firmware.toml"
BEGIN = "<!-- BEGIN GENERATED REFERENCE: python -m controller_fw.config_docs -->"
END = "<!-- END GENERATED REFERENCE -->"

NOTES: dict[str, dict[str, str]] = {
    "SdoWrite": {
        "index": "object index.",
        "subindex": "object subindex.",
        "value": "value written (unsigned, in the object's own units).",
        "size": "bytes of the expedited SDO download.",
    },
    "StrokeSpec": {
        "bottom_m": "bottom of the stroke (start and end of the ram), m.",
        "stroke_m": "length of the up-stroke through the part, m.",
        "cut": "motion limits of the cutting (up) move.",
        "ret": "motion limits of the return (down) move.",
        "settle_s": "hold at the bottom before the cut.",
        "top_dwell_s": "hold at the top after the cut.",
        "bottom_dwell_s": "hold at the bottom after the return.",
    },
    "MotionLimits": {
        "velocity_m_s": "velocity limit of the move.",
        "acceleration_m_s2": "acceleration limit of the move.",
        "jerk_m_s3": "jerk limit of the move.",
    },
    "AsmpidParams": {
        "lambda_1_s": "slope λ of the sliding surface s = ė + λ·e.",
        "kp0": "initial K̂P, ‰ per mm/s of s.",
        "ki0": "initial K̂I, ‰ per mm of ∫s.",
        "kd0": "initial K̂D, ‰ per mm/s² of ds/dt.",
        "eta_permille": "switching gain η of u_h = η·sgn(s); η > |ε|.",
        "boundary_layer_mm_s": 'boundary layer Φ: sat(s/Φ) instead of sgn(s); "none" = sgn.',
        "gamma_p": "adaptation rate of K̂P: dK̂P/dt = γP·b·s·s.",
        "gamma_i": "adaptation rate of K̂I: dK̂I/dt = γI·b·s·∫s.",
        "gamma_d": "adaptation rate of K̂D: dK̂D/dt = γD·b·s·ds/dt.",
        "b_gain": "b of the adaptive laws.",
        "adaptation_dead_zone_mm_s": "no adaptation while |s| is below it.",
        "kp_bounds": "projection bounds [low, high] of K̂P.",
        "ki_bounds": "projection bounds [low, high] of K̂I.",
        "kd_bounds": "projection bounds [low, high] of K̂D.",
        "sigma_1_s": "σ-modification: leakage of each gain towards its initial value.",
        "derivative_filter_hz": 'first-order low-pass on ds/dt; "none" = raw difference.',
        "torque_limit_permille": "saturation of the command.",
        "anti_windup": "while saturated, hold ∫s and the gains (conditional integration).",
    },
}
"""Field descriptions of classes whose docstring has no ``Attributes:`` section."""

_POSITIVE, _NON_NEGATIVE, _PHI = "> 0", ">= 0", '> 0 or "none"'
RANGES: dict[str, dict[str, str]] = {
    "FirmwareConfig": {
        "period_ns": _POSITIVE, "boot_timeout_cycles": _POSITIVE,
        "sdo_timeout_cycles": _POSITIVE, "enable_timeout_cycles": _POSITIVE,
        "homing_timeout_cycles": _POSITIVE, "heartbeat_period_ms": _POSITIVE,
        "cycles": _NON_NEGATIVE,
    },
    "AxisConfig": {
        "node_id": "1..127; lift ≠ main", "mode": "8 (CSP) or 10 (CST)",
        "soft_limits_m": "low < high", "max_speed_m_s": _POSITIVE,
        "following_error_limit_m": _POSITIVE,
    },
    "SdoWrite": {"index": "0..0xFFFF", "subindex": "0..0xFF", "size": "1, 2 or 4"},
    "StrokeSpec": {"stroke_m": _POSITIVE, "settle_s": _NON_NEGATIVE,
                   "top_dwell_s": _NON_NEGATIVE, "bottom_dwell_s": _NON_NEGATIVE},
    "MotionLimits": {"velocity_m_s": _POSITIVE, "acceleration_m_s2": _POSITIVE,
                     "jerk_m_s3": _POSITIVE},
    "MachineCycleConfig": {"engage_s": _NON_NEGATIVE, "clamp_timeout_s": _NON_NEGATIVE,
                           "clamp_dwell_s": _NON_NEGATIVE},
    "SupervisionConfig": {
        "heartbeat_timeout_ms": _POSITIVE, "feedback_loss_cycles": _POSITIVE,
        "following_error_cycles": _POSITIVE, "overspeed_cycles": _POSITIVE,
        "torque_saturation_s": _POSITIVE,
        "standstill_speed_m_s": _POSITIVE,
    },
    "ControllerConfig": {"type": '"asmpid", "pid" or "cascade"'},
    "AsmpidParams": {
        "lambda_1_s": _POSITIVE, "b_gain": _POSITIVE, "torque_limit_permille": _POSITIVE,
        **dict.fromkeys(("kp0", "ki0", "kd0", "eta_permille", "gamma_p", "gamma_i", "gamma_d",
                         "adaptation_dead_zone_mm_s", "sigma_1_s"), _NON_NEGATIVE),
        "boundary_layer_mm_s": _PHI, "derivative_filter_hz": _PHI,
        "kp_bounds": "low <= kp0 <= high", "ki_bounds": "low <= ki0 <= high",
        "kd_bounds": "low <= kd0 <= high",
    },
    "PidParams": {
        **dict.fromkeys(("kp_permille_per_mm", "ki_permille_per_mm_per_s",
                         "kd_permille_s_per_mm"), ">= 0, finite"),
        "derivative_on": '"error" or "measurement"', "derivative_filter_hz": _PHI,
        "torque_limit_permille": _POSITIVE,
    },
    "CascadeParams": {
        **dict.fromkeys(("kv_1_s", "velocity_feedforward_gain", "kvi_permille_per_mm",
                         "inertia_permille_per_mm_s2"), ">= 0, finite"),
        "kvp_permille_s_per_mm": "> 0, finite", "torque_limit_permille": "> 0, finite",
        "velocity_filter_hz": _PHI, "static_load_permille": "within ±torque_limit_permille",
    },
}
"""The range of each checked field, by class name, as its ``__post_init__`` checks it."""

UNIT_SUFFIXES: tuple[tuple[str, str], ...] = (
    ("_permille_per_mm_s2", "‰/(mm/s²)"), ("_permille_s_per_mm", "‰·s/mm"),
    ("_permille_per_mm_per_s", "‰/(mm·s)"), ("_permille_per_mm", "‰/mm"), ("_permille", "‰"),
    ("_mm_s2", "mm/s²"), ("_m_s2", "m/s²"), ("_m_s3", "m/s³"), ("_mm_s", "mm/s"),
    ("_m_s", "m/s"), ("_1_s", "1/s"), ("_cycles", "cycles"), ("_ns", "ns"), ("_ms", "ms"),
    ("_hz", "Hz"), ("_kg", "kg"), ("_mm", "mm"), ("_m", "m"), ("_s", "s"),
)
"""Unit of a field from the end of its name, longest suffix first."""

UNITS: dict[str, dict[str, str]] = {
    "AsmpidParams": {"kp0": "‰/(mm/s)", "ki0": "‰/mm", "kd0": "‰/(mm/s²)"},
}
"""Units of fields whose names carry none."""

_ATTRIBUTE = re.compile(r"^(\s*)(\w+)(?: \([^)]*\))?: (.*)$")


def field_docs(cls: type[Any]) -> dict[str, str]:
    """Description of each field: the ``Attributes:`` section of the docstring, else NOTES."""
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
    return {**NOTES.get(cls.__name__, {}), **found}


def describe(cls: type[Any], name: str) -> str | None:
    """Description and range of one field, for the example file's comments."""
    text = field_docs(cls).get(name, "")
    limits = field_range(cls, name)
    text = f"{text} Range: {limits}." if limits else text
    return "\n".join(textwrap.wrap(text, 96)) if text else None


def field_range(cls: type[Any], name: str) -> str:
    """The documented range of a field, or "" when any value of its type is accepted."""
    metadata = dataclass_fields(cls)[name].metadata
    if "range" in metadata:
        return str(metadata["range"])
    return RANGES.get(cls.__name__, {}).get(name, "")


def field_unit(cls: type[Any], name: str) -> str:
    """The unit of a field from :data:`UNITS` or its name's suffix, "" when it has none."""
    if name in UNITS.get(cls.__name__, {}):
        return UNITS[cls.__name__][name]
    return next((unit for suffix, unit in UNIT_SUFFIXES if name.endswith(suffix)), "")


def _dataclass_of(hint: Any) -> type[Any] | None:
    """The dataclass a field holds (directly, optionally or as a tuple element)."""
    candidates = [hint, *get_args(hint)]
    return next((c for c in candidates if dataclasses.is_dataclass(c) and isinstance(c, type)),
                None)


def _sections(cls: type[Any], path: str, out: list[tuple[str, type[Any], str]]) -> None:
    """Collect (TOML header, class, note) of every table, depth first."""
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
            _sections(inner, f"{key}[]", out)
        else:
            optional = origin is Union or origin is types.UnionType
            out.append((f"[{key}]", inner, f'or `{name} = "none"`' if optional else ""))
            _sections(inner, key, out)


def _cell(text: str) -> str:
    return text.replace("|", "\\|") if text else "—"


def _table(cls: type[Any], default: Any) -> list[str]:
    rows = ["| Key | Type | Unit | Default | Range | Description |",
            "|---|---|---|---|---|---|"]
    docs = field_docs(cls)
    for name, field in dataclass_fields(cls).items():
        hint = type_hints(cls)[name]
        inner = _dataclass_of(hint)
        if inner is not None and get_origin(hint) is not tuple and get_args(hint) == ():
            continue  # a plain sub-table: documented in its own section
        if default is not None:
            value_text = _default_text(getattr(default, name), name)
        elif field.default is not dataclasses.MISSING:
            value_text = _default_text(field.default, name)
        else:
            value_text = "required"
        rows.append("| " + " | ".join([
            f"`{name}`", _cell(toml_kind(hint)), _cell(field_unit(cls, name)), _cell(value_text),
            _cell(field_range(cls, name)), _cell(docs.get(name, "")),
        ]) + " |")
    return rows


def _default_text(value: Any, name: str) -> str:
    if dataclasses.is_dataclass(value):
        return "the table below"
    if isinstance(value, tuple) and value and dataclasses.is_dataclass(value[0]):
        return f"{len(value)} entries (see the example)"
    return f"`{format_value(value, name)}`"


def reference_markdown() -> str:
    """The generated reference: one table per TOML table, defaults of ``FirmwareConfig()``."""
    defaults = FirmwareConfig()
    sections: list[tuple[str, type[Any], str]] = [("(top level)", FirmwareConfig, "")]
    _sections(FirmwareConfig, "", sections)
    lines = [BEGIN, ""]
    for header, cls, note in sections:
        lines.append(f"### `{header}`" if header.startswith("[") else f"### {header}")
        lines.append("")
        lines.append(f"{cls.__name__} (`{cls.__module__}`){'; ' + note if note else ''}.")
        lines.append("")
        lines.extend(_table(cls, _default_at(defaults, header)))
        lines.append("")
    lines.append(END)
    return "\n".join(lines)


def _default_at(defaults: Any, header: str) -> Any:
    """The default instance a table header stands for, None inside arrays of tables."""
    key = header.strip("[]")
    if header.startswith("[[") or "[]" in key or key == "(top level)":
        return defaults if key == "(top level)" else None
    value = defaults
    for part in key.split("."):
        value = getattr(value, part, None)
    return value


def render_docs(existing: str) -> str:
    """``existing`` with its generated block replaced (appended when it has none)."""
    block = reference_markdown()
    if BEGIN in existing and END in existing:
        head, _, rest = existing.partition(BEGIN)
        _, _, tail = rest.partition(END)
        return head + block + tail
    return existing.rstrip("\n") + "\n\n" + block + "\n"


def example_toml() -> str:
    """The example configuration: every key at its default, each with its description."""
    header = textwrap.dedent("""\
        # Firmware configuration of the servo broaching machine, every key at its default.
        # Generated by `python -m controller_fw.config_docs`; reference: docs/configuration.md.
        # Load with controller_fw.config_file.load_config(path). Any key may be left out.
        """)
    return header + "\n" + dump_config(FirmwareConfig(), describe)


def main(argv: list[str] | None = None) -> int:
    """Rewrite (or with ``--check`` verify) the reference and the example file."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only report stale files")
    args = parser.parse_args(argv)
    stale = []
    docs_text = DOCS_PATH.read_text(encoding="utf-8") if DOCS_PATH.exists() else ""
    targets = [(DOCS_PATH, docs_text, render_docs(docs_text)),
               (EXAMPLE_PATH, EXAMPLE_PATH.read_text(encoding="utf-8")
                if EXAMPLE_PATH.exists() else "", example_toml())]
    for path, old, new in targets:
        if old != new:
            stale.append(path)
            if not args.check:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(new, encoding="utf-8")
    for path in stale:
        print(f"{'stale' if args.check else 'wrote'}: {path.relative_to(ROOT)}")
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    raise SystemExit(main())
