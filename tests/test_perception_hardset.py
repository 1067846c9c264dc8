"""The hard test set (issue 14): litter of the rope's colour at the rope's lowest point, two pieces, the
rope partly or fully occluded, partly out of view, glare, the camera yawed, an independent rope (3.0 m,
thinner, darker; another water) — perception.sources.hard_set names and renders them.

Targets: no frame reported good but wrong (|ψ error| > 5° or |a error| > 20 %) in any sequence; ≥ 95 %
of the frames with at least half of the rope in view give a good estimate; frames without the rope
(litter only, rope hidden, nothing) are endpoints-only or not ok, never a fit; the accuracy targets
(ψ p95 ≤ 0.5°, a p95 ≤ 5 %) hold on the good estimates. pytest -s prints the per-sequence table.
The set is rendered once for the module (~20 s): those tests are `slow`; the cues' own tests are not.
"""
import dataclasses
import math

import cv2
import numpy as np
import pytest

from mission.servo import ServoSettings, ShapeServo
from perception.classify import rope_support, split_blobs, surface_height
from perception.pipeline import RopeEstimate, RopePipeline
from perception.segment import is_red
from perception.settings import PerceptionSettings, QualitySettings, SegmentationSettings
from perception.sources import hard_set
from perception.sources.synthetic import LABEL_LITTER, SyntheticCamera, attachments_for, robot1_position, rope_points

N_FRAMES = 8
NO_ROPE = ("occluded_full_litter", "litter_only", "no_rope")


@pytest.fixture(scope="module")
def sequences():
    return {seq.name: seq for seq in hard_set.render_all(N_FRAMES, seed=7)}


@pytest.fixture(scope="module")
def scores(sequences):
    out = hard_set.score(lambda L: RopePipeline(PerceptionSettings(rope_length=L)), list(sequences.values()))
    print()
    for sc in out:
        print(sc.line())
    return {sc.name: sc for sc in out}


@pytest.mark.slow
def test_every_sequence_is_rendered_as_named(sequences):
    assert tuple(sequences) == hard_set.SEQUENCES
    for name in ("litter_lowest_1", "litter_lowest_3", "litter_lowest_5", "litter_lowest_10"):
        target = int(name.rsplit("_", 1)[1]) / 100
        shares = [s.litter_share for s in sequences[name].samples]
        # the disc's outline covers the target share; the floating blob shows ~75-90 % of it
        assert 0.6 * target <= np.median(shares) <= 1.1 * target, (name, shares)
    for name in NO_ROPE:
        assert all(s.rope_in_view == 0 for s in sequences[name].samples)
    assert all(s.litter_share > 0.02 for s in sequences["occluded_full_litter"].samples)
    assert all(s.litter_share > 0.02 for s in sequences["litter_only"].samples)
    assert all(0.0 < s.rope_in_view < 0.8 for s in sequences["occluded_part"].samples)
    assert all(0.0 < s.rope_in_view < 0.5 for s in sequences["out_of_view_part"].samples)
    assert all(0.5 <= s.rope_in_view < 0.97 for s in sequences["glare"].samples)  # washed out in places


@pytest.mark.slow
@pytest.mark.parametrize("name", hard_set.SEQUENCES)
def test_no_frame_is_reported_good_but_wrong(scores, name):
    assert scores[name].good_but_wrong == 0, scores[name].line()


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in hard_set.SEQUENCES if n not in NO_ROPE])
def test_frames_with_half_the_rope_in_view_give_good_estimates(scores, name):
    sc = scores[name]
    if sc.half_in_view:
        assert sc.good_share >= 0.95, sc.line()


@pytest.mark.slow
def test_at_least_95_percent_good_over_the_set(scores):
    half = sum(sc.half_in_view for sc in scores.values())
    good = sum(sc.good_half for sc in scores.values())
    assert half >= 80 and good >= 0.95 * half


@pytest.mark.slow
@pytest.mark.parametrize("name", NO_ROPE)
def test_frames_without_the_rope_are_never_a_fit(sequences, name):
    pipe = RopePipeline(PerceptionSettings(rope_length=sequences[name].rope_length))
    for s in sequences[name].samples:
        est = pipe.process(s.frame)
        assert (not est.ok) or est.endpoints_only, (name, est)
        assert not est.good


@pytest.mark.slow
def test_accuracy_targets_hold_on_the_good_estimates(scores):
    psi = np.concatenate([sc.psi_err for sc in scores.values()])
    a = np.concatenate([sc.a_err for sc in scores.values()])
    assert len(psi) >= 80
    assert np.percentile(psi, 95) <= 0.5
    assert np.percentile(a, 95) <= 5.0


@pytest.mark.slow
def test_not_rope_is_exposed_for_a_litter_detector(sequences):
    """The debug output names what is red but not rope: the blob's pixels and its 3-D points (issue 15)."""
    seq = sequences["litter_lowest_10"]
    pipe = RopePipeline(PerceptionSettings(rope_length=seq.rope_length))
    sample = seq.samples[0]
    est = pipe.process(sample.frame)
    dbg = pipe.debug
    assert est.good
    assert dbg.not_rope_mask is not None and dbg.searched_whole  # the first frame: the whole image searched
    s = dbg.mask_stride
    u0, v0 = (0, 0) if dbg.roi is None else dbg.roi[:2]
    labels = sample.labels[v0::s, u0::s][: dbg.not_rope_mask.shape[0], : dbg.not_rope_mask.shape[1]]
    litter_px = labels == LABEL_LITTER
    assert np.count_nonzero(litter_px) >= 0.99 * np.count_nonzero(sample.labels[::s, ::s] == LABEL_LITTER)  # all of it
    blob = dbg.not_rope_mask > 0
    assert np.count_nonzero(blob & litter_px) >= 0.8 * np.count_nonzero(litter_px)  # most of the litter
    assert len(dbg.not_rope_points) > 100
    assert np.percentile(dbg.not_rope_points[:, 2], 90) < 0.06  # on the water
    assert abs(dbg.surface_z) < 0.02  # the water (z = 0) measured from the depth image
    # the rope points kept are the rope's: none on the water
    assert dbg.rope_points[:, 2].min() > 0.04
    assert est.quality is not None and abs(est.quality.surface_z - dbg.surface_z) < 1e-12


@pytest.mark.slow
def test_one_bad_frame_does_not_lock_the_tracker_onto_litter(sequences):
    """A tracked rope, then a frame with only litter where the rope was (the rope hidden), then the rope
    again: the bad frame is not a fit, and the next frame starts cold on the whole image."""
    rope, hidden = sequences["litter_lowest_5"], sequences["occluded_full_litter"]
    pipe = RopePipeline(PerceptionSettings(rope_length=rope.rope_length))
    for s in rope.samples[:4]:
        assert pipe.process(s.frame).good
    assert pipe.debug.roi is not None  # tracking: a region of interest
    frame = hidden.samples[0].frame
    # the hidden frame as if it came right after (same time base), the litter in the rope's place
    bad = pipe.process(dataclasses.replace(frame, t=rope.samples[3].frame.t + 1 / 30))
    assert not bad.good and (bad.endpoints_only or not bad.ok)
    nxt = rope.samples[4].frame
    est = pipe.process(dataclasses.replace(nxt, t=rope.samples[3].frame.t + 2 / 30))
    assert pipe.debug.searched_whole and not pipe.debug.retried_whole  # cold: the whole image searched
    assert pipe.debug.anchor is not None and pipe.debug.anchor.start != "warm"
    assert est.good


# -- the independent set's capture (issue 14), reproduced: `litter_capture` ------------------------------
CUES_OFF = QualitySettings(blob_half_width=0.0, surface_clearance=0.0, min_support=0.0, min_inlier_share=0.0,
                           max_rms=1.0, max_jump_deg=180.0, max_jump_a2=100.0, min_span=0.0)
PRE_ISSUE = "ffba436"  # the estimator before issue 14 (git history)


def _captured(sc) -> int:
    """Frames reported good whose ψ is more than 5° off: the plane turned onto the litter."""
    return sum(e > hard_set.WRONG_PSI_DEG for e in sc.psi_err)


@pytest.mark.slow
def test_litter_capture_captures_the_estimator_without_its_cues(sequences):
    """A red crate of 6 % of the image floating just beyond the rope's lowest point, 20 cm off its plane,
    under a 3.0 m rope (the independent set's failure): with the rope-or-not-rope cues off, every frame is
    reported good with ψ 10-50° off; with them, none is wrong. Each cue alone is safe: the blob cue keeps
    the estimate, the water's height and the support flag the frames instead."""
    seq = sequences["litter_capture"]
    off = hard_set.score(lambda L: RopePipeline(PerceptionSettings(rope_length=L, quality=CUES_OFF)), [seq])[0]
    assert off.good_but_wrong == off.frames and _captured(off) == off.frames, off.line()
    on = hard_set.score(lambda L: RopePipeline(PerceptionSettings(rope_length=L)), [seq])[0]
    assert on.good_but_wrong == 0 and on.good_share == 1.0, on.line()
    for alone in (dict(surface_clearance=0.0, min_support=0.0), dict(blob_half_width=0.0, min_support=0.0),
                  dict(blob_half_width=0.0, surface_clearance=0.0)):
        q = dataclasses.replace(QualitySettings(), **alone)
        sc = hard_set.score(lambda L: RopePipeline(PerceptionSettings(rope_length=L, quality=q)), [seq])[0]
        assert sc.good_but_wrong == 0, (alone, sc.line())


def _pre_issue_pipeline(tmp_path):
    """perception/ as it was before issue 14 (git archive of PRE_ISSUE), importable as `perception_pre`."""
    import shutil
    import subprocess
    import sys
    import tarfile
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    git = shutil.which("git")
    if git is None:
        pytest.skip("git is not installed: the pre-issue estimator comes from the repository's history")
    tar = tmp_path / "pre.tar"
    done = subprocess.run([git, "-C", str(root), "archive", "-o", str(tar), PRE_ISSUE, "perception"],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"commit {PRE_ISSUE} is not in this clone (shallow?): {done.stderr.strip()}")
    with tarfile.open(tar) as t:
        t.extractall(tmp_path, filter="data")
    pkg = tmp_path / "perception_pre"
    (tmp_path / "perception").rename(pkg)
    for f in pkg.rglob("*.py"):
        f.write_text(f.read_text().replace("from perception.", "from perception_pre.")
                     .replace("from perception import", "from perception_pre import")
                     .replace("import perception.", "import perception_pre."))
    sys.path.insert(0, str(tmp_path))
    try:
        import perception_pre.pipeline as pre
        import perception_pre.settings as pre_settings
        import perception_pre.sources as pre_sources
    finally:
        sys.path.remove(str(tmp_path))
    return pre, pre_settings, pre_sources


@pytest.mark.slow
def test_the_pre_issue_estimator_is_captured_where_this_one_is_not(sequences, tmp_path):
    """The same sequence through the estimator of commit ffba436 (before issue 14): most frames reported
    good with ψ off by more than 5° — the independent set's failure (ψ 15-30° off, `ok: true`)."""
    pre, pre_settings, pre_sources = _pre_issue_pipeline(tmp_path)
    seq = sequences["litter_capture"]
    pipe = pre.RopePipeline(pre_settings.PerceptionSettings(rope_length=seq.rope_length))
    sc = hard_set.SequenceScore("litter_capture (pre-issue)")
    for sample in seq.samples:
        frame = pre_sources.Frame(**{f.name: getattr(sample.frame, f.name) for f in dataclasses.fields(sample.frame)})
        hard_set.score_one(sc, pipe.process(frame), sample)
    print("\n" + sc.line())
    assert sc.good_but_wrong >= 0.75 * sc.frames and _captured(sc) >= 0.75 * sc.frames, sc.line()


def test_low_quality_estimates_freeze_the_servo():
    servo = ShapeServo(ServoSettings(), 2.8)
    est = RopeEstimate(t=1.0, a=2.0, b=1.5, c=0.0, psi=0.1, roll=0.0, n_points=100, ok=True, low_quality=True)
    out = servo.update(1.0, est, [2.2, 1.5, 0.1], True)
    assert out.frozen and "low quality" in out.reason
    out = servo.update(1.05, RopeEstimate(t=1.05, a=2.0, b=1.5, c=0.0, psi=0.1, roll=0.0, n_points=100, ok=True),
                       [2.2, 1.5, 0.1], True)
    assert not out.frozen


# -- the cues, one by one --------------------------------------------------------------------------

def test_split_blobs_keeps_the_thin_rope_and_takes_the_blob():
    mask = np.zeros((240, 320), np.uint8)
    cv2.line(mask, (20, 10), (300, 230), 255, 12)  # a rope 12 px wide
    cv2.circle(mask, (200, 100), 40, 255, -1)  # litter touching it... not on it
    cv2.circle(mask, (170, 140), 30, 255, -1)  # ... and on it
    depth = np.full(mask.shape, 1000, np.uint16)  # 1 m; 12 px = 2 cm at fx 615
    blob = split_blobs(mask, depth, 0.001, 615.0, 1, (0, 0), 0.02)
    disc = np.zeros_like(mask)
    cv2.circle(disc, (200, 100), 40, 255, -1)
    cv2.circle(disc, (170, 140), 30, 255, -1)
    line = np.zeros_like(mask)
    cv2.line(line, (20, 10), (300, 230), 255, 12)
    far_line = (line > 0) & ~(cv2.dilate(disc, np.ones((45, 45), np.uint8)) > 0)
    assert np.count_nonzero(blob[disc > 0]) >= 0.98 * np.count_nonzero(disc)
    assert np.count_nonzero(blob[far_line]) == 0
    # scale-free: the same rope seen 4x closer is 48 px wide, still thinner than 4 cm
    depth[:] = 250
    line4 = np.zeros_like(mask)
    cv2.line(line4, (20, 10), (300, 230), 255, 40)
    assert not split_blobs(line4, depth, 0.001, 615.0, 1, (0, 0), 0.02).any()


def test_surface_height_and_rope_support_on_a_rendered_frame():
    cam = SyntheticCamera()
    a1, a2 = attachments_for([1.0, 2.0, 0.08], 1.5, 0.4, 2.8)
    T = cam.camera_pose(robot1_position(a1), 0.4)
    frame = cam.render(T, a1, a2, 2.8, rng=3)
    seg = SegmentationSettings()
    z = surface_height(frame.depth, frame.depth_scale, frame.K, T,
                       lambda vv, uu: is_red(frame.rgb[vv, uu].reshape(-1, 3), seg).reshape(vv.shape))
    assert abs(z) < 0.01
    red = lambda px: is_red(px, seg)  # noqa: E731
    rope = rope_points(a1, a2, 2.8, n=48)
    seen, contra = rope_support(rope, frame.rgb, frame.depth, frame.depth_scale, frame.K, T, red, 0.2, 3)
    assert seen >= 10 and contra <= 0.1 * seen
    # the same rope 15 cm to the side: the camera sees the water where it should be
    side = 0.15 * np.array([math.cos(0.4), math.sin(0.4), 0.0])
    seen, contra = rope_support(rope + side, frame.rgb, frame.depth, frame.depth_scale, frame.K, T, red, 0.2, 3)
    assert contra > 3 * seen
    # in a plane turned by 10° about the vertical through A1 (a plane captured by litter)
    c, s_ = math.cos(math.radians(10)), math.sin(math.radians(10))
    turned = a1 + (rope - a1) @ np.array([[c, s_, 0], [-s_, c, 0], [0, 0, 1.0]])
    seen, contra = rope_support(turned, frame.rgb, frame.depth, frame.depth_scale, frame.K, T, red, 0.2, 3)
    assert contra > 3 * seen
    # hidden behind something nearer (here: the whole image 0.3 m away): neither seen nor contradicted
    near = frame.depth.copy()
    near[:] = 300
    grey = np.full_like(frame.rgb, 128)
    assert rope_support(rope, grey, near, frame.depth_scale, frame.K, T, red, 0.2, 3) == (0, 0)


def test_quality_is_reported_and_serialised():
    cam = SyntheticCamera()
    a1, a2 = attachments_for([0.0, 0.0, 0.08], 1.5, -1.0, 2.8)
    frame = cam.render(cam.camera_pose(robot1_position(a1), -1.0), a1, a2, 2.8, rng=1)
    est = RopePipeline(PerceptionSettings()).process(frame)
    assert est.good and est.quality is not None
    q = est.quality
    assert q.support > 0.9 and q.inlier_share > 0.5 and q.rms < 0.01 and math.isnan(q.jump_deg)
    rec = est.to_json()
    assert rec["low_quality"] is False and rec["quality"]["support"] == pytest.approx(q.support, abs=1e-4)
    assert rec["quality"]["jump_deg"] is None
