"""Issue 5: the estimator warm-starts each frame's anchor fit (A2 located from the rope) from the previous
frame's catenary — frames come as a sequence at camera rate — and starts cold after a jump, a bad frame
or a gap. Scored against the rendered catenary's truth (independent of the estimator), under a GPS bias."""
import dataclasses
import math

import numpy as np
import pytest

from perception.anchor import curve, end_point, fit_anchor, initial_theta
from perception.pipeline import WARM_MAX_GAP, RopePipeline
from perception.settings import PerceptionSettings
from perception.sources.synthetic import SyntheticCamera, attachments_for, robot1_position, true_shape
from planner.frames import tool_y_axis, wrap_angle
from tests.test_perception_pipeline import L, _plane_yaw

DT = 1.0 / 30.0


def _moving(seed: int, n: int = 10, kind: str = "litter_under", t0: float = 0.0, bias=None, d0: float = 1.75):
    """A rope moving at camera rate: the hook drifts 0.4 m/s, the rope turns 12°/s, the robots (d0 apart
    at first [m]) close in at 0.3 m/s, the rope swings; litter stays right under the hook. `bias`: a constant GPS error of A2 [m]
    (the frame's a2; the truth is the rope through the true A2). List of (frame, truth)."""
    rng = np.random.default_rng(seed)
    cam = SyntheticCamera()
    hook0 = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), 0.10])
    psi0 = rng.uniform(-math.pi, math.pi)
    heading = rng.uniform(-math.pi, math.pi)
    under = [rng.normal(0, 0.04, 2) for _ in range(3)] if kind == "litter_under" else []
    out = []
    for k in range(n):
        tk = k * DT
        psi = psi0 + math.radians(12.0) * tk
        hook = hook0 + 0.4 * tk * np.array([math.cos(heading), math.sin(heading), 0.0])
        a1, a2 = attachments_for(hook, d0 - 0.3 * tk, psi, L)
        a2 = a2 + [0.0, 0.0, 0.08]
        swing = math.radians(6.0) * math.sin(math.pi * tk)
        x_t, y_t = np.array([math.cos(psi), math.sin(psi), 0.0]), tool_y_axis(psi)
        litter = [hook * [1, 1, 0] + o[0] * x_t + o[1] * y_t for o in under]
        frame = cam.render(cam.camera_pose(robot1_position(a1), psi), a1, a2, L, litter=litter,
                           background="water", t=t0 + tk, rng=rng, swing=swing)
        truth = true_shape(a1, a2, L, swing=swing, psi=_plane_yaw(a1, a2, swing))
        if bias is not None:
            frame = dataclasses.replace(frame, a2=a2 + np.asarray(bias, float))
        out.append((frame, truth))
    return out


def _errors(est, truth):
    return abs(100 * (est.a / truth["a"] - 1)), math.degrees(abs(wrap_angle(est.psi - truth["psi"])))


def test_fit_anchor_warm_start_is_taken_only_when_the_points_still_fit_it():
    # points on a known catenary (independent reference: the curve itself), 1 cm noise
    rng = np.random.default_rng(7)
    theta = np.array([math.log(0.55), -0.75])
    y = np.sort(rng.uniform(-1.3, -0.05, 300))
    z = curve(theta, y)[0] + rng.normal(0, 0.005, len(y))
    y_b, z_b = end_point(theta, L)
    args = ((y_b, z_b), L, 0.01, 0.2, initial_theta(1.0, 0.0), 0.05)
    near = theta + [0.006, 0.004]  # last frame's rope: 0.6 % slacker, lowest point 4 mm over
    warm = fit_anchor(y, z, *args, warm=near)
    cold = fit_anchor(y, z, *args)
    assert warm.start == "warm" and cold.start == "ransac"
    for anchor in (warm, cold):  # both find the true end (points + unbiased prior)
        assert math.hypot(anchor.y_b - y_b, anchor.z_b - z_b) < 0.02
    assert abs(warm.y_b - cold.y_b) < 2e-3 and abs(warm.z_b - cold.z_b) < 2e-3
    far = np.array([math.log(3.0), -0.2])  # a much tauter rope: few points near it
    assert fit_anchor(y, z, *args, warm=far).start == "ransac"
    assert fit_anchor(y, z, *args, warm=np.array([math.nan, 0.0])).start == "ransac"


@pytest.mark.slow
def test_a_sequence_is_warm_started_and_as_accurate_as_cold_frames():
    seq = _moving(seed=11, bias=(0.15, -0.15, 0.08))  # robot 2's GPS off by 0.23 m, litter under the hook
    warm_pipe = RopePipeline(PerceptionSettings(rope_length=L))
    cold_pipe = RopePipeline(PerceptionSettings(rope_length=L))
    starts, ea, ep = [], [], []
    for frame, truth in seq:
        est = warm_pipe.process(frame)
        starts.append(warm_pipe.debug.anchor.start)
        cold_pipe.reset()
        cold = cold_pipe.process(frame)
        assert cold_pipe.debug.anchor.start != "warm"
        assert est.ok and cold.ok and warm_pipe.debug.a2_located is not None
        a_err, p_err = _errors(est, truth)
        ea.append(a_err)
        ep.append(p_err)
        # the same estimate as a cold start, to well within the accuracy targets
        assert abs(est.a / cold.a - 1) < 0.02 and abs(wrap_angle(est.psi - cold.psi)) < math.radians(0.1)
        print(f"start {starts[-1]:7s} a err {a_err:5.2f} %  psi err {p_err:6.3f} deg  (cold: "
              f"{_errors(cold, truth)[0]:5.2f} %)")
    assert starts[0] != "warm"
    assert starts[1:].count("warm") >= len(seq) - 3
    assert np.percentile(ea, 95) <= 5.0 and max(ea) <= 10.0
    assert np.percentile(ep, 95) <= 0.5 and max(ep) <= 1.0


@pytest.mark.slow
def test_a_jump_a_bad_frame_a_gap_or_time_going_back_starts_cold():
    seq = _moving(seed=14, n=3)
    pipe = RopePipeline(PerceptionSettings(rope_length=L))
    pipe.process(seq[0][0])
    pipe.process(seq[1][0])
    assert pipe.debug.anchor.start == "warm"
    # a jump: another rope shape (robots 1.3 m apart, not 1.75 m) at the next timestamp. (Another place or
    # yaw alone is no jump: the catenary is relative to A1 in the rope's plane)
    other = _moving(seed=13, n=1, kind="water", t0=seq[1][0].t + DT, d0=1.3)
    est = pipe.process(other[0][0])
    assert pipe.debug.anchor.start != "warm"
    assert _errors(est, other[0][1])[0] <= 5.0
    # a bad frame in between: the next one starts cold
    pipe.process(seq[0][0])
    pipe.process(seq[1][0])
    assert pipe.debug.anchor.start == "warm"
    bad = pipe.process(dataclasses.replace(seq[2][0], a1=np.array([math.nan, 0.0, 0.0])))
    assert not bad.ok
    pipe.process(seq[2][0])
    assert pipe.debug.anchor.start != "warm"
    # a gap longer than WARM_MAX_GAP, then time going backwards
    pipe.process(dataclasses.replace(seq[2][0], t=seq[2][0].t + WARM_MAX_GAP + 0.1))
    assert pipe.debug.anchor.start != "warm"
    pipe.process(seq[1][0])
    assert pipe.debug.anchor.start != "warm"
    # and reset() forgets the last frame
    pipe.process(seq[2][0])
    assert pipe.debug.anchor.start == "warm"
    pipe.reset()
    pipe.process(seq[2][0])
    assert pipe.debug.anchor.start != "warm"
