"""The cycle's ``round_int`` is the builtin ``round`` for every float, in either build."""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from dbc.rounding import ROUND_INT_WRITTEN_OUT, int32, round_int

ROUNDERS = pytest.mark.parametrize("rounder", [ROUND_INT_WRITTEN_OUT, round_int],
                                   ids=["written-out", "round_int"])


@ROUNDERS
@settings(max_examples=3000, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False))
@example(0.5).via("a tie at zero")
@example(-0.5).via("a negative tie")
@example(2.5).via("a tie down to even")
@example(-3.5).via("a negative tie down to even")
@example(2.0**52 - 0.5).via("the last tie below 2**52")
@example(2.0**53 + 2).via("a whole float above 2**53")
@example(-0.0).via("negative zero")
@example(4.999999999999999).via("just below a half")
def test_round_int_is_round(rounder: object, value: float) -> None:
    assert callable(rounder)
    got = rounder(value)
    assert type(got) is int
    assert got == round(value)


@ROUNDERS
@given(st.integers(min_value=-(2**40), max_value=2**40))
def test_ties_go_to_even(rounder: object, whole: int) -> None:
    assert callable(rounder)
    assert rounder(whole + 0.5) == round(whole + 0.5)
    assert rounder(whole + 0.5) % 2 == 0


@ROUNDERS
@pytest.mark.parametrize(("value", "error"), [(math.nan, ValueError), (math.inf, OverflowError),
                                             (-math.inf, OverflowError)])
def test_non_finite_raises_as_round_does(rounder: object, value: float,
                                         error: type[Exception]) -> None:
    assert callable(rounder)
    with pytest.raises(error):
        round(value)
    with pytest.raises(error):
        rounder(value)


@pytest.mark.parametrize(("value", "wrapped"), [
    (0, 0), (2**31 - 1, 2**31 - 1), (2**31, -(2**31)), (-(2**31), -(2**31)),
    (-(2**31) - 1, 2**31 - 1), (2**32 + 5, 5), (-1, -1)])
def test_int32_wraps_as_a_signed_32_bit_object(value: int, wrapped: int) -> None:
    assert int32(value) == wrapped
