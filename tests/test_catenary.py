"""The catenary against independent facts: quadrature arc length, end points, force balance, taut ropes."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from planner.catenary import Catenary, G

ENDS = [
    ([0, 0, 0], [1.5, 0, 0]),  # level, d = 1.5
    ([0, 0, 0], [1.0, 1.0, 0.4]),  # end 2 higher, oblique
    ([2, -1, 3], [1.2, -1.5, 2.2]),  # end 2 lower
    ([0, 0, 0], [0.3, 0, 0]),  # nearly closed
]


@pytest.mark.parametrize("p1,p2", ENDS)
def test_passes_through_ends_and_has_the_length(p1, p2):
    cat = Catenary.between(p1, p2, 2.8, 0.25)
    pts = cat.points(4001)
    assert np.allclose(pts[0], p1, atol=1e-9) and np.allclose(pts[-1], p2, atol=1e-9)
    polyline = np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))
    assert polyline == pytest.approx(2.8, rel=1e-6)
    # arc length by quadrature of the analytic profile in its own plane
    z = lambda x: cat.c * (math.cosh((x - cat.x0) / cat.c) - math.cosh(cat.x0 / cat.c))
    dz = lambda x: math.sinh((x - cat.x0) / cat.c)
    assert quad(lambda x: math.sqrt(1 + dz(x) ** 2), 0, cat.h)[0] == pytest.approx(2.8, rel=1e-9)
    assert z(cat.h) == pytest.approx(p2[2] - p1[2], abs=1e-9)


@pytest.mark.parametrize("p1,p2", ENDS)
def test_end_forces_carry_the_weight_and_are_tangent(p1, p2):
    cat = Catenary.between(p1, p2, 2.8, 0.25)
    f1, f2 = cat.end_forces()
    assert np.allclose(f1 + f2, [0, 0, -0.25 * G], atol=1e-9)
    pts = cat.points(20001)
    t1 = pts[1] - pts[0]
    t2 = pts[-2] - pts[-1]
    assert np.dot(f1, t1) / (np.linalg.norm(f1) * np.linalg.norm(t1)) == pytest.approx(1, abs=1e-6)
    assert np.dot(f2, t2) / (np.linalg.norm(f2) * np.linalg.norm(t2)) == pytest.approx(1, abs=1e-6)


def test_level_rope_matches_the_textbook_sag_and_lies_below_its_ends():
    cat = Catenary.between([0, 0, 0], [1.0, 0, 0], 2.8, 0.25)
    # symmetric catenary: L = 2c sinh(d / 2c), sag = c (cosh(d / 2c) - 1)
    assert 2 * cat.c * math.sinh(0.5 / cat.c) == pytest.approx(2.8, rel=1e-12)
    sag = cat.c * (math.cosh(0.5 / cat.c) - 1)
    assert cat.lowest_point[2] == pytest.approx(-sag, abs=1e-9)
    assert cat.middle == pytest.approx(cat.lowest_point, abs=1e-9)
    assert np.all(cat.points(100)[:, 2] <= 1e-12)
    assert not cat.taut and cat.stretch == 0


def test_taut_rope_is_flagged_and_forces_stay_finite():
    cat = Catenary.between([0, 0, 0], [2.9, 0, 0], 2.8, 0.25)
    assert cat.taut and cat.stretch == pytest.approx(0.1)
    f1, _ = cat.end_forces()
    assert np.all(np.isfinite(f1)) and 10 < np.linalg.norm(f1) < 1e3


def test_vertically_aligned_ends_do_not_break():
    cat = Catenary.between([0, 0, 1.0], [0, 0, 0.0], 2.8, 0.25)
    assert np.all(np.isfinite(cat.points(10)))
    f1, f2 = cat.end_forces()
    assert np.allclose(f1 + f2, [0, 0, -0.25 * G], atol=1e-6)


def test_rejects_nonpositive_length_or_mass():
    with pytest.raises(ValueError, match="length"):
        Catenary.between([0, 0, 0], [1, 0, 0], 0.0)
    with pytest.raises(ValueError, match="mass"):
        Catenary.between([0, 0, 0], [1, 0, 0], 2.8, -1.0)
