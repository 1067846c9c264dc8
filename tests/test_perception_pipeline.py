"""Accuracy of the rope estimator on rendered sequences, against the catenary's best-fit parabola.

Scenarios (each a short random sequence in the flight envelope d ∈ [1.2, 1.9] m, random yaw, robot 2
up to 15 cm higher or lower than robot 1, the rope swung up to ±8° about the A1-A2 line):
grass; water with red litter around; litter right under the hook; depth misaligned by 1 px; the
camera yawed up to ±25° away from the rope's plane; frames with no rope in view. Targets (issue 5): ψ error p95 ≤ 0.5°, a error p95 ≤ 5 %, no frame captured by
litter. The per-frame errors are printed (pytest -s shows them).
"""
import math

import numpy as np
import pytest

from perception.pipeline import RopePipeline
from perception.settings import PerceptionSettings
from perception.sources import Frame
from perception.sources.synthetic import SyntheticCamera, attachments_for, robot1_position, true_shape
from planner.frames import psi_from_attachments, tool_y_axis, wrap_angle

L = 2.8
N_FRAMES = 10


def _plane_yaw(a1, a2, swing):
    """Yaw of the swung rope plane, computed independently: the vertical plane's normal rotated by
    `swing` about the A1->A2 axis; ψ from its horizontal trace oriented A2 -> A1."""
    u = (a2 - a1) / np.linalg.norm(a2 - a1)
    n0 = np.cross(u, [0.0, 0.0, 1.0])
    n0 /= np.linalg.norm(n0)
    n = n0 * math.cos(swing) + np.cross(u, n0) * math.sin(swing)  # n0 ⟂ u: Rodrigues without the last term
    trace = np.cross(n, [0.0, 0.0, 1.0])
    trace *= np.sign(trace @ (a1 - a2))
    return float(psi_from_attachments(trace, np.zeros(3)))


def _sequence(kind: str, seed: int, n: int = N_FRAMES):
    """Rendered frames with their truth: list of (frame, truth dict, litter list)."""
    rng = np.random.default_rng(seed)
    cam = SyntheticCamera()
    out = []
    for k in range(n):
        d = rng.uniform(1.2, 1.9)
        psi = rng.uniform(-math.pi, math.pi)
        hook_z = 0.10 if kind != "grass" else rng.uniform(0.1, 0.4)
        hook = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), hook_z])
        a1, a2 = attachments_for(hook, d, psi, L)
        a2 = a2 + [0.0, 0.0, rng.uniform(-0.15, 0.15)]
        swing = math.radians(rng.uniform(-8, 8))
        x_t = np.array([math.cos(psi), math.sin(psi), 0.0])
        ground = hook * [1, 1, 0]
        litter = []
        if kind == "water_litter":
            litter = [ground + rng.uniform(-1.5, 1.5) * x_t + rng.uniform(-1.0, 1.0) * d * tool_y_axis(psi) for _ in range(6)]
        elif kind == "litter_under":
            litter = [ground + rng.normal(0, 0.04) * x_t + rng.normal(0, 0.04) * tool_y_axis(psi) for _ in range(3)]
        yaw_cam = psi + (math.radians(110) if kind == "no_rope" else 0.0)
        if kind == "oblique":  # the robots' yaw lags the rope's: the camera sees the rope from the side
            yaw_cam += math.radians(rng.uniform(-25, 25))
        T = cam.camera_pose(robot1_position(a1), yaw_cam)
        frame = cam.render(T, a1, a2, L, litter=litter, background="grass" if kind == "grass" else "water",
                           t=k / 30, rng=rng, depth_shift_px=(1, 0) if kind == "misaligned" else (0, 0), swing=swing)
        psi_true = _plane_yaw(a1, a2, swing)
        out.append((frame, true_shape(a1, a2, L, swing=swing, psi=psi_true), litter))
    return out


@pytest.fixture(scope="module")
def pipeline():
    return RopePipeline(PerceptionSettings(rope_length=L))


def _errors(pipeline, seq, label):
    rows = []
    print(f"\n{label}: frame  a_err%  b_err%  psi_err_deg  n_points  ms  litter_pts  flags")
    for i, (frame, truth, litter) in enumerate(seq):
        est = pipeline.process(frame)
        # litter points in the cloud (within 7 cm of a litter item's centre): the scene is not trivial
        # (the cloud of red points: those deprojected as possible rope and those classified as not rope)
        cloud = np.vstack([pipeline.debug.points_world, pipeline.debug.not_rope_points])
        n_litter = sum(int(np.sum(np.linalg.norm(cloud - (np.asarray(p) + [0, 0, 0.02]), axis=1) < 0.07))
                       for p in litter) if len(cloud) else 0
        ea = 100 * (est.a / truth["a"] - 1)
        eb = 100 * (est.b / truth["b"] - 1)
        ep = math.degrees(abs(wrap_angle(est.psi - truth["psi"])))
        rows.append((ea, eb, ep, est, n_litter))
        print(f"{label}: {i:5d} {ea:+7.2f} {eb:+7.2f} {ep:11.4f} {est.n_points:9d} {est.ms:5.1f} {n_litter:10d} "
              f"{'ok' if est.ok else 'NOT OK'}{' endpoints-only' if est.endpoints_only else ''} {est.reason or ''}")
    return rows


def _summary(rows, label):
    a = np.abs([r[0] for r in rows])
    p = np.array([r[2] for r in rows])
    failures = sum(1 for r in rows if not r[3].ok)
    print(f"{label}: a error p95 {np.percentile(a, 95):.2f} %, psi error p95 {np.percentile(p, 95):.3f} deg, "
          f"failures {failures}/{len(rows)}")
    return a, p, failures


SEEDS = {"grass": 1, "water_litter": 2, "litter_under": 3, "misaligned": 4, "oblique": 5}


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(SEEDS))
def test_accuracy_on_rendered_sequences(pipeline, kind):
    seq = _sequence(kind, seed=SEEDS[kind])
    rows = _errors(pipeline, seq, kind)
    a, p, failures = _summary(rows, kind)
    assert failures == 0
    assert all(r[3].good for r in rows)  # ok, fitted to the rope, not flagged low quality
    assert np.percentile(a, 95) <= 5.0
    assert np.percentile(p, 95) <= 0.5
    if "litter" in kind:
        # captured = the fit pulled well away from the rope (twice the targets)
        captured = sum(1 for ea, _, ep, _, _ in rows if abs(ea) > 10 or ep > 1.0)
        assert captured == 0
        assert sum(r[4] > 20 for r in rows) >= len(rows) // 2  # litter was seen, segmented and deprojected


@pytest.mark.slow
def test_frames_without_the_rope_give_flagged_endpoint_estimates(pipeline):
    seq = _sequence("no_rope", seed=11, n=5)
    rows = _errors(pipeline, seq, "no_rope")
    for (ea, _eb, ep, est, _), (frame, _truth, _) in zip(rows, seq):
        assert est.ok and est.endpoints_only and est.n_points == 0
        assert est.reason in ("no rope pixels",) or est.reason.startswith("only")
        # from the endpoints and the length alone: the vertical plane through A1-A2 (the swing is not
        # observable) and the parabola of length L, still close to the catenary
        assert est.psi == pytest.approx(float(psi_from_attachments(frame.a1, frame.a2)), abs=1e-9)
        assert abs(ea) < 15 and ep < 2.0


def _good_frame():
    return _sequence("grass", seed=3, n=1)[0][0]


@pytest.mark.slow
@pytest.mark.parametrize("mutate,expect", [
    (lambda f: setattr(f, "rgb", f.rgb[..., :2]), "rgb: must be an (H, W, 3)"),
    (lambda f: setattr(f, "rgb", f.rgb.astype(np.float32)), "rgb: must be uint8"),
    (lambda f: setattr(f, "depth", f.depth.astype(np.float32)), "depth: must be uint16"),
    (lambda f: setattr(f, "depth", f.depth[:-1]), "does not match rgb"),
    (lambda f: setattr(f, "a2", np.array([np.nan, 0.0, 1.0])), "a2: contains NaN"),
    (lambda f: setattr(f, "T_world_camera", np.full((4, 4), np.nan)), "T_world_camera: contains NaN"),
    (lambda f: setattr(f, "K", np.eye(4)), "K: must be a numeric array of shape (3, 3)"),
    (lambda f: setattr(f, "depth_scale", -1.0), "depth_scale: must be > 0"),
    (lambda f: (setattr(f, "rgb", np.zeros((0, 0, 3), np.uint8)), setattr(f, "depth", np.zeros((0, 0), np.uint16))),
     "empty image"),
    (lambda f: setattr(f, "a2", f.a1 + [0.0, 0.0, 1.0]), "vertically above each other"),
])
def test_bad_frames_are_flagged_not_raised(pipeline, mutate, expect):
    frame = _good_frame()
    mutate(frame)
    est = pipeline.process(frame)
    assert not est.ok and expect in est.reason


@pytest.mark.slow
def test_saturated_and_non_frame_inputs(pipeline):
    frame = _good_frame()
    frame.rgb = np.full_like(frame.rgb, 255)
    est = pipeline.process(frame)
    assert est.ok and est.endpoints_only and est.reason == "saturated image"
    est = pipeline.process("not a frame")  # type: ignore[arg-type]
    assert not est.ok and "expected a perception.sources.Frame" in est.reason
    assert isinstance(_good_frame(), Frame)
