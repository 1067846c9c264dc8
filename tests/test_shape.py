"""The shape planner against brute force, an independent optimiser (SciPy SLSQP), the paper's own
formulation in CasADi, geometry and finite differences."""
import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.optimize import LinearConstraint, brentq, minimize

from planner import rope
from planner.catenary import G
from planner.frames import psi_from_attachments, world_to_parabola
from planner.scenario import Scenario
from planner.shape import PerStepIpopt, plan_scenario, sigmoid_weight
from planner.validate import InputError

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"


def scenario_dict(name: str = "grass_straight") -> dict:
    return yaml.safe_load((SCENARIOS / f"{name}.yaml").read_text())


@pytest.fixture(scope="module")
def straight_plan():
    return plan_scenario(Scenario.from_dict(scenario_dict("grass_straight")))


@pytest.fixture(scope="module")
def semicircle_plan():
    return plan_scenario(Scenario.from_dict(scenario_dict("grass_semicircle")))


def brute_force_d(w_gr: np.ndarray, d_max: np.ndarray, d_min: float, L=2.8, Lh=0.3, m=0.25, n=12001):
    """Per-step optimum by exhaustive search over d, with a and d_hook from root-finding on the arc
    length g(a, d) = F(ad)/(2a) (checked against quadrature in test_rope), J as printed in the paper."""
    d_grid = np.linspace(d_min, float(d_max.max()), n)
    F = lambda v: v * math.sqrt(1 + v * v) + math.asinh(v)
    a_grid = np.array([brentq(lambda a: F(a * d) / (2 * a) - L, 1e-9, 1e3, xtol=1e-15) for d in d_grid])
    dh_grid = np.array([brentq(lambda x: F(a * x) / (2 * a) - Lh, 0.0, Lh, xtol=1e-15) for a in a_grid])
    u = a_grid * d_grid
    t = m * G * np.sqrt(1 + u * u) / (2 * u)
    J = t[None, :] + w_gr[:, None] * (Lh - dh_grid)[None, :]
    J = np.where(d_grid[None, :] <= d_max[:, None] + 1e-12, J, np.inf)
    return d_grid[np.argmin(J, axis=1)], d_grid[1] - d_grid[0]


@pytest.mark.slow
def test_per_step_optimum_equals_brute_force():
    # strong weight and a height limit that binds near the litter and relaxes during the ascent, so the
    # optimum visits d_min, the interior and d_max
    d = scenario_dict("grass_straight")
    d["weights"]["w"] = 10.0
    d["robots"]["min_height"] = 1.22
    plan = plan_scenario(Scenario.from_dict(d))
    steps = np.linspace(0, plan.n - 1, 120).round().astype(int)
    ref, step = brute_force_d(plan.w_gr[steps], plan.d_max[steps], plan.d_min)
    assert np.max(np.abs(plan.d[steps] - ref)) < max(1e-3, step)
    at_max = np.isclose(plan.d, plan.d_max, rtol=0, atol=1e-9)
    at_min = np.isclose(plan.d, plan.d_min, rtol=0, atol=1e-9)
    assert at_max.any() and at_min.any() and (~at_max & ~at_min).any()


@pytest.mark.slow
def test_per_step_optimum_equals_the_papers_formulation_in_ipopt(straight_plan):
    plan = straight_plan
    steps = np.linspace(0, plan.n - 1, 25).round().astype(int)
    baseline = PerStepIpopt(2.8, 0.3, 0.25, plan.d_min)
    a, d = baseline.solve_all(plan.w_gr[steps], plan.d_max[steps])
    assert np.allclose(d, plan.d[steps], atol=1e-6) and np.allclose(a, plan.a[steps], rtol=1e-5)


@pytest.mark.slow
def test_design_sanity_numbers_of_the_per_step_optimum():
    # DESIGN.md §4: with w_gr = w constant and d_min = 0.5, w = 0 / 1 / 1.5 / 10 give d* = 0.5 / ≈1.22 / ≈1.32 / ≈1.74
    d = scenario_dict("grass_straight")
    d["robots"]["min_separation"] = 0.5
    d["weights"].update(k_gr=0.0)  # the sigmoid is then constant w / 2: double w to get w_gr = w
    for w, expect in [(0.0, 0.5), (1.0, 1.22), (1.5, 1.32), (10.0, 1.74)]:
        d["weights"]["w"] = 2 * w
        plan = plan_scenario(Scenario.from_dict(copy.deepcopy(d)))
        assert np.allclose(plan.w_gr, w)
        assert plan.d == pytest.approx(np.full(plan.n, expect), abs=0.006)


def test_weight_zero_keeps_the_minimum_separation():
    d = scenario_dict("grass_semicircle")
    d["weights"]["w"] = 0.0
    plan = plan_scenario(Scenario.from_dict(d))
    assert np.allclose(plan.d, plan.d_min)


def test_sigmoid_weight_as_printed(straight_plan):
    plan = straight_plan
    dist = np.linalg.norm(plan.hook - np.array([-3.6, 7.0, 0.0]), axis=1)
    assert np.allclose(plan.w_gr, 1.0 / (1.0 + np.exp(-(1.0 - dist))))
    assert float(sigmoid_weight(1e4, 1.0, 1.0, 1.0)) == 0.0


@pytest.mark.slow
def test_rate_limited_horizon_matches_an_independent_optimiser():
    d = scenario_dict("grass_straight")
    d["hook_reference"].update(rate_hz=10, start=[-3.6, 4.5, 0.0])
    d["hook_reference"]["segments"] = [{"line": {"velocity": [0.0, 0.5, 0.0], "duration": 10.0}}]
    d["hook_reference"]["max_accel"] = None  # a constant-speed sweep: the limit binds over the whole horizon
    d["weights"]["w"] = 4.0
    free = plan_scenario(Scenario.from_dict(copy.deepcopy(d)))
    rate = 0.05
    d["robots"]["max_separation_rate"] = rate
    plan = plan_scenario(Scenario.from_dict(d))
    assert plan.solver["method"] == "horizon"
    assert np.max(np.abs(np.diff(free.d))) * 10 > 2 * rate  # the limit binds
    assert np.max(np.abs(np.diff(plan.d))) <= rate / 10 * (1 + 1e-9)
    assert np.all(plan.d >= plan.d_min - 1e-9) and np.all(plan.d <= plan.d_max + 1e-9)

    L, Lh, m = 2.8, 0.3, 0.25

    def total(dd):
        u = rope.u_from_separation(dd, L)
        return float(np.sum(rope.tension(u, m) + plan.w_gr * rope.unused_width(u / dd, Lh)))

    def gradient(dd):  # dJ/dd = J'(u) / (dd/du), from the derivatives checked in test_rope
        u = rope.u_from_separation(dd, L)
        _, ddh = rope.hook_width_from_u(u, L, Lh)
        return (rope.tension_derivative(u, m) - plan.w_gr * ddh) / rope.separation_from_u_derivative(u, L)

    n = plan.n
    diff = LinearConstraint(np.eye(n, k=1)[:-1] - np.eye(n)[:-1], -rate / 10, rate / 10)
    x0 = np.full(n, plan.d_min)
    res = minimize(total, x0, jac=gradient, method="SLSQP", bounds=[(plan.d_min, float(x)) for x in plan.d_max],
                   constraints=[diff], options={"ftol": 1e-13, "maxiter": 1000})
    assert res.success
    assert total(plan.d) <= res.fun + 1e-7
    assert np.max(np.abs(plan.d - res.x)) < 1e-3
    # the per-step plan is a lower bound on the cost
    assert total(free.d) <= total(plan.d)


@pytest.mark.slow
def test_rate_limited_windows_equal_the_whole_horizon_solve(monkeypatch):
    # on a long horizon only windows around the binding places are solved together; the result must be
    # the solve of the whole horizon at once (itself checked against SLSQP above)
    import planner.shape as shape

    d = scenario_dict("grass_straight")
    d["hook_reference"].update(rate_hz=20, start=[-3.6, -3.0, 0.0])
    d["hook_reference"]["segments"] = [{"line": {"velocity": [0.0, 0.5, 0.0], "until": "litter"}},
                                       {"line": {"velocity": [0.0, 0.5, 0.1], "duration": 10.0}}]
    d["weights"]["w"] = 4.0
    d["robots"]["max_separation_rate"] = 0.08
    sc = Scenario.from_dict(d)
    windowed = plan_scenario(sc)
    assert windowed.solver["method"] == "horizon" and windowed.solver["window_steps"] < windowed.n
    monkeypatch.setattr(shape, "_dilate", lambda mask, margin: np.ones_like(mask, dtype=bool))
    whole = plan_scenario(sc)
    assert whole.solver["window_steps"] == whole.n
    assert np.max(np.abs(windowed.d - whole.d)) < 1e-5
    assert np.max(np.abs(np.diff(windowed.d))) <= 0.08 / 20 * (1 + 1e-9)


def test_robots_hold_the_planned_rope(semicircle_plan):
    plan = semicircle_plan
    z_att = plan.attach_offset
    a1 = plan.robot1.position - [0, 0, z_att]
    a2 = plan.robot2.position - [0, 0, z_att]
    chord = a1 - a2
    assert np.allclose(np.hypot(chord[:, 0], chord[:, 1]), plan.d) and np.allclose(chord[:, 2], 0)
    mid = 0.5 * (a1 + a2)
    assert np.allclose(mid[:, :2], plan.hook[:, :2]) and np.allclose(mid[:, 2] - plan.hook[:, 2], plan.a * plan.d ** 2 / 4)
    # robot 1 at +d/2 y_T: the yaw recovered from the attachments is the plan's yaw
    assert np.allclose(np.cos(psi_from_attachments(a1, a2) - plan.psi), 1.0)
    # the rope's plane is perpendicular to the horizontal travel
    v = plan.hook_velocity
    moving = np.hypot(v[:, 0], v[:, 1]) > 1e-3
    assert np.allclose(np.einsum("ij,ij->i", chord[moving, :2], v[moving, :2]), 0, atol=1e-9)
    assert np.allclose(plan.robot1.yaw, plan.psi) and np.allclose(plan.robot2.yaw, plan.psi)
    # the lowest robot respects the height limit
    assert plan.robot1.position[:, 2].min() >= 1.0 - 1e-9


def test_servo_reference_is_the_parabola_through_the_attachments_in_frame_P(straight_plan):
    plan = straight_plan
    for k in np.linspace(0, plan.n - 1, 9).round().astype(int):
        a1 = plan.robot1.position[k] - [0, 0, plan.attach_offset]
        a2 = plan.robot2.position[k] - [0, 0, plan.attach_offset]
        pts = world_to_parabola(np.array([a1, a2, plan.hook[k]]), a1, plan.psi[k])
        a, b, psi = plan.servo_reference.sample(plan.t[k])
        y, z = pts[:, 1], pts[:, 2]
        assert np.allclose(a * y * y + b * y, z, atol=1e-9)
        assert np.allclose(pts[:, 0], 0, atol=1e-9) and y[1] == pytest.approx(-plan.d[k])
        assert psi == pytest.approx(plan.psi[k])


def _regimes(plan, reference_starts):
    """Samples whose neighbours share the segment and the active bound, where derivatives are smooth."""
    seg = np.searchsorted(reference_starts, plan.t, side="right")
    bound = np.where(np.isclose(plan.d, plan.d_min, rtol=0, atol=1e-9), 1, np.where(np.isclose(plan.d, plan.d_max, rtol=0, atol=1e-9), 2, 0))
    key = seg * 3 + bound
    ok = np.zeros(plan.n, bool)
    ok[1:-1] = (key[:-2] == key[1:-1]) & (key[2:] == key[1:-1])
    return ok


@pytest.mark.slow
@pytest.mark.parametrize("name,bound_height", [("grass_straight", None), ("grass_semicircle", None),
                                               ("grass_straight", 1.22)])
def test_velocities_are_the_derivatives_of_the_positions(name, bound_height):
    from planner.shape import hook_reference

    d = scenario_dict(name)
    if bound_height is not None:  # d follows the height limit d_max^h(z_hook) while the hook rises
        d["weights"]["w"] = 10.0
        d["robots"]["min_height"] = bound_height
    sc = Scenario.from_dict(d)
    sc.hook_reference = type(sc.hook_reference)(500.0, sc.hook_reference.start, sc.hook_reference.segments,
                                                sc.hook_reference.litter_tolerance)
    plan = plan_scenario(sc)
    smooth = _regimes(plan, hook_reference(sc).start_times)
    assert smooth.mean() > 0.98
    if bound_height is not None:
        assert np.sum(smooth & np.isclose(plan.d, plan.d_max, rtol=0, atol=1e-9) & (plan.hook_velocity[:, 2] > 0)) > 100
    for r in (plan.robot1, plan.robot2):
        fd = np.gradient(r.position, plan.t, axis=0)
        assert np.max(np.abs(fd - r.velocity)[smooth]) < 2e-4
    assert np.max(np.abs(np.gradient(plan.d, plan.t) - plan.separation_rate)[smooth]) < 2e-4
    assert np.max(np.abs(np.gradient(np.unwrap(plan.psi), plan.t) - plan.psi_rate)[smooth]) < 1e-6


def test_tension_and_roll_columns(straight_plan):
    plan = straight_plan
    u = plan.a * plan.d
    assert np.allclose(plan.tension, 0.25 * G * np.sqrt(1 + u * u) / (2 * u))
    H = 0.25 * G / (2 * u)
    assert np.allclose(plan.roll_deg, np.degrees(np.arctan2(H, (2.0 + 0.125) * G)))
    assert np.all(plan.roll_deg <= 15 + 1e-9)
    # every step keeps the rope's length
    assert np.allclose(rope.arc_length(plan.a, plan.d), 2.8, rtol=1e-10)


def test_infeasible_separation_limits_name_the_cause():
    d = scenario_dict()
    d["robots"]["min_height"] = 2.5  # even the minimum separation hangs the hook too low
    with pytest.raises(InputError, match="min_height") as err:
        plan_scenario(Scenario.from_dict(d, "s.yaml"))
    assert err.value.key == "robots.min_separation" and err.value.source == "s.yaml"
    d = scenario_dict()
    d["robots"].update(max_roll_deg=0.2, min_separation=2.0)
    with pytest.raises(InputError, match="max_roll_deg") as err:
        plan_scenario(Scenario.from_dict(d))
    assert err.value.key == "robots.min_separation"


def test_litter_never_approached_is_an_error():
    d = scenario_dict()
    d["litter"] = [3.0, 7.0, 0.0]  # 6.6 m beside the path
    with pytest.raises(InputError, match="never reaches") as err:
        plan_scenario(Scenario.from_dict(d))
    assert err.value.key == "hook_reference.segments[0].line"


@pytest.mark.parametrize("max_accel", [None, 0.25])
def test_abrupt_turn_is_an_error_naming_the_segment(max_accel):
    d = scenario_dict()
    d["hook_reference"]["max_accel"] = max_accel
    # blended (max_accel), the reversal passes through rest and flips the yaw by 180° at once
    d["hook_reference"]["segments"] = [{"line": {"velocity": [0, 0.5, 0], "duration": 5}},
                                       {"line": {"velocity": [0, -0.5, 0], "duration": 5}}]
    with pytest.raises(InputError, match="max_yaw_rate_deg") as err:
        plan_scenario(Scenario.from_dict(d))
    assert err.value.key == "hook_reference.segments[1].line"


def test_robots_start_and_end_at_rest_and_follow_the_smoothed_hook():
    from planner.shape import hook_reference

    d = scenario_dict("water_channel")
    d["hook_reference"]["rate_hz"] = 100
    sc = Scenario.from_dict(d)
    plan = plan_scenario(sc)
    smooth = _regimes(plan, hook_reference(sc).start_times)
    smooth[1:200] = True  # the first two seconds: the start ramp, where the old plans stepped
    for r in (plan.robot1, plan.robot2):
        assert np.allclose(r.velocity[[0, -1]], 0.0, atol=1e-9)
        # the feed-forward velocity is the derivative of the planned positions (no velocity step)
        fd = np.gradient(r.position, plan.t, axis=0)
        assert np.max(np.abs(fd - r.velocity)[smooth]) < 2e-4
        # over the start and stop ramps it changes by at most max_accel (plus the rope's slow motion);
        # elsewhere the per-step optimum's own kinks (d leaving d_min, the cusp of ‖p - litter‖) remain
        step = np.linalg.norm(np.diff(r.velocity, axis=0), axis=1) * 100
        assert np.max(step[:200]) < 0.26 and np.max(step[-200:]) < 0.26
    assert np.allclose(plan.hook_velocity[[0, -1]], 0.0, atol=1e-9)
