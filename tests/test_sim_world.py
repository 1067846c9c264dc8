"""World models of the simulator: rope coupling, litter drift and capture, wind and GPS, settings."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mission.sim.disturbances import GaussMarkov, Gps, Wind
from mission.sim.litter import (Litter, distance_xy_to_pieces, downwash_velocity, hook_segment,
                                polyline_at_arclength, wet_pieces)
from mission.sim.rope_coupling import attachment_point, rope_state
from mission.sim.settings import (CaptureSettings, DownwashSettings, GpsSettings, LitterSettings,
                                  RopeSimSettings, WindSettings, parse_event_flag, parse_simulation)
from planner.validate import InputError

G = 9.81
L, M = 2.8, 0.25


# -- rope coupling ------------------------------------------------------------------------------
def test_rope_forces_balance_the_weight_and_pull_along_the_rope():
    a1, a2 = np.array([0.3, 1.0, 2.0]), np.array([0.1, -0.9, 1.7])
    rope = rope_state(a1, a2, L, M, RopeSimSettings(segments=400))
    # Static equilibrium of the rope: the ends hold its weight.
    np.testing.assert_allclose(rope.f1 + rope.f2, [0, 0, -M * G], atol=1e-6)
    # Each end is pulled along the rope's tangent (finite difference of the sampled shape).
    for f, p0, p1 in ((rope.f1, rope.points[0], rope.points[1]), (rope.f2, rope.points[-1], rope.points[-2])):
        tangent = (p1 - p0) / np.linalg.norm(p1 - p0)
        assert np.dot(f / np.linalg.norm(f), tangent) > 0.9999
    # The sampled shape has the rope's length.
    assert np.sum(np.linalg.norm(np.diff(rope.points, axis=0), axis=1)) == pytest.approx(L, rel=1e-4)
    assert not rope.taut and not rope.bounded


def test_rope_tension_is_close_to_the_parabola_model_for_a_shallow_rope():
    # Parabola model (DESIGN.md §3): d = 2.0 -> t ≈ 1.41 N; the catenary differs by a few percent at most.
    rope = rope_state(np.array([0, 1.0, 2]), np.array([0, -1.0, 2]), L, M, RopeSimSettings())
    assert rope.tension[0] == pytest.approx(1.41, rel=0.05)
    assert rope.tension[0] == pytest.approx(rope.tension[1], rel=1e-9)


def test_taut_rope_stays_bounded_and_pulls_the_ends_together():
    s = RopeSimSettings(taut_stiffness=400.0, max_force=30.0)
    a1 = np.array([0.0, 0.0, 2.0])
    prev = None
    for chord in np.linspace(2.78, 3.2, 30):
        a2 = np.array([0.0, -chord, 2.0])
        rope = rope_state(a1, a2, L, M, s)
        assert np.all(np.isfinite(rope.f1)) and np.linalg.norm(rope.f1) <= 30.0 + 1e-9
        e12 = (a2 - a1) / chord
        assert rope.f1 @ e12 > 0 and rope.f2 @ e12 < 0     # towards each other
        if prev is not None:
            assert np.linalg.norm(rope.f1) >= prev - 1e-9   # monotone in the stretch
        prev = np.linalg.norm(rope.f1)
    assert rope.taut and rope.bounded and rope.stretch == pytest.approx(0.4)


def test_attachment_point_is_below_the_centre_of_mass_along_the_body_axis():
    p = attachment_point([1, 2, 3], [0, 0, 2.0], 0.12)
    np.testing.assert_allclose(p, [1, 2, 2.88])
    tilted = attachment_point([0, 0, 0], [math.sin(0.3), 0, math.cos(0.3)], 0.12)
    assert np.linalg.norm(tilted) == pytest.approx(0.12)


# -- litter -------------------------------------------------------------------------------------
def test_arclength_resampling_of_a_bent_polyline():
    pts = np.array([[0, 0, 0], [3, 0, 0], [3, 4, 0]], float)        # lengths 3 and 4
    np.testing.assert_allclose(polyline_at_arclength(pts, [0, 1.5, 3, 5, 7]), [[0, 0, 0], [1.5, 0, 0], [3, 0, 0], [3, 2, 0], [3, 4, 0]])
    seg = hook_segment(pts, 2.0, n=5)                                  # middle 2 m: s in [2.5, 4.5]
    np.testing.assert_allclose(seg[0], [2.5, 0, 0])
    np.testing.assert_allclose(seg[-1], [3, 1.5, 0])


def test_wet_part_of_a_v_shaped_hook_matches_geometry():
    # V with vertex at z = 0, slopes ±1: the part below z = h has horizontal half-width h.
    y = np.linspace(-0.2, 0.2, 41)
    poly = np.stack([np.zeros_like(y), y, np.abs(y)], -1)
    pieces = wet_pieces(poly, 0.05)
    ys = np.concatenate([p[:, 1] for p in pieces])
    assert ys.min() == pytest.approx(-0.05) and ys.max() == pytest.approx(0.05)
    assert len(wet_pieces(poly + [0, 0, 0.06], 0.05)) == 0


def test_distance_to_pieces_against_brute_force():
    rng = np.random.default_rng(1)
    pieces = [rng.normal(size=(2, 3)) for _ in range(4)]
    dense = np.concatenate([p[0] + np.linspace(0, 1, 20001)[:, None] * (p[1] - p[0]) for p in pieces])
    for _ in range(5):
        c = rng.normal(size=3) * 2
        brute = np.min(np.hypot(dense[:, 0] - c[0], dense[:, 1] - c[1]))
        assert distance_xy_to_pieces(c, pieces) == pytest.approx(brute, abs=1e-4)
    assert distance_xy_to_pieces([0, 0, 0], np.zeros((0, 2, 3))) == math.inf


def test_downwash_vanishes_below_the_robot_peaks_at_the_jet_radius_and_decays():
    s = DownwashSettings(induced_velocity=6.0, core_radius=0.25, spread=0.25)
    robot = np.array([[1.0, 2.0, 1.5]])
    assert np.linalg.norm(downwash_velocity([1.0, 2.0, 0], robot, s)) == 0.0
    r = np.linspace(0.01, 4.0, 800)
    speed = np.array([np.linalg.norm(downwash_velocity([1.0 + x, 2.0, 0], robot, s)) for x in r])
    sigma = 0.25 + 0.25 * 1.5
    assert r[np.argmax(speed)] == pytest.approx(sigma, abs=0.01)
    assert speed.max() == pytest.approx(6.0 * 0.25 / sigma, rel=1e-3)
    assert speed[-1] < 0.01 * speed.max()
    # Outward, and weaker from higher up at the same distance.
    u = downwash_velocity([1.5, 2.0, 0], robot, s)
    assert u[0] > 0 and abs(u[1]) < 1e-12 and u[2] == 0
    high = downwash_velocity([1.5, 2.0, 0], np.array([[1.0, 2.0, 3.0]]), s)
    assert np.linalg.norm(high) < np.linalg.norm(u)


def _litter(**kw):
    return Litter([0, 0, 0], LitterSettings(**kw), DownwashSettings(), CaptureSettings(), np.zeros(3), 0.30)


def test_litter_drift_in_a_current_matches_the_ode_solution():
    tau, c = 1.5, np.array([0.2, -0.1, 0.0])
    lit = Litter([0, 0, 0], LitterSettings(relaxation_time=tau), DownwashSettings(), CaptureSettings(), c, 0.30)
    far_rope = np.array([[50, 0, 5.0], [50, 1, 5.0]])               # nowhere near, not wet
    robots = np.array([[100, 0, 2.0], [100, 1, 2.0]])               # no downwash here
    for k in range(300):
        lit.step(k * 0.01, 0.01, robots, np.zeros(3), far_rope)
    sol = solve_ivp(lambda t, y: np.concatenate([y[2:], (c[:2] - y[2:]) / tau]), (0, 3.0), [0, 0, 0, 0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(lit.state.position[:2], sol.y[:2, -1], atol=1e-8)
    assert not lit.state.captured


def test_litter_is_pushed_away_from_a_robot_hovering_beside_it():
    lit = _litter()
    robots = np.array([[0.4, 0.0, 1.5], [100.0, 0, 2.0]])
    far_rope = np.array([[50, 0, 5.0], [50, 1, 5.0]])
    for k in range(200):
        lit.step(k * 0.01, 0.01, robots, np.zeros(3), far_rope)
    assert lit.state.position[0] < -0.01


def test_capture_needs_the_hook_in_the_water_and_then_follows_the_rope():
    lit = _litter(radius=0.1)
    robots = np.array([[100.0, 0, 2.0], [100.0, 1, 2.0]])
    y = np.linspace(1.4, -1.4, 57)
    def rope(x, z0):                 # a rope in the plane x = const, lowest at z0
        return np.stack([np.full_like(y, x), y, z0 + 0.5 * y**2], -1)
    assert not lit.step(0.0, 0.01, robots, np.zeros(3), rope(0.0, 0.2))   # over it, but 20 cm up
    assert not lit.step(0.01, 0.01, robots, np.zeros(3), rope(0.3, 0.0))  # wet, but 30 cm away
    assert lit.step(0.02, 0.01, robots, np.zeros(3), rope(0.12, 0.0))     # wet, within 0.1 + 0.05
    assert lit.state.captured and lit.state.captured_at == pytest.approx(0.03)
    lit.step(0.03, 0.01, robots, np.zeros(3), rope(0.5, 1.0))
    np.testing.assert_allclose(lit.state.position, [0.5, 0.0, 1.0], atol=1e-9)


# -- disturbances -------------------------------------------------------------------------------
def test_gauss_markov_has_the_stated_std_and_correlation_time():
    gm = GaussMarkov(0.7, 2.0, np.random.default_rng(3), dim=3)
    dt, n = 0.1, 60000
    xs = np.array([gm.step(dt).copy() for _ in range(n)])
    assert np.std(xs) == pytest.approx(0.7, rel=0.05)
    lag = int(2.0 / dt)
    rho = np.mean([np.corrcoef(xs[:-lag, k], xs[lag:, k])[0, 1] for k in range(3)])
    assert rho == pytest.approx(math.exp(-1), abs=0.05)


def test_wind_drag_and_gps_error_are_reproducible_for_a_seed():
    w = Wind(WindSettings(velocity=np.array([2.0, 0, 0]), gust_std=0.0, drag=0.3), np.random.default_rng(0))
    np.testing.assert_allclose(w.force([0.5, 0, 0]), [0.45, 0, 0])
    g1 = Gps(GpsSettings(kind="gps", noise_std=0.3, bias=None, bias_std=1.0), np.random.default_rng(5))
    g2 = Gps(GpsSettings(kind="gps", noise_std=0.3, bias=None, bias_std=1.0), np.random.default_rng(5))
    for _ in range(10):
        g1.step(0.1), g2.step(0.1)
    np.testing.assert_array_equal(g1.error, g2.error)
    assert np.linalg.norm(g1.bias) > 0
    rtk = Gps(GpsSettings(), np.random.default_rng(5))
    assert np.all(rtk.bias == 0) and np.linalg.norm(rtk.error) < 0.2


# -- settings -----------------------------------------------------------------------------------
def test_simulation_section_defaults_and_overrides():
    s = parse_simulation(None)
    assert s.gps["robot1"].kind == "rtk" and s.camera.enabled and s.events == ()
    s = parse_simulation({"seed": 4, "wind": {"velocity": [1, 2, 0], "gust_std": 0.5},
                          "gps": {"robot2": {"kind": "gps", "bias": [0.5, 0, 0]}},
                          "events": [{"at": 7, "kill": "robot2"}, {"at": 5, "rc_switch": "robot1"}]})
    assert s.seed == 4 and s.gps["robot2"].noise_std == 0.5 and list(s.gps["robot2"].bias) == [0.5, 0, 0]
    assert [(e.at, e.kind, e.robot) for e in s.events] == [(5, "rc_switch", "robot1"), (7, "kill", "robot2")]


@pytest.mark.parametrize("data, key", [
    ({"wind": {"gust_std": -1}}, "simulation.wind.gust_std"),
    ({"wind": {"gusts": 1}}, "simulation.wind.gusts"),
    ({"gps": {"robot3": {}}}, "simulation.gps.robot3"),
    ({"gps": {"robot1": {"kind": "dgps"}}}, "simulation.gps.robot1.kind"),
    ({"camera": {"frame_drop": 1.5}}, "simulation.camera.frame_drop"),
    ({"events": [{"at": 1}]}, "simulation.events[0]"),
    ({"events": [{"at": 1, "kill": "robot9"}]}, "simulation.events[0].kill"),
    ({"camera_rate_hz": 100, "physics_rate_hz": 50}, "simulation.camera_rate_hz"),
])
def test_bad_simulation_keys_are_named(data, key):
    with pytest.raises(InputError) as err:
        parse_simulation(data, source="s.yaml")
    assert err.value.key == key and err.value.source == "s.yaml"


def test_event_flag():
    e = parse_event_flag("5.5:kill:robot2")
    assert (e.at, e.kind, e.robot) == (5.5, "kill", "robot2")
    with pytest.raises(InputError):
        parse_event_flag("5:explode:robot2")
