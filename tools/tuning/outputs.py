"""What a sweep leaves behind: the tuned configuration file and its report (JSON, markdown).

The configuration holds only the ``[controller]`` table and the tuned controller's own
table; every other key keeps its default when the firmware loads it, so the file can be
given to ``load_config`` as it is or merged into a machine's configuration.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from controller_fw.config_file import format_value, loads_config
from controller_fw.control import ControllerParams
from tools.tuning.objective import RunMetrics, Weights, run_cost
from tools.tuning.throughput import Throughput, markdown_lines
from tools.tuning.tuner import TuneResult, TuneSettings

FIGURES = (
    ("peak error, mm", "tracking_error_peak_mm", 4),
    ("RMS error, mm", "tracking_error_rms_mm", 4),
    ("overshoot, mm", "overshoot_mm", 4),
    ("torque RMS, N·m", "torque_rms_nm", 1),
    ("torque peak, N·m", "torque_peak_nm", 1),
)


def config_text(controller: str, params: ControllerParams, comment: str = "") -> str:
    """TOML with ``[controller] type`` and the controller's parameter table."""
    lines = [f"# {line}".rstrip() for line in comment.splitlines()]
    lines += ["[controller]", f"type = {format_value(controller)}", "",
              f"[controller.{controller}]"]
    lines += [f"{f.name} = {format_value(getattr(params, f.name), f.name)}"
              for f in fields(params)]
    text = "\n".join(lines) + "\n"
    loaded = loads_config(text).controller
    if loaded.type != controller or loaded.params() != params:
        raise ValueError(f"{controller}: the configuration does not read back equal")
    return text


def write_config(path: Path, result: TuneResult) -> Path:
    """Write the tuned parameters as a configuration file the firmware loads."""
    comment = (f"Tuned {result.controller} parameters: objective {result.start_cost:.4f} "
               f"at the defaults, {result.best_cost:.4f} tuned,\non "
               f"{len(result.scenarios)} scenario(s) with {result.evaluations} evaluations.")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(config_text(result.controller, result.best_params, comment),
                    encoding="utf-8")
    return path


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def run_row(metrics: RunMetrics, weights: Weights) -> dict[str, Any]:
    """One run's figures and cost as plain values (None for what is not finite)."""
    row: dict[str, Any] = {key: _finite(float(getattr(metrics, key))) for _, key, _ in FIGURES}
    row |= {"cost": run_cost(metrics, weights), "faults": list(metrics.faults),
            "saturated_cycles": metrics.saturated_cycles}
    return row


def report(result: TuneResult, settings: TuneSettings) -> dict[str, Any]:
    """The sweep as plain values: settings, tuned fields, costs, figures per scenario, and
    its throughput (``throughput``: timing, the one entry a seed does not decide)."""
    w = settings.weights
    space = result.space
    return {
        "controller": result.controller,
        "budget": settings.budget,
        "seed": settings.seed,
        "population": settings.population_size(),
        "de_share": settings.de_share,
        "polish": settings.polish,
        "weights": asdict(w),
        "evaluations": result.evaluations,
        "runs_executed": result.runs_executed,
        "runs_cached": result.runs_cached,
        "objective_start": result.start_cost,
        "objective_tuned": result.best_cost,
        "improvement": result.improvement,
        "parameters": [
            {"field": d.field, "low": d.low, "high": d.high, "log": d.log,
             "start": getattr(result.start_params, d.field),
             "tuned": getattr(result.best_params, d.field)}
            for d in space.dimensions],
        "scenarios": [
            {**scenario.describe(), "start": run_row(start, w), "tuned": run_row(best, w)}
            for scenario, start, best in zip(result.scenarios, result.start_runs,
                                             result.best_runs, strict=True)],
        "history": [{"index": e.index, "stage": e.stage, "cost": e.cost,
                     "feasible": e.feasible, "values": e.values} for e in result.history],
        "throughput": None if result.throughput is None else result.throughput.to_json(),
    }


def _cell(value: Any, digits: int) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def throughput_lines(record: dict[str, Any] | None) -> list[str]:
    """The throughput paragraph of a markdown report (none when not measured)."""
    if record is None:
        return []
    return markdown_lines(Throughput.from_json(record))


def markdown(data: dict[str, Any]) -> str:
    """The report as markdown."""
    lines = [
        f"# Tuning of {data['controller']}", "",
        f"Budget {data['budget']} evaluations (population {data['population']}, "
        f"{data['de_share']:.0%} differential evolution, then {data['polish']}), seed "
        f"{data['seed']}; {data['evaluations']} evaluations, {data['runs_executed']} runs "
        f"executed, {data['runs_cached']} taken from the cache.", "",
        f"Objective: **{data['objective_start']:.4f}** at the starting parameters, "
        f"**{data['objective_tuned']:.4f}** tuned ({data['improvement']:.1%} lower).", "",
        *throughput_lines(data.get("throughput")),
        "| parameter | low | high | start | tuned |", "|---|---:|---:|---:|---:|",
    ]
    lines += [f"| {p['field']} | {p['low']:.4g} | {p['high']:.4g} | {p['start']:.4g} | "
              f"{p['tuned']:.4g} |" for p in data["parameters"]]
    lines += ["", "| scenario | mass | friction | stiffness | Kw | "
              + " | ".join(f"{label} start / tuned" for label, _, _ in FIGURES)
              + " | cost start / tuned | faults tuned |",
              "|---|" + "---:|" * (len(FIGURES) + 5) + "---|"]
    for s in data["scenarios"]:
        start, tuned = s["start"], s["tuned"]
        cells = [f"{_cell(start[key], d)} / {_cell(tuned[key], d)}" for _, key, d in FIGURES]
        lines.append(
            f"| {s['name']} | {s['mass']:.2f} | {s['friction']:.2f} | {s['stiffness']:.2f} | "
            f"{s['material_factor']:.2f} | " + " | ".join(cells)
            + f" | {start['cost']:.4f} / {tuned['cost']:.4f} | "
            f"{', '.join(tuned['faults']) or 'none'} |")
    return "\n".join(lines) + "\n"


def write_report(out_dir: Path, result: TuneResult, settings: TuneSettings) -> tuple[Path, Path]:
    """Write ``tune-report.json`` and ``tune-report.md``; return their paths."""
    data = report(result, settings)
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out_dir / "tune-report.json", out_dir / "tune-report.md"
    json_path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    md_path.write_text(markdown(data), encoding="utf-8")
    return json_path, md_path
