"""The ram section model: its formula against hand figures, its dimensions from the paper."""

from __future__ import annotations

import pytest

from tools.ram_stress import (
    PAPER_STRESS_MPA,
    RAM_INERTIA_KG_M2,
    RAM_MASS_KG,
    RamSection,
    compare,
    equivalent_box,
    paper_ram_section,
)


def test_box_section_stress_by_hand() -> None:
    # 400 wide x 300 deep, 20 mm wall: A = 0.12 - 0.36*0.26 = 0.0264 m²;
    # I = (0.4*0.3³ - 0.36*0.26³)/12 = (0.0108 - 0.00632736)/12 = 3.72720e-4 m⁴;
    # W = I/0.15 = 2.48480e-3 m³. F = 100 kN at e = 0.2 m:
    # axial 1e5/0.0264 = 3.7879 MPa, bending 2e4/2.4848e-3 = 8.0489 MPa.
    section = RamSection(width_m=0.4, depth_m=0.3, wall_m=0.02, pull_offset_m=0.2)
    assert section.area_m2 == pytest.approx(0.0264)
    assert section.second_moment_m4 == pytest.approx(3.72720e-4, rel=1e-5)
    stress = section.stress(100e3)
    assert stress.axial_mpa == pytest.approx(3.7879, rel=1e-4)
    assert stress.bending_mpa == pytest.approx(8.0489, rel=1e-4)
    assert stress.total_mpa == pytest.approx(11.8368, rel=1e-4)
    assert section.stress(-100e3) == stress  # a push the same as a pull


def test_no_offset_is_axial_only_and_stress_is_linear_in_force() -> None:
    centred = RamSection(0.4, 0.3, 0.02, 0.0)
    assert centred.stress(50e3).bending_mpa == 0.0
    offset = RamSection(0.4, 0.3, 0.02, 0.25)
    assert offset.stress(90e3).total_mpa == pytest.approx(3 * offset.stress(30e3).total_mpa)


def test_equivalent_box_reproduces_the_moments() -> None:
    a, b, c = equivalent_box(RAM_MASS_KG, RAM_INERTIA_KG_M2)
    ixx, iyy, izz = (RAM_MASS_KG * (p * p + q * q) / 12 for p, q in ((b, c), (a, c), (a, b)))
    assert (ixx, iyy, izz) == pytest.approx(RAM_INERTIA_KG_M2)
    assert (a, b, c) == pytest.approx((0.508, 0.420, 1.077), abs=1e-3)


def test_moments_of_no_box_and_walls_that_do_not_fit_are_refused() -> None:
    with pytest.raises(ValueError, match="not those of a box"):
        equivalent_box(100.0, (1.0, 1.0, 5.0))
    with pytest.raises(ValueError, match="does not fit"):
        RamSection(0.4, 0.3, 0.15, 0.2)


def test_the_paper_ram_bends_on_its_weak_axis_and_sits_far_below_the_fea_peak() -> None:
    section = paper_ram_section()
    assert section.depth_m < section.width_m  # the offset across the smaller side
    stress = section.stress(80e3 + RAM_MASS_KG * 9.81)
    assert 1.0 < stress.total_mpa < 20.0  # nominal: a few MPa in a 0.5 m steel box
    assert compare(section) == pytest.approx(PAPER_STRESS_MPA / stress.total_mpa)
    assert paper_ram_section(wall_m=0.010).stress(80e3).total_mpa > stress.total_mpa
