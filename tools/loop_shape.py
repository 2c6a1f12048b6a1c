"""The rule that shapes every control law's default gains, the same for all three laws.

A law's *shape* is the ratios between its gains (:data:`SHAPE_NAMES`); its *size* the one
loop-gain factor of :func:`tools.loop_analysis.scaled`. For a shape:

1. **size**: the loop gain that puts the peak sensitivity at
   Ms = :data:`~tools.loop_analysis.MS_TARGET` (1.8), the largest over the positions of the
   cut (:data:`~tools.loop_analysis.CUT_POSITIONS_M`): the common size of the three laws;
2. **admitted** if the complementary-sensitivity peak at that size is Mt ≤ :data:`MT_LIMIT`
   (1.5) at every position;
3. **score**: the integrated absolute error (IAE, mm·s) of that loop after a step of
   :data:`LOAD_STEP_N` resisting the ram (one roughing tooth), over
   :data:`LOAD_STEP_WINDOW_S`, at the position of the cut where it is the largest.

The rule's shape is the admitted one with the smallest score (:func:`best_shape`). IAE after
a load step is the criterion of load-disturbance design (Åström and Hägglund, *Advanced PID
Control*, ch. 6): the cut is a train of force steps, and the part's surface records the error
they leave. Nothing in it comes from a bench run: the model is
:class:`~tools.loop_analysis.LoopPlant`.

``python -m tools.loop_shape`` prints each default law's score beside the rule's best shape
(docs/control.md §2 gives the derivation).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Final

import numpy as np
from scipy import optimize

from controller_fw.control.asmpid import AsmpidParams
from controller_fw.control.cascade import CascadeParams
from controller_fw.control.pid import PidParams
from tools.loop_analysis import (
    MS_TARGET,
    MS_TOLERANCE,
    CutLoops,
    FloatArray,
    LawParams,
    LoopPlant,
    cut_plants,
    gain_factor_for_ms,
    law_margins,
    law_name,
    load_step_error_mm,
    scaled,
)

MT_LIMIT: Final = 1.5
"""The largest complementary-sensitivity peak max |T| a default law may have: 3.5 dB of
resonance peak in the set-point and noise response."""

LOAD_STEP_N: Final = 13e3
"""The load step of the score: one roughing tooth's force at the screw, N (160 ‰ of torque)."""

LOAD_STEP_WINDOW_S: Final = 0.5
"""The time after the step the IAE is taken over, s (every default law settles within it)."""

SHAPE_NAMES: Final = {
    "asmpid": ("lambda_1_s", "ki_over_kp_1_s", "kd_over_kp_s"),
    "pid": ("ki_over_kp_1_s", "kd_over_kp_s"),
    "cascade": ("kv_1_s", "tn_s"),
}
"""The ratios that make each law's shape. ASMPID: the surface's λ and K̂I0, K̂D0 over its
proportional gain on s, K̂P0 + η/Φ (the boundary layer's share of it and the gain bounds'
ratios to the initial gains kept). PID: KI/KP and KD/KP. Cascade: the position loop's kv and
the velocity loop's Tn = KVP/KVI (the feed-forwards act outside the loop)."""


@dataclass(frozen=True)
class ShapeScore:
    """One shape of a law at the rule's size.

    Attributes:
        params: the law at the rule's loop gain.
        factor: that loop gain over the one of the shape as given.
        ms: its largest peak sensitivity over the cut.
        mt: its largest complementary-sensitivity peak over the cut.
        iae_mm_s: the score: IAE after the load step, the worst position of the cut.
        peak_error_mm: the largest error after the load step, the worst position.
    """

    params: LawParams
    factor: float
    ms: float
    mt: float
    iae_mm_s: float
    peak_error_mm: float

    @property
    def shape(self) -> dict[str, float]:
        """The ratios of :data:`SHAPE_NAMES` of :attr:`params`."""
        return shape_of(self.params)


def shape_of(params: LawParams) -> dict[str, float]:
    """The shape of ``params``: its ratios by name (:data:`SHAPE_NAMES`)."""
    if isinstance(params, AsmpidParams):
        kp = _asmpid_proportional(params)
        return {"lambda_1_s": params.lambda_1_s, "ki_over_kp_1_s": params.ki0 / kp,
                "kd_over_kp_s": params.kd0 / kp}
    if isinstance(params, PidParams):
        kp = params.kp_permille_per_mm
        return {"ki_over_kp_1_s": params.ki_permille_per_mm_per_s / kp,
                "kd_over_kp_s": params.kd_permille_s_per_mm / kp}
    return {"kv_1_s": params.kv_1_s,
            "tn_s": params.kvp_permille_s_per_mm / params.kvi_permille_per_mm}


def with_shape(params: LawParams, shape: dict[str, float]) -> LawParams:
    """``params`` with the ratios of ``shape`` (names of :data:`SHAPE_NAMES`, each > 0) and
    its proportional gain kept; a name left out keeps its ratio."""
    name = law_name(params)
    unknown = sorted(set(shape) - set(SHAPE_NAMES[name]))
    if unknown:
        raise ValueError(f"{name} has no shape ratio {', '.join(unknown)}: "
                         f"expected {', '.join(SHAPE_NAMES[name])}")
    bad = sorted(key for key, value in shape.items() if not (math.isfinite(value) and value > 0))
    if bad:
        raise ValueError(f"shape ratios must be finite and > 0: {', '.join(bad)}")
    ratios = {**shape_of(params), **shape}
    if isinstance(params, AsmpidParams):
        kp = _asmpid_proportional(params)
        ki0, kd0 = ratios["ki_over_kp_1_s"] * kp, ratios["kd_over_kp_s"] * kp
        return replace(params, lambda_1_s=ratios["lambda_1_s"], ki0=ki0, kd0=kd0,
                       ki_bounds=_rescaled(params.ki_bounds, params.ki0, ki0),
                       kd_bounds=_rescaled(params.kd_bounds, params.kd0, kd0))
    if isinstance(params, PidParams):
        kp = params.kp_permille_per_mm
        return replace(params, ki_permille_per_mm_per_s=ratios["ki_over_kp_1_s"] * kp,
                       kd_permille_s_per_mm=ratios["kd_over_kp_s"] * kp)
    return replace(params, kv_1_s=ratios["kv_1_s"],
                   kvi_permille_per_mm=params.kvp_permille_s_per_mm / ratios["tn_s"])


def _asmpid_proportional(params: AsmpidParams) -> float:
    """ASMPID's proportional gain on s in the boundary layer: K̂P0 + η/Φ."""
    phi = params.boundary_layer_mm_s
    return params.kp0 + (0.0 if phi is None else params.eta_permille / phi)


def _rescaled(bounds: tuple[float, float], old: float, new: float) -> tuple[float, float]:
    """Bounds kept in proportion to an initial gain that moves from ``old`` to ``new``."""
    if old == 0.0:
        return bounds
    return bounds[0] * new / old, bounds[1] * new / old


def score(params: LawParams, plants: tuple[LoopPlant, ...] | None = None) -> ShapeScore:
    """The shape of ``params`` at Ms = 1.8 over the cut, with its score (IAE after the load
    step) and its Mt (the rule admits the shape if Mt ≤ :data:`MT_LIMIT`).

    Raises:
        ValueError: no loop gain puts the shape at Ms = 1.8 (see
            :func:`~tools.loop_analysis.gain_factor_for_ms`).
    """
    plants = plants or cut_plants()
    factor = gain_factor_for_ms(params, MS_TARGET, plants)
    sized = scaled(params, factor)
    ms, mt = CutLoops(sized, plants).peaks(1.0)
    steps = [load_step_error_mm(sized, plant, force_n=LOAD_STEP_N,
                                duration_s=LOAD_STEP_WINDOW_S) for plant in plants]
    iae = max(float(np.sum(np.abs(e))) * plant.sample_time_s
              for e, plant in zip(steps, plants, strict=True))
    peak = max(float(np.max(np.abs(e))) for e in steps)
    return ShapeScore(sized, factor, ms, mt, iae, peak)


def best_shape(params: LawParams, plants: tuple[LoopPlant, ...] | None = None,
               tolerance: float = 1e-3) -> ShapeScore:
    """The rule's shape for the law of ``params``: the smallest IAE at Ms = 1.8 with
    Mt ≤ 1.5, searched from the present shape (COBYLA over the logarithms of the ratios,
    the Mt limit as its constraint).

    ``tolerance`` is the final step in the logarithms (1e-3: 0.1 % in each ratio).

    Raises:
        ValueError: a ratio of ``params`` is 0 (its logarithm is the search's
            coordinate), or the search ends on a shape the rule does not admit.
    """
    plants = plants or cut_plants()
    names = SHAPE_NAMES[law_name(params)]
    start = shape_of(params)
    zero = [name for name in names if not start[name] > 0.0]
    if zero:
        raise ValueError(f"the shape search for {law_name(params)} needs every ratio > 0: "
                         f"{', '.join(zero)} is {start[zero[0]]:g}")
    origin = np.log([start[name] for name in names])
    scores: dict[tuple[float, ...], ShapeScore | None] = {}

    def scored(point: FloatArray) -> ShapeScore | None:
        key = tuple(float(v) for v in point)
        if key not in scores:
            try:
                scores[key] = score(with_shape(
                    params, dict(zip(names, np.exp(point).tolist(), strict=True))), plants)
            except ValueError:
                scores[key] = None
        return scores[key]

    def iae_um_s(point: FloatArray) -> float:
        found = scored(point)
        return 1e6 if found is None else found.iae_mm_s * 1e3

    def mt_room(point: FloatArray) -> float:
        found = scored(point)
        return -1.0 if found is None else MT_LIMIT - found.mt

    result = optimize.minimize(iae_um_s, origin, method="COBYLA",
                               constraints=[{"type": "ineq", "fun": mt_room}],
                               options={"rhobeg": 0.2, "tol": tolerance, "maxiter": 2000})
    best = scored(np.asarray(result.x))
    if best is None or best.mt > MT_LIMIT * (1.0 + 1e-3):
        raise ValueError(f"the shape search for {law_name(params)} ended outside the rule "
                         f"({result.message})")
    return best


def kd_bound(params: AsmpidParams, plants: tuple[LoopPlant, ...] | None = None) -> float:
    """The upper bound for ASMPID's adaptive K̂D: the K̂D at which the loop, K̂P and K̂I at
    their initial values, reaches the edge of the comparison's band,
    Ms = MS_TARGET·(1 + MS_TOLERANCE), at the least robust position of the cut.

    γD·s·ds/dt pumps K̂D up over every stroke (s and ds/dt share their sign while the error
    grows); the bound keeps the adaptation from carrying the loop out of the robustness the
    three laws are compared at.

    Raises:
        ValueError: K̂D0 is already past the band's edge, or no K̂D up to 10·K̂D0 reaches it.
    """
    plants = plants or cut_plants()
    edge = MS_TARGET * (1.0 + MS_TOLERANCE)

    def excess(kd: float) -> float:
        found = [law_margins(params, plant, (params.kp0, params.ki0, kd)) for plant in plants]
        return min(max(m.ms if m.stable else math.inf for m in found), 1e6) - edge

    low, high = params.kd0, 10.0 * params.kd0
    if excess(low) >= 0.0 or excess(high) <= 0.0:
        raise ValueError(f"no K̂D in [{low:g}, {high:g}] puts ASMPID at Ms {edge:.3g}")
    return float(optimize.brentq(excess, low, high, xtol=1e-6 * params.kd0))


def _describe(result: ShapeScore) -> str:
    shape = ", ".join(f"{key} {value:.4g}" for key, value in result.shape.items())
    return (f"{shape}; factor {result.factor:.4f}; Ms {result.ms:.3f}, Mt {result.mt:.3f}; "
            f"IAE {result.iae_mm_s * 1e3:.3f} µm·s, peak {result.peak_error_mm * 1e3:.2f} µm")


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m tools.loop_shape",
        description="Each default law's score under the shaping rule beside the rule's best "
                    "shape (the smallest IAE after a 13 kN load step at Ms ≤ 1.8, Mt ≤ 1.5 "
                    "over the cut).")
    parser.parse_args(argv)
    for params in (AsmpidParams(), PidParams(), CascadeParams()):
        name = law_name(params)
        print(f"{name:8} default: {_describe(score(params))}")
        print(f"{'':8} rule:    {_describe(best_shape(params))}")


if __name__ == "__main__":
    main()
