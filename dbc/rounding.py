"""``round`` of a float to an int, the one the cycle calls to put a value on the bus, and the
wrap of an int to a signed 32-bit object's range.

In pure Python :func:`round_int` is the builtin ``round``. Compiled code calls a builtin by
looking it up on the ``builtins`` module and making a generic call, and ``round`` then looks up
the float's ``__round__``. The compiled build keeps the native definition below (see
:data:`NATIVE`), so the cycle rounds without a lookup or a Python object. Both give the same
int for every float (the nearest, ties to even) and the same error for NaN and the infinities.
"""

from __future__ import annotations

import math
from typing import Final


def round_int(value: float) -> int:
    """``round(value)``: the int nearest ``value``, ties to the even one.

    ``value - floor`` is exact: below 2**52 both have the same binade's spacing or finer, above
    it every float is whole and the rest is 0.
    """
    floor = math.floor(value)  # ValueError for NaN, OverflowError for an infinity, as round's
    rest = value - floor
    if rest > 0.5 or (rest == 0.5 and floor & 1):
        return floor + 1
    return floor


def int32(value: int) -> int:
    """``value`` as a signed 32-bit object holds it (INTEGER32: wrapped, not clamped)."""
    return (value + 0x8000_0000) % 0x1_0000_0000 - 0x8000_0000


ROUND_INT_WRITTEN_OUT: Final = round_int
"""The definition above, in either build: what the tests hold to the builtin."""

NATIVE = not hasattr(round_int, "__code__")
"""This module runs compiled: :func:`round_int` is native code, not a Python function. The
compiled build's mypyc is passed ``--always-true NATIVE`` (setup.py), so it compiles no code
under ``if not NATIVE``: only the native definition is called."""

if not NATIVE:  # pure Python: the builtin, faster there than any function written here
    round_int = round  # type: ignore[assignment]
