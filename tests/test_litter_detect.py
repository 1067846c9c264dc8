"""Litter detection and location (perception.litter) on rendered frames (perception.sources.synthetic:
the simulator's camera) against the truth, in metres: the rope estimator's classification feeds the
colour detector; each piece is put on the water from its depth, or by the camera ray meeting the water."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from perception.litter import ColourLitterDetector, LitterDetection, LitterDetector, LitterDetectorSettings, locate
from perception.pipeline import RopePipeline
from perception.settings import PerceptionSettings
from perception.sources.synthetic import LABEL_LITTER, LABEL_ROPE, Blob, SyntheticCamera, attachments_for, robot1_position
from planner.frames import tool_y_axis

PSI = 0.3
HOOK = np.array([1.0, 2.0, 0.08])
X_T = np.array([math.cos(PSI), math.sin(PSI)])          # the tool's x axis: across the rope
Y_T = tool_y_axis(PSI)[:2]                              # along the rope, A2 -> A1


@pytest.fixture(scope="module")
def scene():
    ps = PerceptionSettings()
    cam = SyntheticCamera(ps)
    a1, a2 = attachments_for(HOOK, 1.5, PSI, 2.8)
    T = cam.camera_pose(robot1_position(a1), PSI)
    return ps, cam, a1, a2, T


def detect(scene, litter, seed=0, settings=None, edit=None, show_rope=True):
    """Render, classify (the rope estimator), detect; returns (detections, labels)."""
    ps, cam, a1, a2, T = scene
    frame = cam.render(T, a1, a2, 2.8, litter=litter, background="water", rng=seed, t=5.0, show_rope=show_rope)
    frame.t = 5.0
    labels = cam.last_labels.copy()
    if edit is not None:
        edit(frame, labels, np.random.default_rng(seed))
    pipe = RopePipeline(ps)
    pipe.process(frame)
    return ColourLitterDetector(settings or LitterDetectorSettings()).detect(frame, pipe.debug), labels


def sphere(xy) -> np.ndarray:
    return np.array([xy[0], xy[1], 0.0])          # the renderer's red sphere (5 cm) floating at xy


def mahalanobis2(d: LitterDetection, xy) -> float:
    e = d.xy - np.asarray(xy)[:2]
    return float(e @ np.linalg.solve(d.cov, e))


@pytest.mark.parametrize("where,offset", [("under the lowest point", (0.0, 0.0)), ("ahead of the hook", (0.4, 0.0)),
                                          ("behind the hook", (-0.3, 0.0)), ("along the rope, towards robot 2", (0.0, -0.4)),
                                          ("ahead, far towards robot 2", (0.3, -0.8))])
def test_a_piece_is_located_on_the_water_within_3_cm_and_inside_its_covariance(scene, where, offset):
    truth = HOOK[:2] + offset[0] * X_T + offset[1] * Y_T
    dets, labels = detect(scene, [sphere(truth)])
    assert np.count_nonzero(labels == LABEL_LITTER) > 100, "the piece is in view"
    (d,) = dets
    assert d.method == "depth"
    err = float(np.linalg.norm(d.xy - truth))
    assert err < 0.03, (where, err)
    assert mahalanobis2(d, truth) < 9.21                  # inside its 99 % ellipse
    assert d.sigma < 0.06                                 # ... which is not a blanket
    assert abs(d.p[2] - 0.02) < 0.05                      # the point is on the water, not on the rope


def test_a_flat_bag_and_a_bottle_are_two_pieces_each_where_it_floats(scene):
    bag = HOOK[:2] + 0.05 * X_T
    bottle = HOOK[:2] - 0.45 * Y_T + 0.1 * X_T
    litter = [Blob.floating(bag, (0.12, 0.09, 0.02), yaw=PSI), Blob.floating(bottle, (0.09, 0.035, 0.035), yaw=PSI + 0.3)]
    dets, _ = detect(scene, litter)
    assert len(dets) == 2
    for truth in (bag, bottle):
        d = min(dets, key=lambda d: np.linalg.norm(d.xy - truth))
        assert np.linalg.norm(d.xy - truth) < 0.04
        assert mahalanobis2(d, truth) < 9.21


def test_a_piece_half_hidden_under_the_rope_is_still_located(scene):
    """The rope's image crosses the piece (it floats right under the lowest point, seen past it)."""
    truth = HOOK[:2] + 0.02 * X_T
    dets, labels = detect(scene, [Blob.floating(truth, (0.06, 0.05, 0.02))])
    vs, us = np.nonzero(labels == LABEL_LITTER)
    box = labels[vs.min():vs.max() + 1, us.min():us.max() + 1]
    assert np.count_nonzero(box == LABEL_ROPE) > 100          # the rope crosses the piece in the image
    (d,) = dets
    assert np.linalg.norm(d.xy - truth) < 0.04
    assert mahalanobis2(d, truth) < 9.21


def test_no_piece_no_detection_on_rope_only_frames(scene):
    """The rope alone (several seeds, the rope swung): nothing is litter."""
    for seed in range(4):
        dets, _ = detect(scene, [], seed=seed)
        assert dets == []


def test_out_of_view_no_detection(scene):
    dets, labels = detect(scene, [sphere(HOOK[:2] + 1.5 * X_T)])
    assert np.count_nonzero(labels == LABEL_LITTER) == 0 and dets == []


def test_without_depth_on_the_piece_the_ray_meeting_the_water_locates_it(scene):
    """A transparent or specular piece: the sensor returns depth on 10 % of its pixels only."""
    truth = HOOK[:2] + 0.3 * X_T

    def drop(frame, labels, rng):
        litter = labels == LABEL_LITTER
        frame.depth[litter & (rng.uniform(size=litter.shape) < 0.9)] = 0
    dets, _ = detect(scene, [sphere(truth)], edit=drop)
    (d,) = dets
    assert d.method == "ray"
    err = float(np.linalg.norm(d.xy - truth))
    assert err < 0.06, err
    assert mahalanobis2(d, truth) < 9.21


def test_the_ray_alone_against_the_depth_on_the_same_pieces(scene):
    """Depth off (the ray for every piece): a few cm less precise, and its covariance says so."""
    for offset in ((0.0, 0.0), (0.4, 0.0), (0.1, -0.6)):
        truth = HOOK[:2] + offset[0] * X_T + offset[1] * Y_T
        (with_depth,), _ = detect(scene, [sphere(truth)])
        (ray,), _ = detect(scene, [sphere(truth)], settings=LitterDetectorSettings(use_depth=False))
        assert ray.method == "ray" and with_depth.method == "depth"
        assert np.linalg.norm(ray.xy - truth) < 0.06
        assert mahalanobis2(ray, truth) < 9.21


def test_a_ray_that_never_meets_the_water_locates_nothing(scene):
    ps, cam, a1, a2, T = scene
    frame = cam.render(T, a1, a2, 2.8, rng=0)
    up = dataclasses.replace(frame, T_world_camera=np.diag([-1.0, -1.0, 1.0, 1.0]))   # looking up
    up.T_world_camera[:3, 3] = (0.0, 0.0, 2.0)
    assert locate(up, np.array([320]), np.array([100]), LitterDetectorSettings(use_depth=False)) is None


def test_a_learned_detector_plugs_in_by_the_protocol(scene):
    class Boxes:
        """A stand-in for a learned detector: boxes -> `locate` on their pixels."""

        def __init__(self, boxes):
            self.boxes = boxes

        def detect(self, frame, debug=None):
            out = []
            for u0, v0, u1, v1 in self.boxes:
                vv, uu = np.mgrid[v0:v1, u0:u1]
                out.append(locate(frame, uu.ravel(), vv.ravel(), LitterDetectorSettings(), score=0.8))
            return out

    ps, cam, a1, a2, T = scene
    truth = HOOK[:2] + 0.4 * X_T
    frame = cam.render(T, a1, a2, 2.8, litter=[sphere(truth)], rng=0)
    vs, us = np.nonzero(cam.last_labels == LABEL_LITTER)
    learned = Boxes([(us.min(), vs.min(), us.max() + 1, vs.max() + 1)])
    assert isinstance(learned, LitterDetector) and isinstance(ColourLitterDetector(), LitterDetector)
    (d,) = learned.detect(frame)
    assert d.score == 0.8 and np.linalg.norm(d.xy - truth) < 0.05


def test_detection_record_is_json():
    import json

    d = LitterDetection(1.0, np.array([1.0, 2.0]), np.eye(2) * 1e-4, np.array([1.0, 2.0, 0.02]), (10.0, 20.0),
                        (1, 2, 3, 4), 50, "depth")
    rec = json.loads(json.dumps(d.to_json()))
    assert rec["xy"] == [1.0, 2.0] and rec["method"] == "depth" and len(rec["cov"]) == 3


def test_mission_estimate_reports_the_litter_per_frame_and_the_overlay_boxes_it(scene, tmp_path, capsys):
    import json

    import cv2

    from mission.cli import main
    from perception.sources.recorded import write_npz

    ps, cam, a1, a2, T = scene
    truths = [HOOK[:2] + (0.1 * k) * X_T - 0.2 * Y_T for k in range(3)]
    frames = [cam.render(T, a1, a2, 2.8, litter=[sphere(g)], rng=k, t=k / 30) for k, g in enumerate(truths)]
    frames.append(cam.render(T, a1, a2, 2.8, rng=3, t=0.1))                   # no litter in the last one
    path = tmp_path / "frames.npz"
    write_npz(path, frames, 2.8)
    assert main(["estimate", str(path), "--overlay", str(tmp_path / "ov"), "--select", "0,3"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
    assert len(lines) == 4
    for rec, truth in zip(lines, truths):
        (piece,) = rec["litter"]
        assert np.linalg.norm(np.array(piece["xy"]) - truth) < 0.03
        assert piece["method"] == "depth" and len(piece["cov"]) == 3
    assert lines[3]["litter"] == []
    # the overlay draws the box (lime) in the camera panel of frame 0, not in that of frame 3
    lime = [np.count_nonzero((img[..., 1] > 200) & (img[..., 0] < 80) & (img[..., 2] < 80))
            for img in (cv2.imread(str(tmp_path / "ov" / f"frame_{i:05d}.png")) for i in (0, 3))]
    assert lime[0] > 100 and lime[1] < lime[0] / 10


def test_a_piece_away_from_the_rope_is_seen_while_the_estimator_segments_only_the_ropes_region(scene):
    """After a good frame the estimator segments only its rope's region (perception.track): the detector
    searches the rest of the image itself (coarsely), on every frame."""
    ps, cam, a1, a2, T = scene
    truth = HOOK[:2] + 0.45 * X_T - 0.5 * Y_T
    pipe = RopePipeline(ps)
    detector = ColourLitterDetector(LitterDetectorSettings(outside_roi_every=1), ps.segmentation,
                                    ps.quality.blob_half_width)
    every_2nd = ColourLitterDetector(LitterDetectorSettings(outside_roi_every=2))
    found, seen_2nd = [], []
    for k in range(4):
        frame = cam.render(T, a1, a2, 2.8, litter=[sphere(truth)], rng=k, t=k / 30)
        frame.t = k / 30
        pipe.process(frame)
        found.append((pipe.debug.roi, detector.detect(frame, pipe.debug)))
        seen_2nd.append(len(every_2nd.detect(frame, pipe.debug)))
    assert seen_2nd[1:] == [1, 0, 1]                          # the search on every 2nd frame (the first: whole)
    roi, dets = found[-1]
    assert roi is not None and not (roi[0] <= dets[0].uv[0] < roi[2] and roi[1] <= dets[0].uv[1] < roi[3])
    for _, dets in found:
        (d,) = dets
        assert np.linalg.norm(d.xy - truth) < 0.04 and mahalanobis2(d, truth) < 9.21
    off = ColourLitterDetector(LitterDetectorSettings(outside_roi_stride=0)).detect(frame, pipe.debug)
    assert off == []                                        # without the search: not seen on this frame
