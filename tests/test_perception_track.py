"""Issue 5 (cost): what one frame leaves the next — the image region of interest (ROI) the rope was
seen in, the rope plane's warm start, the closed-form 3x3 eigenvector — and that none of it changes
what the estimator sees: ROI frames give the whole image's estimate, a rope that leaves the ROI is
found in the same frame, and litter at the ROI's border does not cut the rope off. References:
cv2.projectPoints, the whole image's mask, np.linalg.eigh, the rendered catenary's truth."""
import dataclasses
import math

import cv2
import numpy as np
import pytest

from perception.pipeline import ROI_REFRESH, RopePipeline
from perception.plane import fit_plane_at_a1, smallest_eigenvector3
from perception.segment import red_mask
from perception.settings import PerceptionSettings, SegmentationSettings
from perception.sources.synthetic import SyntheticCamera, robot1_position
from perception.track import next_roi, segment_region
from planner.frames import wrap_angle
from tests.test_perception_warm import DT, L, _moving

SEG = SegmentationSettings(stride=2)  # the geometry below is on the stride-2 grid


# -- the region of interest ------------------------------------------------------------------------
def test_next_roi_is_the_points_pixel_bounding_box_grown_by_the_margin():
    rng = np.random.default_rng(3)
    K = np.array([[615.0, 0.0, 320.0], [0.0, 612.0, 241.0], [0.0, 0.0, 1.0]])
    R_wc = cv2.Rodrigues(np.array([0.4, -0.2, 0.9]))[0]
    t_wc = np.array([1.0, -2.0, 3.0])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_wc, t_wc
    p_C = np.column_stack([rng.uniform(-0.2, 0.2, 50), rng.uniform(-0.3, 0.3, 50), rng.uniform(1.0, 2.0, 50)])
    p_W = p_C @ R_wc.T + t_wc
    # the reference: OpenCV's projection of the world points with the world -> camera pose
    uv = cv2.projectPoints(p_W, cv2.Rodrigues(R_wc.T)[0], -R_wc.T @ t_wc, K, None)[0].reshape(-1, 2)
    roi = next_roi(p_W, T, K, (480, 640), stride=2, margin=20)
    u0, v0, u1, v1 = roi
    assert u0 % 2 == 0 and v0 % 2 == 0  # on the stride grid
    assert uv[:, 0].min() - 22 <= u0 <= uv[:, 0].min() - 20 and uv[:, 1].min() - 22 <= v0 <= uv[:, 1].min() - 20
    assert uv[:, 0].max() + 20 <= u1 <= uv[:, 0].max() + 22 and uv[:, 1].max() + 20 <= v1 <= uv[:, 1].max() + 22
    # clipped to the image; the whole image, a point behind the camera or no points: no region
    assert next_roi(p_W, T, K, (480, 640), 2, 400) is None
    wide = next_roi(p_W, T, K, (480, 640), 2, 150)
    assert wide is not None and min(wide[:2]) >= 0 and wide[2] <= 640 and wide[3] <= 480
    behind = np.vstack([p_W, t_wc - R_wc[:, 2]])
    assert next_roi(behind, T, K, (480, 640), 2, 20) is None
    assert next_roi(p_W[:0], T, K, (480, 640), 2, 20) is None
    assert next_roi(p_W, T, K, (480, 640), 2, 0) is None  # margin 0: ROIs off


def test_a_region_mask_is_the_whole_images_mask_there():
    frame = _moving(seed=21, n=1, kind="water")[0][0]
    for stride in (1, 2, 3):
        seg = SegmentationSettings(stride=stride)
        whole = red_mask(frame.rgb, seg)
        u0, v0, u1, v1 = roi = (stride * 40, stride * 10, 397, 471)
        part = red_mask(frame.rgb, seg, roi)
        i0, j0 = v0 // stride, u0 // stride
        assert part.shape == ((v1 - v0) // stride, (u1 - u0) // stride)
        assert np.array_equal(part, whole[i0:i0 + part.shape[0], j0:j0 + part.shape[1]])


def test_a_region_grows_where_red_reaches_its_border_up_to_the_whole_image():
    rgb = np.full((240, 320, 3), (40, 90, 120), np.uint8)  # water-blue, not red
    cv2.line(rgb, (150, 0), (160, 239), (200, 20, 25), 5)  # the rope, top to bottom
    roi = (120, 0, 200, 240)
    mask, out = segment_region(rgb, SEG, roi, grow=32, edge=8)
    assert out == roi  # the rope keeps off the region's borders: nothing grows
    cv2.circle(rgb, (200, 120), 15, (210, 30, 20), -1)  # red litter across the right border
    mask, out = segment_region(rgb, SEG, roi, grow=32, edge=8)
    assert out == (120, 0, 232, 240)  # grown once to the right, over the blob
    whole = red_mask(rgb, SEG)
    assert np.array_equal(mask, whole[:, 60:116])
    cv2.line(rgb, (150, 120), (319, 100), (200, 20, 25), 5)  # a red line running to the image's edge
    mask, out = segment_region(rgb, SEG, roi, grow=32, edge=8)
    assert out is None and np.array_equal(mask, red_mask(rgb, SEG))  # the whole image after 3 rounds


# -- the pipeline with regions of interest ---------------------------------------------------------
def _pair(**seg):
    with_roi = RopePipeline(PerceptionSettings(rope_length=L, segmentation=SegmentationSettings(**seg)))
    whole = RopePipeline(PerceptionSettings(rope_length=L, segmentation=SegmentationSettings(roi_margin_px=0, **seg)))
    return with_roi, whole


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["water", "litter_under"])
def test_region_frames_give_the_whole_images_estimate(kind):
    seq = _moving(seed=31, n=12, kind=kind)
    with_roi, whole = _pair()
    rois = 0
    for frame, truth in seq:
        a, b = with_roi.process(frame), whole.process(frame)
        rois += with_roi.debug.roi is not None
        assert whole.debug.roi is None
        assert a.ok and b.ok
        # the same rope points, hence the same estimate (litter outside the region is not segmented)
        assert abs(a.a / b.a - 1) < 0.01 and abs(wrap_angle(a.psi - b.psi)) < math.radians(0.05)
        assert abs(a.a / truth["a"] - 1) < 0.05
    assert rois >= len(seq) - 2  # after the first frame (and a possible cold second one), regions


@pytest.mark.slow
def test_a_rope_that_leaves_the_region_is_found_in_the_same_frame():
    seq = _moving(seed=32, n=3, kind="water")
    pipe, _ = _pair()
    pipe.process(seq[0][0])
    pipe.process(seq[1][0])
    assert pipe._track is not None and pipe._track.roi is not None
    before = pipe._track.roi
    # the robot yaws 20° between two frames: the rope is elsewhere in the image
    frame, truth = seq[2]
    cam = SyntheticCamera()
    psi_cam = truth["psi"] + math.radians(20)
    turned = cam.render(cam.camera_pose(robot1_position(frame.a1), psi_cam), frame.a1, frame.a2, L,
                        background="water", t=frame.t, rng=np.random.default_rng(0))
    est = pipe.process(turned)
    assert est.ok and not est.endpoints_only
    assert pipe.debug.retried_whole or pipe.debug.roi != before  # processed whole, or the region grew
    reference = RopePipeline(PerceptionSettings(rope_length=L)).process(turned)
    assert abs(est.a / reference.a - 1) < 0.01 and abs(wrap_angle(est.psi - reference.psi)) < math.radians(0.05)


@pytest.mark.slow
def test_the_whole_image_is_segmented_again_after_the_refresh_time():
    seq = _moving(seed=33, n=3, kind="water")
    pipe, _ = _pair()
    pipe.process(seq[0][0])
    pipe.process(seq[1][0])
    assert pipe.debug.roi is not None
    # the same scene a refresh period later (within the warm gap, frames kept coming as ROI frames)
    track = pipe._track
    pipe._track = dataclasses.replace(track, whole_t=track.t - ROI_REFRESH)
    pipe.process(seq[2][0])
    # the whole image searched (coarsely: perception.track.coarse_region), the rope's region segmented
    assert pipe.debug.searched_whole
    pipe.process(dataclasses.replace(seq[2][0], t=seq[2][0].t + DT))
    assert pipe.debug.roi is not None and not pipe.debug.searched_whole  # and regions again after it


# -- the rope plane's warm start and the eigenvector -------------------------------------------------
def _rope_cloud(rng, normal_tilt=0.1):
    """Points on a curve in the plane through A1 = 0 with normal n (|n_z| = sin tilt), 5 mm noise."""
    n = np.array([math.cos(normal_tilt), 0.0, math.sin(normal_tilt)])
    e_y = np.array([0.0, 1.0, 0.0])
    e_v = np.cross(n, e_y)
    y = rng.uniform(-1.4, -0.05, 300)
    z = 0.5 * (y + 0.7) ** 2 - 0.25
    pts = np.outer(y, e_y) + np.outer(z, e_v) + rng.normal(0, 0.005, (300, 3))
    return pts, n


def test_plane_warm_start_gives_the_cold_plane_and_is_refused_when_it_no_longer_fits():
    rng = np.random.default_rng(4)
    pts, n_true = _rope_cloud(rng)
    a1, a2 = np.zeros(3), np.array([0.0, -1.4, -0.05])
    cold = fit_plane_at_a1(pts, a1, a2, 0.03)
    near = n_true + [0.0, 0.003, -0.003]
    warm = fit_plane_at_a1(pts, a1, a2, 0.03, warm_normal=near / np.linalg.norm(near), warm_fraction=0.8)
    assert warm.warm and not cold.warm
    assert abs(abs(warm.normal @ cold.normal) - 1) < 1e-8 and np.count_nonzero(warm.inliers != cold.inliers) <= 2
    assert abs(abs(cold.normal @ n_true) - 1) < 1e-4
    turned = np.array([math.cos(0.5), math.sin(0.5), 0.1])  # the plane turned by ~30°: few inliers
    assert not fit_plane_at_a1(pts, a1, a2, 0.03, warm_normal=turned / np.linalg.norm(turned),
                               warm_fraction=0.8).warm
    steep = np.array([0.0, 0.0, 1.0])  # beyond max_roll: never a start
    assert not fit_plane_at_a1(pts, a1, a2, 0.03, warm_normal=steep, warm_fraction=0.0).warm


def test_closed_form_smallest_eigenvector_against_numpy():
    rng = np.random.default_rng(8)
    for _ in range(300):
        X = rng.normal(size=(int(rng.integers(3, 200)), 3)) * rng.uniform(1e-3, 3.0, 3)
        Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        S = (X @ Q).T @ (X @ Q)
        w, V = np.linalg.eigh(S)
        v = smallest_eigenvector3(S)
        assert abs(np.linalg.norm(v) - 1) < 1e-12
        gap = (w[1] - w[0]) / w[2]
        assert 1 - abs(v @ V[:, 0]) < 1e-12 / gap ** 2 + 1e-14
    for S in (np.diag([3.0, 1.0, 2.0]), np.diag([1.0, 1.0, 1.0]) * 5, np.zeros((3, 3))):
        v = smallest_eigenvector3(S)
        assert abs(np.linalg.norm(v) - 1) < 1e-12
        assert np.linalg.norm(S @ v - np.linalg.eigh(S)[0][0] * v) < 1e-9


@pytest.mark.slow
def test_the_overlay_places_a_regions_mask_where_it_was_taken(tmp_path):
    from perception.overlay import full_mask, save_overlay

    seq = _moving(seed=34, n=2, kind="litter_under")
    pipe, _ = _pair(stride=2)
    pipe.process(seq[0][0])
    rgb = seq[1][0].rgb.copy()
    cv2.circle(rgb, (40, 60), 20, (210, 30, 20), -1)  # red litter far from the rope: outside the region
    frame = dataclasses.replace(seq[1][0], rgb=rgb)
    est = pipe.process(frame)
    dbg = pipe.debug
    u0, v0, u1, v1 = dbg.roi
    full = full_mask(dbg, frame.rgb.shape[:2])
    assert full.shape == frame.rgb.shape[:2]
    whole = red_mask(frame.rgb, SEG)  # stride 2: pixel (2i, 2j)
    inside = np.zeros(full.shape, bool)
    inside[v0:v1, u0:u1] = True
    sampled = full[::2, ::2]
    assert np.array_equal(sampled[inside[::2, ::2]] > 0, whole[inside[::2, ::2]] > 0)
    assert not full[~inside].any() and whole[~inside[::2, ::2]].any()  # litter outside, not segmented
    png = save_overlay(tmp_path / "roi.png", frame, est, dbg)
    assert png.stat().st_size > 10_000
