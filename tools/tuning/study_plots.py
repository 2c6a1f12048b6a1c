"""The study's figures: held-out error distributions and the worst case's tracking trace.

Drawn with matplotlib's Agg canvas (no display, no global backend switch).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rig.lockstep import BenchResult
from tools.tuning.objective import RunMetrics
from tools.tuning.scenarios import Scenario

PANELS = (("tracking_error_peak_mm", "peak tracking error in the cut, µm"),
          ("tracking_error_rms_mm", "RMS tracking error in the cut, µm"))


def plot_distributions(path: Path, controllers: Sequence[str],
                       runs: Mapping[tuple[str, str], Sequence[Sequence[RunMetrics]]],
                       draws: int, repeats: int) -> Path:
    """Box plots of the held-out peak and RMS errors, defaults beside tuned (every repeat's
    runs together), per controller: ``runs`` by (controller, ``default``/``tuned``), one
    list of ``draws`` runs per repeat."""
    figure = Figure(figsize=(10, 4.2), layout="constrained")
    FigureCanvasAgg(figure)
    for index, (key, label) in enumerate(PANELS):
        axes = figure.add_subplot(1, len(PANELS), index + 1)
        data, names, positions = [], [], []
        for k, name in enumerate(controllers):
            for offset, variant in ((-0.18, "default"), (0.18, "tuned")):
                values = [getattr(m, key) * 1e3 for repeat in runs[(name, variant)]
                          for m in repeat]
                data.append([v for v in values if np.isfinite(v)] or [np.nan])
                positions.append(k + offset)
                names.append(variant)
        boxes = axes.boxplot(data, positions=positions, widths=0.3, patch_artist=True,
                             showfliers=True)
        for box, variant in zip(boxes["boxes"], names, strict=True):
            box.set_facecolor("#cccccc" if variant == "default" else "#4c72b0")
        axes.set_xticks(range(len(controllers)), list(controllers))
        axes.set_ylabel(label)
        axes.grid(axis="y", alpha=0.3)
        tuned = "blue tuned" if repeats == 1 else f"blue tuned ({repeats} repeats together)"
        axes.set_title(f"{draws} held-out draws: grey default, {tuned}",
                       fontsize=9)
    figure.savefig(path, dpi=110)
    return path


def plot_worst_traces(path: Path,
                      worst: Mapping[str, tuple[Scenario, BenchResult, RunMetrics]]) -> Path:
    """The tracking error over the stroke of each tuned controller's worst held-out run,
    ``worst`` keyed by its label (``pid tuned, repeat 2``)."""
    figure = Figure(figsize=(10, 2.4 * len(worst) + 0.6), layout="constrained")
    FigureCanvasAgg(figure)
    shared = None
    for index, (label, (scenario, run, metrics)) in enumerate(worst.items()):
        axes = figure.add_subplot(len(worst), 1, index + 1, sharex=shared)
        shared = shared or axes
        trace = run.trace
        t_s = trace.column("t_s")
        axes.plot(t_s, trace.column("error_mm") * 1e3, lw=0.7, color="#4c72b0")
        axes.set_ylabel("error, µm")
        force = axes.twinx()
        force.plot(t_s, trace.column("cutting_force_n") / 1e3, lw=0.7, color="#dd8452",
                   alpha=0.6)
        force.set_ylabel("cutting force, kN")
        p = scenario.plant
        faults = ", ".join(run.summary["faults"]) or "no faults"
        if metrics.saturated_cycles:
            faults += f", torque at the limit in {metrics.saturated_cycles} cycles"
        axes.set_title(
            f"{label}, worst draw {scenario.name}: mass ×{p.mass:.2f}, friction "
            f"×{p.friction:.2f}, stiffness ×{p.stiffness:.2f}, Kw {scenario.material_factor:.2f}"
            f"; peak {run.summary['tracking_error_peak_mm'] * 1e3:.1f} µm; {faults}",
            fontsize=9)
        axes.grid(alpha=0.3)
    if shared is not None:
        figure.axes[-2].set_xlabel("time, s")
    figure.savefig(path, dpi=110)
    return path
