"""Issue 5/6: the estimate describes the rope the camera sees, not the one robot 2's GPS implies.

The scene is rendered with the TRUE catenary between the true A1 and A2; the pipeline is given A2 from a
biased GPS (0.2 m along the rope, 0.2 m across it, 0.1 m vertically, signs varied per frame) or from an
RTK-like unbiased one. The estimate's (a, b, ψ) is scored against the truth through the TRUE A2 (the
servo's shape: the parabola of length L through both attachments, docs/decisions.md), with the targets of
issue 5: ψ error p95 ≤ 0.5°, a error p95 ≤ 5 %, no frame captured by litter."""
import dataclasses
import math

import numpy as np
import pytest

from perception.pipeline import RopePipeline
from perception.settings import PerceptionSettings
from perception.sources.synthetic import true_shape
from planner.frames import psi_from_attachments, tool_y_axis, world_to_parabola, wrap_angle
from tests.test_perception_pipeline import L, _sequence


def _biased(seq, seed, along=0.2, across=0.2, up=0.1):
    """The frames with A2 replaced by a GPS reading off by the given amounts [m] in the rope's axes
    (random signs per frame); each with the truth of the true rope and the shape through the biased A2."""
    rng = np.random.default_rng(seed)
    out = []
    for frame, truth, litter in seq:
        psi = float(psi_from_attachments(frame.a1, frame.a2))
        x_t = np.array([math.cos(psi), math.sin(psi), 0.0])
        sa, sx, sz = rng.choice([-1.0, 1.0], 3)
        bias = sa * along * tool_y_axis(psi) + sx * across * x_t + np.array([0.0, 0.0, sz * up])
        a2_gps = frame.a2 + bias
        # what an estimator pinned to the GPS would report: the rope of length L through the biased A2
        pinned = true_shape(frame.a1, a2_gps, L)
        out.append((dataclasses.replace(frame, a2=a2_gps), truth, litter, pinned))
    return out


def _score(pipeline, cases, label):
    ea, ep, pinned_ea, captured, failures = [], [], [], 0, 0
    for frame, truth, _litter, pinned in cases:
        est = pipeline.process(frame)
        failures += not est.ok or est.endpoints_only
        ea.append(abs(100 * (est.a / truth["a"] - 1)))
        ep.append(math.degrees(abs(wrap_angle(est.psi - truth["psi"]))))
        pinned_ea.append(abs(100 * (pinned["a"] / truth["a"] - 1)))
        captured += ea[-1] > 10 or ep[-1] > 1.0
        print(f"{label}: a err {ea[-1]:6.2f} %  psi err {ep[-1]:6.3f} deg  (GPS-pinned shape: a err "
              f"{pinned_ea[-1]:6.2f} %)  {est.n_points} pts  {est.reason or ''}")
    return np.array(ea), np.array(ep), np.array(pinned_ea), captured, failures


@pytest.mark.slow
@pytest.mark.parametrize("kind,seed,sigma,bias", [
    ("grass", 21, 0.2, True),
    ("water_litter", 22, 0.2, True),
    ("oblique", 23, 0.02, False),     # RTK: an unbiased A2 of 2 cm
])
def test_estimate_follows_the_true_rope_not_the_gps(kind, seed, sigma, bias):
    s = PerceptionSettings(rope_length=L)
    pipeline = RopePipeline(s.replace(weights=dataclasses.replace(s.weights, a2_sigma=sigma)))
    seq = _sequence(kind, seed=seed, n=8)
    cases = _biased(seq, seed) if bias else _biased(seq, seed, 0.0, 0.0, 0.0)
    ea, ep, pinned_ea, captured, failures = _score(pipeline, cases, kind)
    assert failures == 0
    assert np.percentile(ea, 95) <= 5.0, ea
    assert np.percentile(ep, 95) <= 0.5, ep
    assert captured == 0
    if bias:  # the scene discriminates: a shape through the biased A2 would miss the target
        assert np.percentile(pinned_ea, 95) > 5.0


@pytest.mark.slow
def test_rope_points_outweigh_a_biased_gps_only_when_they_are_trusted():
    """The same biased frames with a2_sigma claimed at 1 mm (an RTK fix that is wrong): the GPS then
    decides A2 and the estimate follows the biased A2 — the weighting is by the configured precision."""
    s = PerceptionSettings(rope_length=L)
    trusting = RopePipeline(s.replace(weights=dataclasses.replace(s.weights, a2_sigma=0.001)))
    cases = _biased(_sequence("grass", seed=24, n=3), 24)
    for frame, _truth, _, _pinned in cases:
        est = trusting.process(frame)
        located = trusting.debug.a2_located
        assert est.ok and located is not None
        # in the rope plane (A2's y, z in frame P at the estimated yaw) the located A2 is the GPS's
        y_l, z_l = world_to_parabola(located[None], frame.a1, est.psi)[0, 1:]
        y_g, z_g = world_to_parabola(frame.a2[None], frame.a1, est.psi)[0, 1:]
        assert abs(y_l - y_g) < 0.03 and abs(z_l - z_g) < 0.03   # the bias is 0.1-0.2 m in each


@pytest.mark.parametrize("d,dz", [(1.2, 0.0), (1.7, 0.12), (2.5, -0.1)])
def test_anchor_locates_a2_on_the_lead_catenary_from_its_middle_part(d, dz):
    """perception.anchor against planner.catenary (an independent solver): the middle 60 % of a catenary's
    points (as the camera sees it: not near the robots), 1 cm noise, and a GPS prior 0.3 m off with
    σ = 0.3 m: the located A2 is within 2 cm of the true end, where the prior alone is 30 cm off."""
    from perception.anchor import fit_anchor, initial_theta
    from planner.catenary import Catenary

    rng = np.random.default_rng(int(d * 10))
    a1, a2 = np.zeros(3), np.array([0.0, -d, dz])  # a vertical plane: world y, z are the plane's y, z
    pts = Catenary.between(a1, a2, L).points(400)[80:320]
    y, z = pts[:, 1], pts[:, 2] + rng.normal(0, 0.01, len(pts))
    prior = (-d + 0.2, dz - 0.22)
    an = fit_anchor(y, z, prior, L, 0.01, 0.3, initial_theta(1.0, 0.0), 0.05)
    assert an.converged
    assert math.hypot(an.y_b + d, an.z_b - dz) < 0.02, an


def test_anchor_survives_points_that_overflow_the_hyperbolic_functions():
    """Points far from A1 (a wrong transform) drive cosh past the float range: no exception, and the
    pipeline then falls back to the GPS A2 (its plausibility gate rejects a non-finite or far end)."""
    from perception.anchor import fit_anchor, initial_theta

    y = np.linspace(-400.0, -390.0, 30)
    an = fit_anchor(y, 0.01 * y ** 2, (-1.0, 0.0), L, 0.01, 0.2, initial_theta(5.0, 3.0), 0.05)
    limit = 0.05 + 2.0 * 0.2 * math.sqrt(3.0)  # the pipeline's plausibility limit at the default settings
    assert not (math.isfinite(an.y_b) and math.isfinite(an.z_b) and math.hypot(an.y_b + 1.0, an.z_b) <= limit)


def test_plane_axes_span_the_rope_plane():
    """h (y_T at the plane's yaw) and v (up in the plane) are orthonormal, both in the plane, v up."""
    from perception.plane import Plane, plane_axes, yaw_roll

    rng = np.random.default_rng(5)
    for _ in range(20):
        a1, a2 = rng.normal(0, 2, 3), rng.normal(0, 2, 3)
        n = np.cross(a2 - a1, [0.0, 0.0, 1.0]) + rng.normal(0, 0.1, 3)  # a near-vertical plane
        n, psi, roll = yaw_roll(n, a1, a2)
        h, v = plane_axes(Plane(n, np.zeros(0, bool), psi, roll, False))
        np.testing.assert_allclose(h, tool_y_axis(psi), atol=1e-12)
        np.testing.assert_allclose([h @ n, v @ n, h @ v, h @ h, v @ v], [0, 0, 0, 1, 1], atol=1e-12)
        assert v[2] > 0


# -- issue 14: no bias in a at the real-time simulation's camera ------------------------------------

def _sim_camera_errors(rope_diameter: float, seed: int = 1) -> np.ndarray:
    """a error [%] at the simulation's 320x240 camera (mission.sim.camera_feed: the scenario's camera
    with robot 1's perception settings), slack ropes d = 0.8-1.0 m as in the water channel, robot 2's
    A2 with an RTK-float error of 3 cm."""
    from mission.sim.camera_feed import camera_perception_settings
    from mission.sim.settings import SimSettings
    from perception.sources.synthetic import SyntheticCamera, attachments_for, robot1_position

    ps = camera_perception_settings(PerceptionSettings.from_yaml("config/robot1.yaml"), SimSettings(), L)
    cam = SyntheticCamera(ps)
    ps = ps.replace(rope_diameter=rope_diameter)
    rng = np.random.default_rng(seed)
    errors = []
    for k, d in enumerate(np.repeat([0.8, 0.9, 1.0], 4)):
        psi = rng.uniform(-math.pi, math.pi)
        a1, a2 = attachments_for(np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), 0.3]), d, psi, L)
        frame = cam.render(cam.camera_pose(robot1_position(a1), psi), a1, a2, L, rng=rng, t=float(k))
        frame.a2 = frame.a2 + rng.normal(0.0, 0.03, 3)
        est = RopePipeline(ps).process(frame)
        assert est.good, est
        errors.append(100.0 * (est.a / true_shape(a1, a2, L)["a"] - 1.0))
    return np.array(errors)


@pytest.mark.slow
def test_no_bias_in_a_at_the_simulation_camera():
    """`make simulate` showed a 6 % bias in a (issue 14): the shape's definition (now the servo's model)
    and the rope's thickness (its points are on its near surface, ~6 mm towards the camera)."""
    fixed = _sim_camera_errors(PerceptionSettings().rope_diameter)
    assert abs(fixed.mean()) < 0.6 and np.abs(fixed).max() < 1.5, fixed
    surface = _sim_camera_errors(0.0)  # the points left on the surface: the sag reads high
    assert surface.mean() > fixed.mean() + 0.7, (surface, fixed)


def test_the_simulation_camera_keeps_the_fields_mask_resolution():
    """The simulation renders 320x240 (a quarter of the RealSense's pixels): its estimator segments at
    half the field's stride and margin, so the mask sees the rope through as many pixels per degree."""
    import dataclasses

    from mission.sim.camera_feed import camera_perception_settings
    from mission.sim.settings import SimSettings
    from perception.settings import SegmentationSettings

    field = PerceptionSettings.from_yaml("config/robot1.yaml")
    sim = camera_perception_settings(field, SimSettings(), L)
    scale = sim.synthetic.width / field.realsense.width
    assert scale == 0.5 and sim.synthetic.fx == pytest.approx(field.synthetic.fx * scale)
    assert sim.segmentation.stride * field.realsense.width == field.segmentation.stride * sim.synthetic.width
    assert sim.segmentation.roi_margin_px == field.segmentation.roi_margin_px // 2
    one = field.replace(segmentation=SegmentationSettings(stride=1, roi_margin_px=0))
    kept = camera_perception_settings(one, SimSettings(), L).segmentation  # never below 1; regions off stay off
    assert (kept.stride, kept.roi_margin_px) == (1, 0)
    assert dataclasses.replace(sim.segmentation, stride=field.segmentation.stride,
                               roi_margin_px=field.segmentation.roi_margin_px) == field.segmentation
