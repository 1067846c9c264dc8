"""The synthetic RGB-D camera: geometry against cv2.projectPoints, depth, defects, scene helpers."""
import math

import cv2
import numpy as np
import pytest

from perception.segment import red_mask
from perception.settings import PerceptionSettings, SegmentationSettings, SyntheticSettings
from perception.sources.synthetic import SyntheticCamera, attachments_for, robot1_position, true_shape
from planner.catenary import Catenary
from planner.frames import tool_y_axis, world_to_parabola

L = 2.8
CLEAN = PerceptionSettings(synthetic=SyntheticSettings(depth_noise=0.0, dropout=0.0, mixed_pixels=0.0, glints=0))


@pytest.fixture(scope="module")
def scene():
    psi = 0.7
    a1, a2 = attachments_for([1.0, -2.0, 0.1], 1.5, psi, L)
    cam = SyntheticCamera(CLEAN)
    T = cam.camera_pose(robot1_position(a1), psi)
    return cam, T, a1, a2, psi


def test_rope_pixels_are_where_opencv_projects_the_catenary(scene):
    cam, T, a1, a2, _ = scene
    frame = cam.render(T, a1, a2, L, rng=0)
    pts = Catenary.between(a1, a2, L).points(200)
    R_cw = T[:3, :3].T
    rvec, _ = cv2.Rodrigues(R_cw)
    tvec = -R_cw @ T[:3, 3]
    uv, _ = cv2.projectPoints(pts, rvec, tvec, frame.K, None)
    uv = uv.reshape(-1, 2)
    z_cam = (pts - T[:3, 3]) @ T[:3, :3][:, 2]
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < 639) & (uv[:, 1] >= 0) & (uv[:, 1] < 479) & (z_cam > 0.3)
    assert inside.sum() > 40  # the camera sees a good part of the rope
    mask = red_mask(frame.rgb, SegmentationSettings(stride=1))
    u, v = np.round(uv[inside]).astype(int).T
    assert (mask[v, u] > 0).mean() > 0.95
    depth = frame.depth[v, u] * frame.depth_scale
    # the tube's near surface is up to one radius in front of its axis
    assert np.all(np.abs(depth - z_cam[inside] + 0.004) < 0.012)


def test_camera_looks_to_the_right_towards_robot_2_and_45_degrees_down(scene):
    _, T, a1, a2, psi = scene
    forward = T[:3, 2]
    assert math.degrees(math.asin(-forward[2])) == pytest.approx(45.0, abs=1e-9)
    right_of_robot = -tool_y_axis(psi)  # body -y: from robot 1 towards robot 2
    horiz = forward[:2] / np.linalg.norm(forward[:2])
    assert horiz @ right_of_robot[:2] == pytest.approx(1.0, abs=1e-9)
    assert (a2 - a1)[:2] @ horiz > 0
    # image x axis horizontal, image y axis pointing down-ish
    assert abs(T[2, 0]) < 1e-12 and T[2, 1] < 0


def test_depth_misalignment_shifts_depth_only(scene):
    cam, T, a1, a2, _ = scene
    f0 = cam.render(T, a1, a2, L, rng=5)
    f1 = cam.render(T, a1, a2, L, rng=5, depth_shift_px=(1, 0))
    assert np.array_equal(f0.rgb, f1.rgb)
    assert np.array_equal(f1.depth[:, 1:], f0.depth[:, :-1]) and not f1.depth[:, 0].any()


def test_defects_noise_dropouts_and_no_red_background():
    psi = 0.0
    a1, a2 = attachments_for([0, 0, 0.1], 1.5, psi, L)
    s = SyntheticSettings(depth_noise=0.0025, dropout=0.05, mixed_pixels=0.5, glints=80)
    cam = SyntheticCamera(PerceptionSettings(synthetic=s))
    clean = SyntheticCamera(CLEAN)
    T = cam.camera_pose(robot1_position(a1), psi)
    for bg in ("water", "grass"):
        f = cam.render(T, a1, a2, L, background=bg, show_rope=False, rng=1)
        assert not red_mask(f.rgb, SegmentationSettings()).any()  # glints, water, grass are not red
        ref = clean.render(T, a1, a2, L, background=bg, show_rope=False, rng=1)
        valid = (f.depth > 0) & (ref.depth > 0)
        assert 0.90 < valid.mean() < 0.97
        z = ref.depth[valid] * 1e-3
        err = (f.depth[valid].astype(float) - ref.depth[valid]) * 1e-3
        far, near = z > np.percentile(z, 80), z < np.percentile(z, 20)
        # noise grows with range: σ = 0.0025 z²
        assert err[far].std() / err[near].std() == pytest.approx(
            np.sqrt(np.mean(z[far] ** 4) / np.mean(z[near] ** 4)), rel=0.15)


def test_attachments_put_the_catenary_middle_at_the_hook():
    hook = np.array([2.0, 1.0, 0.1])
    a1, a2 = attachments_for(hook, 1.3, -2.0, L)
    np.testing.assert_allclose(Catenary.between(a1, a2, L).middle, hook, atol=1e-9)
    np.testing.assert_allclose((a1 - a2)[:2] / 1.3, tool_y_axis(-2.0)[:2], atol=1e-12)


def test_true_shape_is_the_parabola_of_length_L_through_both_ends():
    """The servo's and the planner's shape (issue 14): through A1 and A2, arc length L (the model's own
    arc length, mission.servo_model.arc_length, and an independent quadrature)."""
    from mission.servo_model import arc_length, shape_from_attachments

    a1, a2 = attachments_for([0, 0, 0.1], 1.4, 0.3, L)
    a2 = a2 + [0, 0, 0.15]
    ts = true_shape(a1, a2, L)
    y_b, z_b = world_to_parabola(a2[None], a1, ts["psi"])[0, 1:]
    assert ts["a"] * y_b**2 + ts["b"] * y_b == pytest.approx(z_b, abs=1e-12)
    assert arc_length(ts["a"], ts["b"], y_b) == pytest.approx(L, rel=1e-9)
    y = np.linspace(y_b, 0.0, 200001)
    slope = 2 * ts["a"] * y + ts["b"]
    assert np.trapezoid(np.sqrt(1 + slope**2), y) == pytest.approx(L, rel=1e-6)
    assert (ts["a"], ts["b"], ts["psi"]) == pytest.approx(shape_from_attachments(a1, a2, L), abs=1e-12)


def test_true_shape_of_a_swung_rope_is_its_plane_parabola_seen_in_frame_P():
    """A rope swung about A1-A2: the parabola of length L in its own plane, z_P = cos(swing)·z_plane
    (equal heights: the plane's trace is the A1-A2 line, its in-plane up vector is tilted by the swing)."""
    from mission.servo_model import shape_from_attachments

    a1, a2 = attachments_for([0, 0, 0.1], 1.4, 0.3, L)
    swing = math.radians(8.0)
    ts = true_shape(a1, a2, L, swing=swing, psi=0.3)
    a, b, _ = shape_from_attachments(a1, a2, L)
    assert ts["a"] == pytest.approx(a * math.cos(swing), rel=1e-9)
    assert ts["b"] == pytest.approx(b * math.cos(swing), rel=1e-9)
