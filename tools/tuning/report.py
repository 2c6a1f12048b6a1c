"""The virtual-prototype report of a run: ram stress, screw force, energy, power, RMS torque.

Every figure comes from the run's trace (one row per 1 ms cycle) and summary:

- screw force ``F_s = m·(a + g) + F_c + F_g·sgn(v)`` on the ram (a: the gradient of the ram
  velocity; m = 936.6 kg (P); guide friction F_g = 0.003·6000 N + 40 N = 58 N (E));
- ram stress, computed from the peak screw force on a section model of the ram body
  (:mod:`tools.ram_stress`, E): ``σ = F_s,peak/A + F_s,peak·e/W``, axial plus the bending
  of the pull offset e on a closed box section sized from the paper's mass and inertias
  (Table 2), wall and offset estimated; a nominal stress. It is set beside the paper's FEA
  peak (103.5 MPa, Table 3, P) under the FEA's load case, as a ratio, not scaled from it.
  Allowable: yield of SS400 plate 16–40 mm, 235 MPa (JIS G3101; the paper gives the ram as
  "steel"), over a safety factor of 1.5 (E). Fatigue is not assessed;
- energy per cycle: motoring shaft power ``max(T·ω, 0)`` summed over the run, per cycle, main
  and lift; mean power over the cycle against the two servos' 14 + 4 kW (P);
- peak shaft power ``max |T·ω|`` per axis against its servo (14 kW main, 4 kW lift, P); the
  lift speed is its ram speed through the 20 mm lead (E, screw compliance neglected);
- RMS torque over the recorded run against each motor's continuous (stall) rating: main
  75 N·m, lift 22 N·m (V). A stroke-only run has no load/unload pauses, so its RMS is higher
  than the machine cycle's would be.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from rig.lockstep import BenchResult
from rig.trace import load_columns
from tools.ram_stress import PAPER_STRESS_MPA, RamSection, compare, describe, paper_ram_section

Array = npt.NDArray[np.float64]

RAM_YIELD_MPA = 235.0  # E: SS400 (JIS G3101), plate 16–40 mm
SAFETY_FACTOR = 1.5  # E: static strength check
MOVING_MASS_KG = 936.6  # P
GRAVITY_M_S2 = 9.81
GUIDE_FRICTION_N = 0.003 * 6000.0 + 40.0  # E: DESIGN §5
SCREW_PERMISSIBLE_N = 179e3  # P/V: THK HBN10025 permissible axial force
MAIN_POWER_KW = 14.0  # P
LIFT_POWER_KW = 4.0  # P
MAIN_CONTINUOUS_NM = 75.0  # V
LIFT_CONTINUOUS_NM = 22.0  # V
LIFT_LEAD_M = 0.020  # E


NO_LIFT = "no lift axis in this run"
"""The basis of an item that does not apply because the run has no lift axis."""

@dataclass(frozen=True)
class Item:
    """One checked figure.

    Attributes:
        name: what is checked.
        value: the figure (None when the run has no such axis).
        unit: its unit.
        limit: what it is checked against (None for none).
        passed: True/False, or None when not applicable.
        basis: how the figure and the limit were obtained.
    """

    name: str
    value: float | None
    unit: str
    limit: float | None
    passed: bool | None
    basis: str


@dataclass(frozen=True)
class PrototypeReport:
    """The checked figures of one run."""

    source: str
    items: tuple[Item, ...]
    incomplete: str = ""
    """Why the run has no complete machine cycle (``""``: it has one); the per-cycle items
    are then not applicable."""

    @property
    def failed(self) -> bool:
        """An item failed."""
        return any(item.passed is False for item in self.items)

    def unevidenced(self) -> list[Item]:
        """The items whose figure or limit is missing, NaN or infinite, unless the report
        says why they do not apply (no lift axis, no complete cycle)."""
        return [item for item in self.items if item.passed is None
                and NO_LIFT not in item.basis and not (self.incomplete and item.value is None)]

    @property
    def no_evidence(self) -> list[str]:
        """The items the run gives no evidence for, each with what it has: ``name (nan)``."""
        missing = []
        for item in self.unevidenced():
            value = "missing" if item.value is None else f"{item.value:g}"
            limit = (", no limit" if item.limit is None
                     else "" if math.isfinite(item.limit) else f", limit {item.limit:g}")
            missing.append(f"{item.name} ({value}{limit})")
        return missing

    @property
    def verdict(self) -> str:
        """``pass``, ``FAIL``, or ``no evidence`` when a judged figure is missing or NaN."""
        if self.failed:
            return "FAIL"
        return "no evidence" if self.no_evidence else "pass"

    @property
    def overall(self) -> str:
        """The verdict, with what the run gives no evidence for."""
        if self.verdict == "no evidence":
            return f"no evidence: the run gives none for {'; '.join(self.no_evidence)}"
        return self.verdict

    @property
    def passed(self) -> bool:
        """No item failed and every judged figure is there: the verdict is ``pass``."""
        return self.verdict == "pass"

    def item(self, name: str) -> Item:
        """The item called ``name``."""
        for item in self.items:
            if item.name == name:
                return item
        raise KeyError(name)


def columns_of(result: BenchResult) -> dict[str, Array]:
    """The trace columns of a bench result by name."""
    return {name: result.trace.column(name) for name in result.trace.columns}


def load_run(run_dir: Path) -> tuple[dict[str, Any], dict[str, Array]]:
    """The summary and trace columns of a run folder (``summary.json``, ``trace.npz``)."""
    summary_path, trace_path = run_dir / "summary.json", run_dir / "trace.npz"
    for path in (summary_path, trace_path):
        if not path.is_file():
            raise FileNotFoundError(f"{run_dir}: no {path.name} (not a run folder?)")
    summary = json.loads(summary_path.read_text(encoding="utf-8"))
    return summary, load_columns(trace_path)


def screw_force_n(columns: Mapping[str, Array], mass_kg: float = MOVING_MASS_KG) -> Array:
    """The screw force on the ram per cycle from its force balance, N (up positive)."""
    t_s = columns["t_s"]
    velocity_m_s = columns["ram_velocity_mm_s"] / 1e3
    accel = np.gradient(velocity_m_s, t_s) if t_s.size > 1 else np.zeros_like(t_s)
    return (mass_kg * (accel + GRAVITY_M_S2) + columns["cutting_force_n"]
            + GUIDE_FRICTION_N * np.sign(velocity_m_s))


def _period_s(columns: Mapping[str, Array]) -> float:
    t_s = columns["t_s"]
    return float(np.median(np.diff(t_s))) if t_s.size > 1 else 1e-3


def _check(name: str, value: float | None, unit: str, limit: float | None,
           basis: str) -> Item:
    if value is None or limit is None or not math.isfinite(value):
        return Item(name, value, unit, limit, None, basis)
    return Item(name, value, unit, limit, value <= limit, basis)


def prototype_report(summary: Mapping[str, Any], columns: Mapping[str, Array],
                     source: str = "", yield_mpa: float = RAM_YIELD_MPA,
                     safety_factor: float = SAFETY_FACTOR,
                     section: RamSection | None = None) -> PrototypeReport:
    """Check a run against the machine's ratings (see the module docstring); ``section``:
    the ram body's section model (default :func:`tools.ram_stress.paper_ram_section`)."""
    section = section or paper_ram_section()
    dt = _period_s(columns)
    incomplete = incomplete_cycle(summary)
    cycles = max(int(summary.get("cycles_completed", 1) or 1), 1)
    torque, speed = columns["motor_torque_nm"], columns["motor_speed_rad_s"]
    power_w = torque * speed
    lift_torque = columns.get("lift_motor_torque_nm", np.zeros_like(torque))
    lift_speed = columns.get("lift_velocity_mm_s", np.zeros_like(torque)) / 1e3 * (
        2 * math.pi / LIFT_LEAD_M)
    lift_power_w = lift_torque * lift_speed
    has_lift = bool(np.any(lift_torque))
    force = screw_force_n(columns)
    force_peak = float(np.max(force)) if force.size else math.nan
    stress = section.stress(force_peak)
    allowable = yield_mpa / safety_factor
    main_kj = float(np.sum(np.clip(power_w, 0, None))) * dt / 1e3 / cycles
    lift_kj = float(np.sum(np.clip(lift_power_w, 0, None))) * dt / 1e3 / cycles
    cycle_s = math.nan if incomplete else float(summary.get("cycle_time_s", math.nan))
    mean_kw = (main_kj + lift_kj) / cycle_s if cycle_s > 0 else math.nan
    energy_basis = (f"motoring shaft energy, main {main_kj:.2f} kJ + lift {lift_kj:.2f} kJ; "
                    f"mean {mean_kw:.2f} kW over a {cycle_s:.2f} s cycle against 14 + 4 kW (P)"
                    if not incomplete else f"not applicable: {incomplete}")

    def rms(values: Array) -> float:
        return float(np.sqrt(np.mean(values**2))) if values.size else math.nan

    def peak(values: Array) -> float:
        return float(np.max(np.abs(values))) if values.size else math.nan

    lift_note = "" if has_lift else f"; {NO_LIFT}"
    items = (
        _check("ram stress, section model", stress.total_mpa, "MPa", allowable,
               f"F_s,peak {force_peak / 1e3:.1f} kN: axial {stress.axial_mpa:.2f} + bending "
               f"{stress.bending_mpa:.2f} MPa; {describe(section)}; the paper's FEA peak "
               f"{PAPER_STRESS_MPA:g} MPa (P, Table 3, 80 kN + ram weight) is "
               f"{compare(section):.1f}× this model under that load; allowable "
               f"{yield_mpa:g} MPa yield / {safety_factor:g} (E)"),
        _check("screw force, peak", force_peak / 1e3, "kN", SCREW_PERMISSIBLE_N / 1e3,
               "m·(a + g) + F_c + F_g on the ram; HBN10025 permissible 179 kN (P/V)"),
        _check("energy per cycle", None if incomplete else main_kj + lift_kj, "kJ",
               (MAIN_POWER_KW + LIFT_POWER_KW) * cycle_s if cycle_s > 0 else None,
               energy_basis),
        _check("peak power, main", peak(power_w) / 1e3, "kW", MAIN_POWER_KW,
               "max |T·ω| of the main motor; 14 kW servo (P)"),
        _check("peak power, lift", peak(lift_power_w) / 1e3 if has_lift else None, "kW",
               LIFT_POWER_KW, f"max |T·ω| of the lift motor, ω through the 20 mm lead (E); "
               f"4 kW servo (P){lift_note}"),
        _check("RMS torque, main", rms(torque), "N·m", MAIN_CONTINUOUS_NM,
               "over the recorded run; continuous (stall) rating 75 N·m (V)"),
        _check("RMS torque, lift", rms(lift_torque) if has_lift else None, "N·m",
               LIFT_CONTINUOUS_NM,
               f"over the recorded run; continuous (stall) rating 22 N·m (V){lift_note}"),
    )
    return PrototypeReport(source, items, incomplete)


def incomplete_cycle(summary: Mapping[str, Any]) -> str:
    """Why a run has no complete machine cycle to judge per cycle (``""`` if it has one)."""
    if summary.get("cycles_completed", 1):
        return ""
    stopped_at_s = summary.get("stopped_at_s")
    if stopped_at_s is not None:
        return f"the machine cycle was not complete: the run stopped at {stopped_at_s:g} s"
    return "the machine cycle was not complete: no cycle finished in the run"


def report_of_result(result: BenchResult, source: str = "") -> PrototypeReport:
    """The report of a bench result still in memory."""
    return prototype_report(result.summary, columns_of(result), source)


def report_of_run_dir(run_dir: Path, yield_mpa: float = RAM_YIELD_MPA,
                      safety_factor: float = SAFETY_FACTOR,
                      section: RamSection | None = None) -> PrototypeReport:
    """The report of a run folder written by ``broach bench``."""
    summary, columns = load_run(run_dir)
    return prototype_report(summary, columns, str(run_dir), yield_mpa=yield_mpa,
                            safety_factor=safety_factor, section=section)


def _verdict(item: Item) -> str:
    return {True: "pass", False: "FAIL", None: "n/a"}[item.passed]


def _escape(text: str) -> str:
    """Text for a markdown table cell (``|`` escaped)."""
    return text.replace("|", r"\|")


def _number(value: float | None) -> str:
    return "—" if value is None else f"{value:.2f}"


def markdown(report: PrototypeReport) -> str:
    """The report as a markdown table with its verdict."""
    lines = [f"# Virtual-prototype report: {report.source}", "",
             "| item | value | limit | unit | result | basis |", "|---|---:|---:|---|---|---|"]
    lines += [f"| {i.name} | {_number(i.value)} | {_number(i.limit)} | {i.unit} | "
              f"{_verdict(i)} | {_escape(i.basis)} |" for i in report.items]
    if report.incomplete:
        lines += ["", f"{report.incomplete[0].upper()}{report.incomplete[1:]}; the per-cycle "
                  "items are not applicable."]
    lines += ["", f"Overall: {report.overall}."]
    return "\n".join(lines) + "\n"


def to_json(report: PrototypeReport) -> dict[str, Any]:
    """The report as plain values."""
    return {"source": report.source, "verdict": report.verdict, "passed": report.passed,
            "no_evidence": report.no_evidence,
            "incomplete": report.incomplete or None,
            "items": [asdict(item) for item in report.items]}
