"""The rope frames of planner/frames.py against the conventions of DESIGN.md §2, built by hand."""
import numpy as np
import pytest

from planner.frames import (
    R_world_tool, parabola_to_world, planned_parabola_in_P, psi_from_attachments, tool_y_axis,
    world_to_parabola, wrap_angle,
)


def test_tool_axes_are_travel_left_up():
    # travelling north (ψ = 0): x_T = north, y_T = west (W's +y), z_T up
    assert np.allclose(R_world_tool(0.0), np.eye(3))
    # travelling west (ψ = +90°): x_T = +y_W, y_T = z × x_T = -x_W (south)
    R = R_world_tool(np.pi / 2)
    assert np.allclose(R[:, 0], [0, 1, 0], atol=1e-12) and np.allclose(R[:, 1], [-1, 0, 0], atol=1e-12)
    assert np.allclose(np.cross(R[:, 2], R[:, 0]), R[:, 1])
    assert np.allclose(tool_y_axis(np.pi / 2), R[:, 1])
    assert R_world_tool(np.array([0.1, 0.2, 0.3])).shape == (3, 3, 3)


@pytest.mark.parametrize("psi", [-3.0, -1.0, 0.0, 0.7, 2.5])
def test_yaw_from_attachments_recovers_psi_and_is_order_sensitive(psi):
    hook = np.array([1.0, -2.0, 0.0])
    a1 = hook + 0.8 * tool_y_axis(psi) + [0, 0, 1.2]
    a2 = hook - 0.8 * tool_y_axis(psi) + [0, 0, 1.1]
    assert wrap_angle(psi_from_attachments(a1, a2) - psi) == pytest.approx(0, abs=1e-12)
    assert abs(wrap_angle(psi_from_attachments(a2, a1) - psi)) == pytest.approx(np.pi, abs=1e-12)
    batch = psi_from_attachments(np.stack([a1, a1]), np.stack([a2, a2]))
    assert np.allclose(wrap_angle(batch - psi), 0, atol=1e-12)


def test_planned_parabola_in_P_passes_through_both_ends_with_vertex_at_the_hook():
    a_ref, d, psi = 1.7, 1.4, 0.4
    a, b, c = planned_parabola_in_P(a_ref, d)
    hook = np.array([3.0, 1.0, 0.0])
    a1 = hook + d / 2 * tool_y_axis(psi) + [0, 0, a_ref * d**2 / 4]
    a2 = hook - d / 2 * tool_y_axis(psi) + [0, 0, a_ref * d**2 / 4]
    pts_P = world_to_parabola(np.stack([a1, a2, hook]), a1, psi)
    assert np.allclose(pts_P[0], 0) and np.allclose(pts_P[1], [0, -d, 0], atol=1e-12)
    for _, y, z in pts_P:
        assert a * y**2 + b * y + c == pytest.approx(z, abs=1e-12)
    assert np.allclose(parabola_to_world(pts_P, a1, psi), [a1, a2, hook])


def test_wrap_angle():
    assert wrap_angle(np.pi) == pytest.approx(-np.pi)
    assert wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)
    assert np.allclose(wrap_angle(np.array([7.0, -7.0])), [7 - 2 * np.pi, -7 + 2 * np.pi])
