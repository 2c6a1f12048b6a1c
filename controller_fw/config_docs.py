"""The configuration reference and the example file, generated from the dataclasses.

``python -m controller_fw.config_docs`` rewrites the generated part of
``docs/configuration.md`` and ``examples/firmware.toml``; ``--check`` only reports whether they
are up to date. The reference is :class:`dbc.toml_docs.Reference` over
:class:`~controller_fw.config.FirmwareConfig`, with :data:`NOTES` for classes whose docstring
has no ``Attributes:`` section and :data:`RANGES` (the checks in each ``__post_init__``, in
words).
"""

from __future__ import annotations

import argparse
import textwrap
from pathlib import Path

from controller_fw.config import FirmwareConfig
from controller_fw.config_file import TABLES, dump_config
from dbc.toml_docs import Reference

ROOT = Path(__file__).resolve().parents[1]
DOCS_PATH = ROOT / "docs" / "configuration.md"
EXAMPLE_PATH = ROOT / "examples" / "firmware.toml"
BEGIN = "<!-- BEGIN GENERATED REFERENCE: python -m controller_fw.config_docs -->"
END = "<!-- END GENERATED REFERENCE -->"

NOTES: dict[str, dict[str, str]] = {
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
        "boot_timeout_cycles": _POSITIVE, "sdo_timeout_cycles": _POSITIVE,
        "enable_timeout_cycles": _POSITIVE, "homing_timeout_cycles": _POSITIVE,
        "drive_efficiency": _POSITIVE, "force_filter_s": _POSITIVE,
        "moving_mass_kg": _NON_NEGATIVE, "friction_torque_nm": _NON_NEGATIVE,
        "cycles": _NON_NEGATIVE,
    },
    "SupervisionConfig": {
        "feedback_loss_cycles": _POSITIVE, "pdo_length_errors": _POSITIVE,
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

UNITS: dict[str, dict[str, str]] = {
    "AsmpidParams": {"kp0": "‰/(mm/s)", "ki0": "‰/mm", "kd0": "‰/(mm/s²)"},
}
"""Units of fields whose names carry none."""

REFERENCE = Reference(FirmwareConfig, TABLES, BEGIN, END, NOTES, RANGES, UNITS)


def field_docs(cls: type) -> dict[str, str]:
    """Description of each field of a configuration class."""
    return REFERENCE.field_docs(cls)


def render_docs(existing: str) -> str:
    """``existing`` with its generated block replaced (appended when it has none)."""
    return REFERENCE.render(existing, FirmwareConfig())


def example_toml() -> str:
    """The example configuration: every key at its default, each with its description."""
    header = textwrap.dedent("""\
        # Firmware configuration of the servo broaching machine, every key at its default.
        # Generated by `python -m controller_fw.config_docs`; reference: docs/configuration.md.
        # Load with controller_fw.config_file.load_config(path). Any key may be left out.
        # The machine itself (axes, bus, cycle) is the machine description: dbc/machine.toml.
        """)
    return header + "\n" + dump_config(FirmwareConfig(), REFERENCE.describe)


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
