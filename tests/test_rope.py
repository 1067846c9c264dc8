"""The parabola rope model against quadrature, brute force, finite differences and the exact catenary."""
import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from planner import rope
from planner.catenary import G, Catenary

L, M_ROPE, L_HOOK = 2.8, 0.25, 0.30


def quad_length(a: float, y0: float, y1: float) -> float:
    """Arc length of z = a y² between y0 and y1 by adaptive quadrature."""
    return quad(lambda y: math.sqrt(1.0 + (2.0 * a * y) ** 2), y0, y1, epsabs=0.0, epsrel=1e-11, limit=200)[0]


def curvature_for(d: float, length: float = L) -> float:
    """a such that the parabola over [-d/2, d/2] has the given length, by root-finding on quadrature."""
    return brentq(lambda a: quad_length(a, -d / 2, d / 2) - length, 1e-6, 200.0, xtol=1e-14, rtol=1e-14)


@pytest.mark.parametrize("a,d", [(5.04, 1.0), (0.894, 2.0), (1e-6, 2.5), (40.0, 0.2), (0.0, 1.3)])
def test_arc_length_matches_quadrature(a, d):
    assert rope.arc_length(a, d) == pytest.approx(quad_length(a, -d / 2, d / 2), rel=1e-11)


def test_arc_function_inverse_matches_root_finding():
    c = np.array([0.0, 1e-6, 0.3, 2.0, 17.0, 3e3])
    ref = [brentq(lambda v: float(rope.arc_function(v)) - ci, 0, 1e3, xtol=1e-15) if ci > 0 else 0.0 for ci in c]
    assert np.allclose(rope.arc_function_inverse(c), ref, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("d", [0.3, 1.0, 2.0, 2.7, 2.799])
def test_u_parametrisation_gives_the_rope_length(d):
    u = float(rope.u_from_separation(d, L))
    a = float(rope.curvature_from_u(u, L))
    assert float(rope.separation_from_u(u, L)) == pytest.approx(d, rel=1e-11)
    assert a * d == pytest.approx(u, rel=1e-11)
    # the parabola spanning d with curvature a really is L long, and a is the only such curvature
    assert quad_length(a, -d / 2, d / 2) == pytest.approx(L, rel=1e-10)
    assert a == pytest.approx(curvature_for(d), rel=1e-9)


def test_taut_and_hanging_limits():
    assert float(rope.separation_from_u(1e-12, L)) == pytest.approx(L, rel=1e-12)
    assert float(rope.u_from_separation(L, L)) == 0.0
    assert float(rope.sag_from_u(1e6, L)) == pytest.approx(L / 2, rel=1e-4)


@pytest.mark.parametrize("d", [0.6, 1.0, 2.0, 2.6])
def test_tension_is_tangent_and_carries_half_the_weight(d):
    a = curvature_for(d)
    u = a * d
    # the end slope from the sampled shape (finite difference), the vertical share m g / 2 by symmetry
    h = 1e-6
    slope = (a * (d / 2) ** 2 - a * (d / 2 - h) ** 2) / h
    angle = math.atan(slope)
    expected = (M_ROPE * G / 2) / math.sin(angle)
    assert float(rope.tension(u, M_ROPE)) == pytest.approx(expected, rel=1e-5)
    assert float(rope.horizontal_tension(u, M_ROPE)) == pytest.approx(expected * math.cos(angle), rel=1e-5)


def test_shallow_parabola_forces_approach_the_catenary():
    # the parabola is a model of the catenary; for a shallow rope the end forces agree, and the better
    # the shallower the rope (the model error shrinks with the sag)
    errors = []
    for d in (2.6, 2.7, 2.77):
        cat = Catenary.between([0, 0, 0], [d, 0, 0], L, M_ROPE)
        f1, _ = cat.end_forces()
        u = float(rope.u_from_separation(d, L))
        assert float(rope.tension(u, M_ROPE)) == pytest.approx(np.linalg.norm(f1), rel=0.035)
        errors.append(abs(float(rope.horizontal_tension(u, M_ROPE)) / abs(f1[0]) - 1))
    assert errors[0] > errors[1] > errors[2] and errors[2] < 0.01


@pytest.mark.parametrize("d", [0.5, 1.0, 1.5, 2.0, 2.7])
def test_hook_width_by_quadrature(d):
    a = curvature_for(d)
    # the middle piece of arc length L_hook spans [-x, x] with quad length L_hook
    x = brentq(lambda x: quad_length(a, -x, x) - L_HOOK, 1e-9, L_HOOK, xtol=1e-15)
    assert float(rope.hook_width(a, L_HOOK)) == pytest.approx(2 * x, rel=1e-9)
    assert float(rope.unused_width(a, L_HOOK)) == pytest.approx(L_HOOK - 2 * x, abs=1e-10)
    dh, _ = rope.hook_width_from_u(a * d, L, L_HOOK)
    assert float(dh) == pytest.approx(2 * x, rel=1e-9)


@pytest.mark.parametrize("d", [0.5, 1.0, 2.0])
def test_sag_from_the_sampled_shape(d):
    a = curvature_for(d)
    y = np.linspace(-d / 2, d / 2, 10001)
    z = a * y * y
    assert float(rope.sag(a, d)) == pytest.approx(z.max() - z.min(), rel=1e-12)
    assert float(rope.sag_from_u(a * d, L)) == pytest.approx(z.max() - z.min(), rel=1e-9)


def curvature_closed_form(d: float) -> float:
    """a for span d by root-finding on the closed-form arc length (itself checked against quadrature above)."""
    return brentq(lambda a: float(rope.arc_length(a, d)) - L, 1e-9, 1e4, xtol=1e-15, rtol=1e-15)


def _brute_sag(d_grid):
    return np.array([curvature_closed_form(d) * d * d / 4 for d in d_grid])


@pytest.mark.slow
def test_d_max_height_brute_force():
    d_grid = np.linspace(0.05, L - 1e-4, 1500)
    sag = _brute_sag(d_grid)
    h_min, z_att = 1.0, 0.12
    z_hook = np.array([0.0, 0.3, 0.6, -0.5])
    got = rope.d_max_height(z_hook, h_min, z_att, L)
    for z, dmax in zip(z_hook, got):
        ok = z + sag + z_att >= h_min
        brute = d_grid[ok].max()  # sag decreases with d: the feasible set is [0, d_max]
        assert np.all(ok[d_grid <= brute])
        assert dmax == pytest.approx(brute, abs=2 * (d_grid[1] - d_grid[0]))
        assert z + float(rope.sag_from_u(rope.u_from_separation(dmax, L), L)) + z_att == pytest.approx(h_min, abs=1e-9)
    # hook high enough: no limit; hook far too low: nothing works
    assert rope.d_max_height(np.array([2.0, -5.0]), h_min, z_att, L).tolist() == [L, 0.0]


@pytest.mark.slow
def test_d_max_roll_brute_force():
    robot_mass, phi_max = 2.0, math.radians(15)
    d_grid = np.linspace(2.0, L - 1e-4, 2000)
    # roll from the force balance on the robot: thrust balances its weight and the rope's pull
    rolls = []
    for d in d_grid:
        a = curvature_closed_form(d)
        slope = a * d  # dz/dy at the end
        t = (M_ROPE * G / 2) * math.sqrt(1 + slope * slope) / slope
        pull = np.array([t / math.sqrt(1 + slope * slope), -t * slope / math.sqrt(1 + slope * slope)])
        thrust = -(pull + np.array([0.0, -robot_mass * G]))
        rolls.append(math.atan2(abs(thrust[0]), thrust[1]))
    rolls = np.array(rolls)
    brute = d_grid[rolls <= phi_max].max()
    got = rope.d_max_roll(phi_max, M_ROPE, robot_mass, L)
    assert got == pytest.approx(brute, abs=2 * (d_grid[1] - d_grid[0]))
    u = rope.u_from_separation(got, L)
    assert float(rope.required_roll(u, M_ROPE, robot_mass)) == pytest.approx(phi_max, rel=1e-9)


@pytest.mark.parametrize("u", [0.05, 0.4, 1.0, 3.0, 8.0])
def test_derivatives_match_finite_differences(u):
    h = 1e-4 * u
    fd = lambda f: (f(u + h) - f(u - h)) / (2 * h)
    assert float(rope.separation_from_u_derivative(u, L)) == pytest.approx(fd(lambda x: float(rope.separation_from_u(x, L))), rel=1e-6)
    assert float(rope.curvature_from_u_derivative(u, L)) == pytest.approx(fd(lambda x: float(rope.curvature_from_u(x, L))), rel=1e-6)
    assert float(rope.tension_derivative(u, M_ROPE)) == pytest.approx(fd(lambda x: float(rope.tension(x, M_ROPE))), rel=1e-6)
    _, ddh = rope.hook_width_from_u(u, L, L_HOOK)
    assert float(ddh) == pytest.approx(fd(lambda x: float(rope.hook_width_from_u(x, L, L_HOOK)[0])), rel=1e-5, abs=1e-12)


def test_vectorised_over_time_steps():
    d = np.linspace(0.5, 2.7, 7)
    u = rope.u_from_separation(d, L)
    assert u.shape == (7,)
    assert np.all(np.diff(u) < 0)  # wider spans are flatter
    t = rope.tension(u, M_ROPE)
    assert np.all(np.diff(t) > 0)  # and pull harder
    assert np.allclose([rope.hook_width(float(x), L_HOOK) for x in rope.curvature_from_u(u, L)],
                       rope.hook_width(rope.curvature_from_u(u, L), L_HOOK))
