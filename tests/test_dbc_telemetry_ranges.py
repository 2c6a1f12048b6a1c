"""CTRL_ASMPID's gain signals: the law's units, ranges that hold the controller's gain bounds."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import cantools
import pytest
from cantools.database.can import Signal

from controller_fw.control.asmpid import AsmpidParams
from dbc.dbc_file import DBC_PATH, SI_DBC_PATH

GAINS = {"kp": "GainKP", "ki": "GainKI", "kd": "GainKD"}
UNITS = {"GainKP": "permille*s/mm", "GainKI": "permille/mm", "GainKD": "permille*s^2/mm"}
"""u in per-mille, s in mm/s: u = KP·s + KI·∫s + KD·ds/dt (controller_fw.control.asmpid)."""


def _signals(path: object) -> dict[str, Signal]:
    db = cantools.database.load_file(str(path))
    assert isinstance(db, cantools.database.can.Database)
    return {s.name: s for s in db.get_message_by_name("CTRL_ASMPID").signals}


def _bounds(params: AsmpidParams) -> dict[str, tuple[float, float, float]]:
    """(low bound, initial gain, high bound) per gain, from the dataclass's own fields."""
    names = {field.name for field in dataclasses.fields(params)}
    out = {}
    for gain in GAINS:
        assert f"{gain}_bounds" in names and f"{gain}0" in names
        low, high = getattr(params, f"{gain}_bounds")
        out[gain] = (low, getattr(params, f"{gain}0"), high)
    return out


@pytest.mark.parametrize("path", [DBC_PATH, SI_DBC_PATH], ids=["raw", "si"])
def test_gain_ranges_cover_the_default_bounds(path: object) -> None:
    signals = _signals(path)
    for gain, (low, initial, high) in _bounds(AsmpidParams()).items():
        signal = signals[GAINS[gain]]
        assert signal.minimum is not None and signal.maximum is not None
        assert math.isfinite(low) and math.isfinite(high)
        assert signal.minimum <= low and high <= signal.maximum, (
            f"{signal.name} [{signal.minimum}, {signal.maximum}] does not hold "
            f"{gain}_bounds ({low}, {high})")
        # one bit is a small part of the starting gain: the adaptation shows
        assert signal.scale <= 0.01 * initial, f"{signal.name}: {signal.scale} per bit"


@pytest.mark.parametrize("path", [DBC_PATH, SI_DBC_PATH], ids=["raw", "si"])
def test_gain_units_are_those_of_the_law(path: object) -> None:
    signals = _signals(path)
    assert {name: signals[name].unit for name in UNITS} == UNITS
    assert signals["SlidingSurface"].unit == "mm/s"


def test_the_plain_law_starts_inside_the_ranges_and_may_go_negative() -> None:
    signals = _signals(DBC_PATH)
    for gain, (low, initial, _) in _bounds(AsmpidParams.paper()).items():
        signal = signals[GAINS[gain]]
        assert signal.minimum is not None and signal.maximum is not None
        assert signal.minimum <= initial <= signal.maximum
        if low < 0 and gain != "kp":  # dK̂P/dt = γ·b·s² >= 0: K̂P never falls below K̂P0
            assert signal.minimum < 0 and signal.is_signed


def test_cantools_dumps_both_dbc_files() -> None:
    for path in (DBC_PATH, SI_DBC_PATH):
        result = subprocess.run([sys.executable, "-m", "cantools", "dump", str(path)],
                                capture_output=True, text=True, check=False, timeout=120)
        assert result.returncode == 0, result.stderr
        assert "CTRL_ASMPID" in result.stdout and "GainKI" in result.stdout
