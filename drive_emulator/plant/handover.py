"""The payload two axes hand over to each other: the broach between lift and ram.

The one piece of plant state two axes share (docs/plant.md): each axis's plant reports its
load position as it advances and moves the payload's mass while it holds it.
"""

from __future__ import annotations

import math

from drive_emulator.plant.checks import PlantParameterError, finite, in_range

__all__ = ["PayloadHandover", "PayloadSide"]


class PayloadHandover:
    """A payload (the broach) two axes hand over to each other (DESIGN §1, steps 2–3).

    It rides on the *retriever* (the lift's retrieving head) until the *puller* (the ram's
    pulling head) engages it, then on the puller until the retriever takes it back: engaged
    when both axes are within ``tolerance_m`` of their ``engage_m`` positions, retrieved when
    both are within it of their ``retrieve_m`` positions. Each axis reports its load position
    as it advances (:meth:`PayloadSide.report`); the other axis's position is the one it
    reported last, at most one drive cycle old. Until both have reported, nothing moves.

    Args:
        mass_kg: the payload's mass.
        engage_m: (puller, retriever) load positions where the puller engages it.
        retrieve_m: (puller, retriever) load positions where the retriever takes it back.
        tolerance_m: how close to those positions both axes must be.
        on_puller: where the payload is at power-on (default: on the retriever).
    """

    __slots__ = ("_positions", "engage_m", "mass_kg", "on_puller", "puller", "retrieve_m",
                 "retriever", "tolerance_m")

    def __init__(self, mass_kg: float, engage_m: tuple[float, float],
                 retrieve_m: tuple[float, float], tolerance_m: float = 0.001,
                 on_puller: bool = False) -> None:
        owner = "PayloadHandover"
        in_range(owner, "mass_kg", mass_kg, 0.0)
        in_range(owner, "tolerance_m", tolerance_m, 0.0, low_open=True)
        for name, pair in (("engage_m", engage_m), ("retrieve_m", retrieve_m)):
            if len(pair) != 2:
                raise PlantParameterError(name, f"{owner}.{name} must be (puller, retriever)")
            for value in pair:
                finite(owner, name, value)
        self.mass_kg = float(mass_kg)
        self.engage_m = (float(engage_m[0]), float(engage_m[1]))
        self.retrieve_m = (float(retrieve_m[0]), float(retrieve_m[1]))
        self.tolerance_m = float(tolerance_m)
        self.on_puller = bool(on_puller)
        self._positions = [math.nan, math.nan]
        self.puller = PayloadSide(self, 0)
        self.retriever = PayloadSide(self, 1)

    def report(self, index: int, position_m: float) -> bool:
        """Axis ``index`` (0 puller, 1 retriever) is at ``position_m``: hand over if due;
        returns whether the puller holds the payload now."""
        positions = self._positions
        positions[index] = position_m
        tolerance = self.tolerance_m
        target = self.retrieve_m if self.on_puller else self.engage_m
        if abs(positions[0] - target[0]) <= tolerance and (
                abs(positions[1] - target[1]) <= tolerance):
            self.on_puller = not self.on_puller
        return self.on_puller


class PayloadSide:
    """One axis's side of a :class:`PayloadHandover` (0 puller, 1 retriever)."""

    __slots__ = ("handover", "index")

    def __init__(self, handover: PayloadHandover, index: int) -> None:
        self.handover = handover
        self.index = index

    @property
    def carried(self) -> bool:
        """This axis holds the payload now."""
        return self.handover.on_puller is (self.index == 0)

    def report(self, position_m: float) -> bool:
        """This axis is at ``position_m``; returns whether it holds the payload now."""
        index = self.index
        return self.handover.report(index, position_m) is (index == 0)
