"""``broach compare``: the same machine cycle under each controller, side by side.

By default the laws are compared at equal robustness: each runs with gains whose peak
sensitivity Ms on the loop model (:mod:`tools.loop_analysis`, docs/control.md) is within ±5 %
of the common target 1.8. The defaults already are; a law whose configured gains (``--config``)
are not is brought there by the documented procedure (its loop gain scaled, its shape kept)
and the table says by how much. ``--as-configured`` runs the gains as given. Either way the
margin rows are those of the gains that ran, and for ASMPID also of the gains it ended with.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from controller_fw.control import (
    COMPARED_NAMES,
    AsmpidParams,
    ControllerConfig,
    ControllerParams,
)
from drive_emulator.machine import drive_configs
from drive_emulator.plant import AxisParams
from rig.lockstep import CONTROLLERS, BenchOptions, run_bench
from tools.args import UsageError
from tools.bench_cmd import add_run_options, options_from_args
from tools.loop_analysis import (
    MS_TARGET,
    MS_TOLERANCE,
    CutMargins,
    cut_margins,
    cut_plants,
    gain_factor_for_ms,
    scaled,
)

ROWS = (
    ("tracking error in the cut, peak", "tracking_error_peak_mm", "mm", 4),
    ("tracking error in the cut, RMS", "tracking_error_rms_mm", "mm", 4),
    ("overshoot at the top", "overshoot_top_mm", "mm", 4),
    ("overshoot at the bottom", "overshoot_bottom_mm", "mm", 4),
    ("settling at the top (±10 µm)", "settling_top_s", "s", 3),
    ("settling at the bottom (±10 µm)", "settling_bottom_s", "s", 3),
    ("peak motor torque", "motor_torque_peak_nm", "N·m", 1),
    ("energy per cycle (motoring)", "energy_per_cycle_kj", "kJ", 1),
    ("cut speed mean", "cut_speed_mean_mm_s", "mm/s", 2),
    ("return speed mean", "return_speed_mean_mm_s", "mm/s", 2),
    ("peak cutting force", "cutting_force_peak_kn", "kN", 1),
)

LOOP_ROWS = (
    ("loop crossover", "crossover_hz", "Hz", 1),
    ("phase margin", "phase_margin_deg", "°", 1),
    ("gain margin", "gain_margin_db", "dB", 1),
    ("Ms, max |S|", "ms", "", 2),
    ("Mt, max |T|", "mt", "", 2),
)
"""The loop model's figures per controller (the least robust position in the cut)."""

END_GAINS_KEY = "adaptive_gains_end"
"""Summary key of ASMPID's K̂P, K̂I, K̂D at the end of the run (added by :func:`compare`)."""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``compare`` to the ``broach`` subcommands."""
    parser = sub.add_parser(
        "compare", help="run the same machine cycle with each controller and compare them",
        description="Run the machine cycle in lockstep once per controller (same seed, same "
        "workpiece) and print the loop model's margins (crossover, phase and gain margin, "
        "Ms, Mt), tracking error, overshoot, settling, torque and energy. The controllers "
        f"run at equal robustness (Ms {MS_TARGET:g} ± {MS_TOLERANCE:.0%} on the loop "
        "model, docs/control.md) unless --as-configured.",
    )
    add_run_options(parser)
    parser.add_argument("--controllers", default=",".join(COMPARED_NAMES),
                        help=f"comma-separated controllers (default {','.join(COMPARED_NAMES)}"
                        f"; any of {','.join(CONTROLLERS)})")
    parser.add_argument("--as-configured", action="store_true",
                        help="run every controller's gains as configured (--config or the "
                        "defaults), not brought to the common Ms")
    parser.set_defaults(handler=run)


def compare(options: BenchOptions, controllers: list[str]) -> dict[str, dict[str, Any]]:
    """Summary of one run per controller, keyed by controller name; an adaptive law's
    summary also holds its gains at the end (``adaptive_gains_end``: K̂P, K̂I, K̂D)."""
    results: dict[str, dict[str, Any]] = {}
    for name in controllers:
        out = None if options.out_dir is None else options.out_dir / name
        result = run_bench(replace(options, controller=name, out_dir=out))
        summary = dict(result.summary)
        gains = _adaptive_gains(result.firmware.controller)
        if gains is not None:
            summary[END_GAINS_KEY] = list(gains)
        results[name] = summary
    return results


def _adaptive_gains(controller: object) -> tuple[float, float, float] | None:
    kp, ki, kd = (getattr(controller, name, None) for name in ("kp", "ki", "kd"))
    if isinstance(kp, float) and isinstance(ki, float) and isinstance(kd, float):
        return kp, ki, kd
    return None


@dataclass(frozen=True)
class LoopSetting:
    """What one controller runs with and its margins on the loop model.

    Attributes:
        params: the parameters that run.
        factor: the loop-gain factor applied to the configured gains (1: as configured).
        margins: the margins of ``params`` over the cut.
        note: why the configured gains were kept although off the target, or "".
    """

    params: ControllerParams
    factor: float
    margins: CutMargins
    note: str = ""


def _field(name: str) -> str:
    return name.replace("-", "_")


def cutting_axis(options: BenchOptions) -> tuple[AxisParams, float]:
    """The emulated cutting axis of the run and the control period, s."""
    machine = options.machine_description()
    configs = options.drives or drive_configs(machine, plant=options.plant)
    sample_time_s = machine.bus.sync_period_us * 1e-6
    for axis, config in zip(machine.axes, configs, strict=False):
        if axis.cutting:
            return config.axis, sample_time_s
    return configs[0].axis, sample_time_s


def loop_settings(options: BenchOptions, controllers: list[str],
                  as_configured: bool) -> dict[str, LoopSetting]:
    """Each controller's parameters for the run and their margins: brought to the common Ms
    unless ``as_configured`` or already within its tolerance."""
    axis, sample_time_s = cutting_axis(options)
    plants = cut_plants(axis, sample_time_s=sample_time_s)
    settings: dict[str, LoopSetting] = {}
    for name in controllers:
        params: ControllerParams = getattr(options.firmware.controller, _field(name))
        found = cut_margins(params, axis, sample_time_s=sample_time_s)
        off_target = abs(found.margins.ms / MS_TARGET - 1.0) > MS_TOLERANCE
        if as_configured or not off_target:
            settings[name] = LoopSetting(params, 1.0, found)
            continue
        if isinstance(params, AsmpidParams) and params.boundary_layer_mm_s is None:
            settings[name] = LoopSetting(params, 1.0, found, "kept as configured: with sgn(s) "
                                         "the switching term has no linear gain to scale; the "
                                         "margins are those of its PID part")
            continue
        try:
            factor = gain_factor_for_ms(params, MS_TARGET, plants)
        except ValueError as exc:
            settings[name] = LoopSetting(params, 1.0, found, f"kept as configured: {exc}")
            continue
        equal = scaled(params, factor)
        settings[name] = LoopSetting(equal, factor,
                                     cut_margins(equal, axis, sample_time_s=sample_time_s))
    return settings


def _with_params(options: BenchOptions, settings: dict[str, LoopSetting]) -> BenchOptions:
    controller: ControllerConfig = options.firmware.controller
    for name, setting in settings.items():
        changes: dict[str, Any] = {_field(name): setting.params}
        controller = replace(controller, **changes)
    return replace(options, firmware=replace(options.firmware, controller=controller))


def _finite(value: float) -> float | None:
    """``value``, or None for an infinite margin (JSON has no infinity)."""
    return value if math.isfinite(value) else None


def _number(value: float, digits: int) -> str:
    return "inf" if math.isinf(value) else f"{value:.{digits}f}"


def run(args: argparse.Namespace, console: Console) -> int:
    """Run every controller and print the table; 1 if any run had a fault."""
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown or not controllers:
        raise UsageError(f"--controllers: unknown controller(s) {', '.join(unknown) or '(none)'}"
                         f"; choose from {', '.join(CONTROLLERS)}")
    options = options_from_args(args)
    as_configured = bool(getattr(args, "as_configured", False))
    settings = loop_settings(options, controllers, as_configured)
    results = compare(_with_params(options, settings), controllers)
    axis, sample_time_s = cutting_axis(options)
    basis = ("as configured" if as_configured else
             f"at equal robustness: Ms {MS_TARGET:g} ± {MS_TOLERANCE:.0%} on the loop model")
    table = Table(title=f"Controllers on the same machine cycle, seed {options.seed}, {basis}")
    table.add_column("figure")
    for name in controllers:
        table.add_column(name, justify="right")
    table.add_row("loop-gain factor on the configured gains",
                  *(f"{settings[c].factor:.3f}" for c in controllers))
    for label, key, unit, digits in LOOP_ROWS:
        table.add_row(f"{label}{', ' + unit if unit else ''}",
                      *(_number(getattr(settings[c].margins.margins, key), digits)
                        for c in controllers))
    end_ms = []
    for name in controllers:
        gains = results[name].get(END_GAINS_KEY)
        if gains is None:
            end_ms.append("fixed gains")
            continue
        end = (float(gains[0]), float(gains[1]), float(gains[2]))
        found = cut_margins(settings[name].params, axis, gains=end, sample_time_s=sample_time_s)
        end_ms.append(_number(found.margins.ms, 2) if found.margins.stable else "unstable")
    table.add_row("Ms at the gains the run ended with", *end_ms)
    for label, key, unit, digits in ROWS:
        table.add_row(f"{label}, {unit}", *(f"{results[c][key]:.{digits}f}" for c in controllers))
    table.add_row("faults", *(", ".join(results[c]["faults"]) or "none" for c in controllers))
    console.print(table)
    for name in controllers:
        if settings[name].note:
            console.print(f"{name}: {settings[name].note}")
    if options.out_dir is not None:
        Path(options.out_dir).mkdir(parents=True, exist_ok=True)
        for name in controllers:
            found = settings[name].margins
            results[name]["loop"] = {
                "basis": basis, "factor": settings[name].factor,
                "position_m": found.position_m,
                **{key: _finite(getattr(found.margins, key)) for _, key, _, _ in LOOP_ROWS},
            }
        (options.out_dir / "compare.json").write_text(json.dumps(results, indent=2) + "\n")
        console.print(f"results: {options.out_dir / 'compare.json'}")
    return 1 if any(results[c]["faults"] for c in controllers) else 0
