"""The servo's rope model against independent references: quadrature, finite differences, the
planner's symmetric formulas, and the geometry of the frames."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from mission.servo_model import (
    MIN_HORIZONTAL,
    arc_length,
    interaction_matrix,
    interaction_matrix_at_shape,
    relative_from_shape,
    shape_from_attachments,
    shape_in_plane,
)
from planner import rope
from planner.frames import tool_y_axis, world_to_parabola

L = 2.8


def quad_length(a, b, y2):
    return quad(lambda y: math.hypot(1.0, 2.0 * a * y + b), min(y2, 0.0), max(y2, 0.0), epsabs=1e-13, epsrel=1e-13)[0]


def random_configs(n, seed=1, taut_margin=0.02):
    """Attachment pairs (world, m) with the rope slack: horizontal 0.3..2.7 m, heights ±0.8 m."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        a1 = rng.uniform(-5, 5, 3)
        D, z2, psi = rng.uniform(0.3, 2.7), rng.uniform(-0.8, 0.8), rng.uniform(-np.pi, np.pi)
        if math.hypot(D, z2) < L - taut_margin:
            out.append((a1, a1 - D * tool_y_axis(psi) + np.array([0, 0, z2])))
    return out


@pytest.mark.parametrize("a, b, y2", [
    (5.04, 5.04, -1.0),      # the symmetric planned shape at d = 1
    (0.9, 1.787, -2.0),
    (2.0, -1.0, -1.5),       # A2 far above A1: slopes of one sign over the span
    (0.3, 2.0, -1.0),        # slopes of one sign, the other way
    (0.0, 0.3, -2.0),        # straight line
    (1e-7, 0.1, -2.0),       # almost straight: no cancellation in the closed form
    (1e-3, -1e-4, -2.7),
    (40.0, 20.0, -0.5),      # deep loop
    (1.0, 0.5, 0.7),         # the other side of A1
])
def test_arc_length_matches_quadrature(a, b, y2):
    assert arc_length(a, b, y2) == pytest.approx(quad_length(a, b, y2), rel=1e-12, abs=1e-14)


def test_symmetric_shape_agrees_with_the_planner_rope_model():
    for d in (0.5, 1.0, 1.7, 2.5, 2.78):
        a, b = shape_in_plane(d, 0.0, L)
        u = rope.u_from_separation(d, L)
        assert a == pytest.approx(float(rope.curvature_from_u(u, L)), rel=1e-9)
        assert b == pytest.approx(a * d, rel=1e-12)  # b = +a·d in frame P (planner/frames.py)


def test_shape_passes_through_both_attachments_with_the_rope_length():
    for a1, a2 in random_configs(25):
        a, b, psi = shape_from_attachments(a1, a2, L)
        p2 = world_to_parabola(a2[None], a1, psi)[0]
        assert abs(p2[0]) < 1e-12 and p2[1] < 0  # A2 on the -y side of the plane through A1
        assert a * p2[1] ** 2 + b * p2[1] == pytest.approx(p2[2], abs=1e-12)
        assert quad_length(a, b, p2[1]) == pytest.approx(L, rel=1e-11)
        assert a > 0


def test_taut_rope_is_the_straight_chord():
    a, b = shape_in_plane(2.5, 1.5, L)  # chord 2.92 > L
    assert a == 0.0 and b == pytest.approx(-1.5 / 2.5)


def test_inverse_model_round_trip():
    for a1, a2 in random_configs(25, seed=2):
        a, b, psi = shape_from_attachments(a1, a2, L)
        assert relative_from_shape(a, b, psi, L) == pytest.approx(a2 - a1, abs=1e-11)


def finite_difference_jacobian(a1, a2, h):
    J = np.zeros((3, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        # fourth-order central differences
        s = [np.array(shape_from_attachments(a1, a2 + k * e, L)) for k in (-2, -1, 1, 2)]
        J[:, i] = (s[0] - 8 * s[1] + 8 * s[2] - s[3]) / (12 * h)
    return J


def test_interaction_matrix_matches_finite_differences():
    for a1, a2 in random_configs(20, seed=3):
        J = interaction_matrix(a1, a2, L)
        assert J == pytest.approx(finite_difference_jacobian(a1, a2, 1e-4), rel=1e-6, abs=1e-7 * np.abs(J).max())


@pytest.mark.parametrize("slack, h", [(1e-5, 1e-8), (1e-7, 1e-10)])
def test_interaction_matrix_near_taut_matches_finite_differences(slack, h):
    """Chord = (1 - slack)·L. At 1e-7 the slope interval is so narrow (w = a·D < 1e-3) that the
    closed form would cancel; the model switches to its series there. J is large: the taut rope is
    hypersensitive. The tolerance is the finite differences' own noise (the shape is ill-conditioned)."""
    psi = 0.7
    a1 = np.array([1.0, -2.0, 3.0])
    for z2 in (0.0, 0.3):
        D = math.sqrt((L * (1 - slack)) ** 2 - z2 ** 2)
        a2 = a1 - D * tool_y_axis(psi) + np.array([0, 0, z2])
        J = interaction_matrix(a1, a2, L)
        J_fd = finite_difference_jacobian(a1, a2, h)
        assert J == pytest.approx(J_fd, rel=1e-4, abs=1e-4 * np.abs(J).max())
        assert np.abs(J).max() > 0.1 / math.sqrt(slack)


def test_yaw_row_acts_only_across_the_rope():
    """ψ changes only when A2 moves along x_T (across the rope's plane), by 1/D per metre."""
    psi, D = 0.4, 1.6
    a1 = np.zeros(3)
    a2 = -D * tool_y_axis(psi) + np.array([0, 0, 0.2])
    J = interaction_matrix(a1, a2, L)
    x_T = np.array([math.cos(psi), math.sin(psi), 0.0])
    assert J[2] == pytest.approx(x_T / D, abs=1e-12)
    assert J[:2] @ x_T == pytest.approx(np.zeros(2), abs=1e-12)  # moving across keeps (a, b)


def test_jacobian_at_a_shape_is_the_jacobian_at_its_attachments():
    a1, a2 = random_configs(1, seed=4)[0]
    s = shape_from_attachments(a1, a2, L)
    assert interaction_matrix_at_shape(*s, L) == pytest.approx(interaction_matrix(a1, a2, L), rel=1e-8)


def test_taut_interaction_matrix_is_finite():
    J = interaction_matrix(np.zeros(3), np.array([L, 0.0, 0.0]), L)
    assert np.all(np.isfinite(J)) and np.abs(J).max() > 1e4


@pytest.mark.parametrize("a2, length, match", [
    ([0.0, 0.0, -1.0], L, "horizontally"),
    ([MIN_HORIZONTAL / 2, 0.0, -1.0], L, "horizontally"),
    ([1.0, 0.0, 0.0], 0.0, "rope length"),
    ([1.0, 0.0, 0.0], float("nan"), "rope length"),
])
def test_bad_inputs_name_the_cause(a2, length, match):
    with pytest.raises(ValueError, match=match):
        shape_from_attachments(np.zeros(3), np.array(a2), length)


def test_inverse_model_rejects_a_rope_above_its_ends():
    with pytest.raises(ValueError, match="a >= 0"):
        relative_from_shape(-1.0, 0.0, 0.0, L)
