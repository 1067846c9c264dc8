"""Hook reference trajectories against brute force (closest approach), finite differences and geometry."""
import math

import numpy as np
import pytest

from planner.reference import (ArcSpec, LineSpec, WaypointsSpec, build_reference, travel_yaw)
from planner.validate import InputError


def closest_time_brute(f, t_max: float, litter, n: int = 200001) -> float:
    """argmin over a dense grid of the horizontal distance of f(t) (n,3) to the litter."""
    t = np.linspace(0.0, t_max, n)
    p = f(t)
    return float(t[np.argmin(np.hypot(p[:, 0] - litter[0], p[:, 1] - litter[1]))])


def test_line_with_duration_then_until_litter():
    litter = np.array([-3.6, 7.0, 0.0])
    ref = build_reference([-3.6, 3.0, 0.0], [LineSpec(np.array([0.0, 0.5, 0.0]), 2.0, key="s0"),
                                             LineSpec(np.array([0.05, 0.5, 0.0]), until_litter=True, key="s1")],
                          litter, litter_tolerance=0.3)
    # second line from [-3.6, 4, 0]: the brute-force closest approach of the unbounded line
    start = np.array([-3.6, 4.0, 0.0])
    t_star = closest_time_brute(lambda t: start + t[:, None] * np.array([0.05, 0.5, 0.0]), 20.0, litter)
    assert ref.duration == pytest.approx(2.0 + t_star, abs=2e-4)
    p, v, a = ref.evaluate(np.array([0.0, 1.0, 2.0, ref.duration]))
    assert np.allclose(p[:3], [[-3.6, 3.0, 0], [-3.6, 3.5, 0], [-3.6, 4.0, 0]])
    assert np.allclose(v[1], [0, 0.5, 0]) and np.allclose(v[3], [0.05, 0.5, 0]) and np.allclose(a, 0)


def test_sampling_is_uniform_and_starts_at_zero():
    ref = build_reference([0, 0, 0], [LineSpec(np.array([1.0, 0, 0]), 2.01)], np.zeros(3))
    t, p, v, a = ref.sample(50)
    assert t[0] == 0.0 and np.allclose(np.diff(t), 0.02)
    assert t[-1] <= ref.duration < t[-1] + 0.02
    assert np.allclose(p[:, 0], t)


@pytest.mark.parametrize("velocity,message", [([0, -0.5, 0], "moves away"), ([0, 0, 0.3], "no horizontal velocity"),
                                               ([1.0, 0.5, 0], "never reaches")])
def test_line_that_never_approaches_the_litter_is_an_error(velocity, message):
    with pytest.raises(InputError, match=message) as err:
        build_reference([0, 3, 0], [LineSpec(np.array(velocity, float), until_litter=True,
                                             key="hook_reference.segments[0].line")], np.array([0, 7, 0.0]), 0.3, "s.yaml")
    assert err.value.key == "hook_reference.segments[0].line" and err.value.source == "s.yaml"


@pytest.mark.parametrize("direction", [1, -1])
def test_arc_geometry_speed_and_until_litter(direction):
    litter = np.array([0.0, 4.0, 0.0]) if direction == 1 else np.array([0.0, -4.1, 0.0])
    ref = build_reference([4.0, 0.0, 0.2], [ArcSpec(np.array([0.0, 0.0]), 0.5, direction=direction, until_litter=True)],
                          litter, litter_tolerance=0.3)
    t, p, v, a = ref.sample(100)
    assert np.allclose(np.hypot(p[:, 0], p[:, 1]), 4.0) and np.allclose(p[:, 2], 0.2)
    assert np.allclose(np.linalg.norm(v, axis=1), 0.5)
    # counter-clockwise seen from above means the angular momentum points up
    assert np.all(np.sign(p[:, 0] * v[:, 1] - p[:, 1] * v[:, 0]) == direction)
    # velocity and acceleration are the derivatives of the sampled positions
    assert np.allclose(np.gradient(p, t, axis=0)[1:-1], v[1:-1], atol=1e-5)
    assert np.allclose(np.gradient(v, t, axis=0)[1:-1], a[1:-1], atol=1e-5)
    ang = lambda s: 4.0 * np.stack([np.cos(direction * 0.125 * s), np.sin(direction * 0.125 * s), 0 * s], -1)
    assert ref.duration == pytest.approx(closest_time_brute(ang, 50.0, litter), abs=5e-4)
    # the quarter turn of the paper's "semicircle" takes (π/2) R / v
    if direction == 1:
        assert ref.duration == pytest.approx(math.pi / 2 * 4.0 / 0.5, rel=1e-12)


def test_arc_by_angle_and_errors():
    ref = build_reference([2.0, 0.0, 0.0], [ArcSpec(np.array([0.0, 0.0]), 1.0, angle=math.pi)], np.zeros(3))
    p, _, _ = ref.evaluate(np.array([ref.duration]))
    assert np.allclose(p[0], [-2.0, 0.0, 0.0], atol=1e-12)
    with pytest.raises(InputError, match="equally far"):
        build_reference([2.0, 0, 0], [ArcSpec(np.zeros(2), 1.0, until_litter=True, key="k")], np.zeros(3))
    with pytest.raises(InputError, match="radius 0") as err:
        build_reference([0.0, 0, 0], [ArcSpec(np.zeros(2), 1.0, angle=1.0, key="k")], np.ones(3))
    assert err.value.key == "k.center"
    with pytest.raises(InputError, match="never reaches"):
        build_reference([2.0, 0, 0], [ArcSpec(np.zeros(2), 1.0, until_litter=True)], np.array([5.0, 5.0, 0]), 0.3)


def _waypoint_ref(v_in=None):
    specs = [WaypointsSpec(np.array([[2.0, 1.0, 0.0], [3.0, 3.0, 0.3], [1.0, 4.0, 0.3], [0.0, 6.0, 0.0]]), 0.5)]
    if v_in is not None:
        specs.insert(0, LineSpec(np.array(v_in, float), 1.0))
    return build_reference([0.0, 0.0, 0.0], specs, np.zeros(3))


def test_waypoints_pass_through_the_points_smoothly():
    ref = _waypoint_ref()
    seg = ref.segments[0]
    p, v, a = ref.evaluate(seg.knots)
    assert np.allclose(p, [[0, 0, 0], [2, 1, 0], [3, 3, 0.3], [1, 4, 0.3], [0, 6, 0]], atol=1e-10)
    # starts and ends at the given speed along the first/last leg, with zero acceleration
    assert np.allclose(v[0], 0.5 * np.array([2, 1, 0]) / math.sqrt(5)) and np.allclose(a[[0, -1]], 0, atol=1e-9)
    assert np.allclose(v[-1], 0.5 * np.array([-1, 2, -0.3]) / np.linalg.norm([-1, 2, -0.3]))
    # C² (and more) at the interior waypoints: one-sided finite differences agree from both sides
    h = 1e-4
    for tk in seg.knots[1:-1]:
        left = ref.evaluate(tk - np.array([3 * h, 2 * h, h, 0.0]))[0]
        right = ref.evaluate(tk + np.array([0.0, h, 2 * h, 3 * h]))[0]
        vl, vr = (3 * left[3] - 4 * left[2] + left[1]) / (2 * h), (-3 * right[0] + 4 * right[1] - right[2]) / (2 * h)
        al, ar = (left[3] - 2 * left[2] + left[1]) / h ** 2, (right[0] - 2 * right[1] + right[2]) / h ** 2
        assert np.allclose(vl, vr, atol=1e-5) and np.allclose(al, ar, atol=2e-3)
    t = np.linspace(0, ref.duration, 4001)
    p, v, a = ref.evaluate(t)
    assert np.allclose(np.gradient(p, t, axis=0)[1:-1], v[1:-1], atol=1e-5)
    assert np.allclose(np.gradient(v, t, axis=0)[1:-1], a[1:-1], atol=1e-4)


def test_waypoints_minimise_snap_among_interpolants():
    ref = _waypoint_ref()
    seg = ref.segments[0]
    t = np.linspace(0.0, seg.duration, 20001)
    dt = t[1] - t[0]

    def snap_cost(p):
        s = np.diff(p, n=4, axis=0) / dt ** 4
        return float(np.sum(s * s) * dt)

    base = ref.evaluate(t)[0]
    cost = snap_cost(base)
    # perturbations vanishing at every waypoint with all derivatives up to 3 zero at the ends keep the
    # interpolation and boundary conditions; every one of them costs more snap
    k = seg.knots
    for leg in range(len(k) - 1):
        for axis in range(3):
            bump = np.zeros_like(base)
            inside = (t > k[leg]) & (t < k[leg + 1])
            s = (t[inside] - k[leg]) / (k[leg + 1] - k[leg])
            bump[inside, axis] = 0.02 * np.sin(np.pi * s) ** 8
            assert snap_cost(base + bump) > cost and snap_cost(base - bump) > cost


def test_waypoints_continue_the_incoming_velocity():
    ref = _waypoint_ref(v_in=[0.0, 0.4, 0.0])
    t0 = ref.start_times[1]
    _, v, a = ref.evaluate(np.array([t0 - 1e-9, t0]))
    assert np.allclose(v[0], v[1], atol=1e-6) and np.allclose(a[1], 0, atol=1e-9)


def test_waypoints_until_litter_and_repeated_points():
    litter = np.array([3.0, 3.2, 0.0])
    specs = [WaypointsSpec(np.array([[2.0, 1.0, 0.0], [3.0, 3.0, 0.3], [1.0, 4.0, 0.3]]), 0.5, until_litter=True)]
    ref = build_reference([0.0, 0.0, 0.0], specs, litter, 0.5)
    full = build_reference([0.0, 0.0, 0.0], [WaypointsSpec(specs[0].points, 0.5)], litter)
    t_star = closest_time_brute(lambda s: full.evaluate(s)[0], full.duration, litter, n=100001)
    assert ref.duration == pytest.approx(t_star, abs=1e-3)
    with pytest.raises(InputError, match="repeats") as err:
        build_reference([0, 0, 0], [WaypointsSpec(np.array([[1.0, 0, 0], [1.0, 0, 0]]), 0.5, key="w")], litter)
    assert err.value.key == "w.points"


def test_positions_are_continuous_across_segments():
    ref = build_reference([4.0, 0.0, 0.0], [ArcSpec(np.zeros(2), 0.5, angle=math.pi / 2),
                                            LineSpec(np.array([0, 0, 0.1]), 3.0),
                                            WaypointsSpec(np.array([[-1.0, 5.0, 0.5]]), 0.5)], np.zeros(3))
    for tb in ref.start_times[1:]:
        p, _, _ = ref.evaluate(np.array([tb - 1e-9, tb]))
        assert np.allclose(p[0], p[1], atol=1e-8)


def test_travel_yaw_and_its_rate():
    ref = build_reference([4.0, 0.0, 0.0], [ArcSpec(np.zeros(2), 0.5, until_litter=True),
                                            LineSpec(np.array([0, 0, 0.1]), 2.0)], np.array([0, 4.0, 0]))
    t, p, v, a = ref.sample(50)
    psi, psi_dot = ref.travel_yaw(t, v, a)
    arc = t < ref.start_times[1]
    # on the arc the yaw is the tangent direction and turns at v / R
    assert np.allclose(np.cos(psi[arc]), v[arc, 0] / 0.5) and np.allclose(np.sin(psi[arc]), v[arc, 1] / 0.5)
    fd = np.gradient(np.unwrap(psi), t)
    assert np.allclose(fd[arc][1:-1], psi_dot[arc][1:-1], atol=1e-9)
    # during the vertical ascent the final direction of the arc is held (along -x after the quarter
    # turn), not the last sample's; the plain sample-based version lags by one sample
    assert np.allclose(np.abs(psi[~arc]), math.pi, atol=1e-12) and np.all(psi_dot[~arc] == 0)
    lagging = travel_yaw(v, a)[0]
    assert np.allclose(lagging[~arc], lagging[arc][-1])
    # a start with vertical motion takes the first valid direction
    v2 = np.array([[0, 0, 1.0], [0, 0, 1.0], [0, 1.0, 0]])
    assert np.allclose(travel_yaw(v2, np.zeros((3, 3)))[0], math.pi / 2)


# --------------------------------------------------------------------------------------------------
# max_accel: from rest, to rest, blended joins (checked by finite differences and brute force)
# --------------------------------------------------------------------------------------------------
A_MAX = 0.25
CHANNEL = dict(start=[-4.0, 0.0, 0.0], litter=np.zeros(3), tol=0.3,
               specs=[LineSpec(np.array([0.24, 0, 0]), until_litter=True, key="s0"),
                      LineSpec(np.array([0.24, 0, 0.1]), 10.0, key="s1")])
SEMICIRCLE = dict(start=[4.0, 0.0, 0.0], litter=np.array([0.0, 4.0, 0.0]), tol=0.3,
                  specs=[ArcSpec(np.zeros(2), 0.5, until_litter=True, key="s0"),
                         LineSpec(np.array([0, 0, 0.1]), 10.0, key="s1")])
# the litter 0.2 m beside a sweep that then turns left while climbing: the join changes the direction
TURN = dict(start=[0.0, 0.0, 0.0], litter=np.array([4.0, 0.2, 0.0]), tol=0.3,
            specs=[LineSpec(np.array([0.5, 0, 0]), until_litter=True, key="s0"),
                   LineSpec(np.array([0.45, 0.15, 0.1]), 6.0, key="s1")])
CHAIN = dict(start=[4.0, 0.0, 0.0], litter=np.zeros(3), tol=0.5,
             specs=[ArcSpec(np.zeros(2), 0.5, angle=math.pi / 2, key="s0"), LineSpec(np.array([0, 0, 0.1]), 3.0, key="s1"),
                    WaypointsSpec(np.array([[-1.0, 5.0, 0.5], [-3.0, 6.0, 0.5]]), 0.3, key="s2"),
                    LineSpec(np.array([-0.3, 0.0, 0.0]), 4.0, key="s3")])
WAYPOINTS_ONLY = dict(start=[0.0, 0.0, 0.0], litter=np.array([3.0, 3.2, 0.0]), tol=0.5,
                      specs=[WaypointsSpec(np.array([[2.0, 1.0, 0.0], [3.0, 3.0, 0.3], [1.0, 4.0, 0.3], [0.0, 6.0, 0.0]]),
                                           0.3, key="s0")])
CASES = {"channel": CHANNEL, "semicircle": SEMICIRCLE, "turn": TURN, "chain": CHAIN, "waypoints": WAYPOINTS_ONLY}


def _smooth(case, max_accel=A_MAX):
    return build_reference(case["start"], case["specs"], case["litter"], case["tol"], max_accel=max_accel)


@pytest.mark.parametrize("name", list(CASES))
def test_smoothed_reference_starts_and_ends_at_rest_with_bounded_acceleration(name):
    ref = _smooth(CASES[name])
    h = 1e-3
    t = np.arange(0.0, ref.duration, h)
    p, v, a = ref.evaluate(t)
    assert np.allclose(p[0], CASES[name]["start"], atol=1e-12)
    assert np.all(ref.evaluate(np.array([0.0, ref.duration]))[1] == pytest.approx(0.0, abs=1e-9))
    # the reported velocity and acceleration are the derivatives of the sampled positions / velocities
    assert np.max(np.abs(np.gradient(p, t, axis=0) - v)[1:-1]) < 1e-6
    assert np.max(np.abs(np.gradient(v, t, axis=0) - a)[1:-1]) < 1e-3
    # continuous velocity and |a| <= max_accel, measured by finite differences of the velocity
    assert np.max(np.linalg.norm(np.diff(v, axis=0), axis=1)) / h <= A_MAX * (1 + 1e-3)
    # continuous acceleration too (C²): no jump larger than a small jerk times the step
    assert np.max(np.linalg.norm(np.diff(a, axis=0), axis=1)) < 2e-3


@pytest.mark.parametrize("name", ["channel", "semicircle", "turn"])
def test_until_litter_ends_at_the_closest_approach_of_the_smoothed_path(name):
    case = CASES[name]
    ref = _smooth(case)
    t_star = closest_time_brute(lambda s: ref.evaluate(s)[0], ref.duration, case["litter"], n=400001)
    # the until-litter segment (after its start ramp) ends where the next piece starts
    assert [s.key for s in ref.segments].count("s0") >= 2
    end = max(ref.start_times[i] + s.duration for i, s in enumerate(ref.segments) if s.key == "s0"
              and not type(s).__name__ == "Blend")
    assert t_star == pytest.approx(end, abs=2 * ref.duration / 400000)
    p = ref.evaluate(np.array([t_star]))[0][0]
    assert math.hypot(p[0] - case["litter"][0], p[1] - case["litter"][1]) <= case["tol"]


def test_litter_tolerance_is_checked_on_the_smoothed_path():
    # from rest the arc keeps its radius (4 m), so a litter 0.35 m inside it is out of a 0.3 m tolerance
    with pytest.raises(InputError, match="never reaches") as err:
        build_reference([4.0, 0, 0], [ArcSpec(np.zeros(2), 0.5, until_litter=True, key="k")], np.array([0, 3.65, 0]),
                        0.3, max_accel=A_MAX)
    assert err.value.key == "k"
    ref = build_reference([4.0, 0, 0], [ArcSpec(np.zeros(2), 0.5, until_litter=True, key="k")], np.array([0, 3.75, 0]),
                          0.3, max_accel=A_MAX)
    p = ref.evaluate(np.linspace(0, ref.duration, 20001))[0]
    assert np.allclose(np.hypot(p[:, 0], p[:, 1]), 4.0)  # the start and stop ramps stay on the circle


def test_ramps_of_a_line_take_the_smoothstep_time():
    # from rest to 0.5 m/s with a smoothstep velocity: |a| peaks at 1.5 v / T, so T = 1.5 * 0.5 / 0.25 = 3 s,
    # covering half the distance of full speed; the end mirrors it: the line still ends where it did
    ref = build_reference([0, 0, 0], [LineSpec(np.array([0.5, 0, 0]), 10.0)], np.zeros(3), max_accel=A_MAX)
    assert ref.duration == pytest.approx(10.0 + 3.0, rel=1e-9)
    p = ref.evaluate(np.array([ref.duration]))[0][0]
    assert np.allclose(p, [5.0, 0, 0], atol=1e-12)
    t = np.linspace(0, ref.duration, 13001)
    assert np.max(np.abs(np.gradient(ref.evaluate(t)[1][:, 0], t))) == pytest.approx(A_MAX, rel=1e-3)


def test_null_max_accel_reproduces_the_velocity_steps_exactly():
    ref = build_reference(CHANNEL["start"], CHANNEL["specs"], CHANNEL["litter"], 0.3, max_accel=None)
    t_star = 4.0 / 0.24  # the channel's closest approach, by hand
    t = np.linspace(0.0, ref.duration, 3001)
    p, v, _ = ref.evaluate(t)
    first = t < t_star
    expect = np.where(first[:, None], [-4.0, 0, 0] + t[:, None] * [0.24, 0, 0],
                      (t[:, None] - t_star) * [0.24, 0, 0.1])
    assert ref.duration == pytest.approx(t_star + 10.0, rel=1e-12)
    assert np.max(np.abs(p - expect)) < 1e-12
    assert np.allclose(v[0], [0.24, 0, 0]) and np.allclose(v[-1], [0.24, 0, 0.1])


def test_smoothing_errors_name_the_segment():
    with pytest.raises(InputError, match="too short") as err:
        build_reference([0, 0, 0], [LineSpec(np.array([0.5, 0, 0]), 1.0, key="k")], np.zeros(3), max_accel=A_MAX)
    assert err.value.key == "k"
    with pytest.raises(InputError, match="max_accel") as err:  # 1 m/s on a 2 m circle: 0.5 m/s²
        build_reference([2.0, 0, 0], [ArcSpec(np.zeros(2), 1.0, angle=math.pi, key="arc")], np.zeros(3), max_accel=A_MAX)
    assert err.value.key == "arc"


def test_yaw_through_the_ramps_is_continuous_and_held_after_the_stop():
    ref = _smooth(SEMICIRCLE)
    t, p, v, a = ref.sample(500)
    psi, psi_dot = ref.travel_yaw(t, v, a)
    # from rest along the arc the yaw is the arc's tangent (north-west... here +y at the start)
    assert psi[0] == pytest.approx(math.pi / 2, abs=1e-9)
    fd = np.gradient(np.unwrap(psi), t)
    moving = np.hypot(v[:, 0], v[:, 1]) > 1e-6
    inner = moving & np.roll(moving, 1) & np.roll(moving, -1)
    inner[[0, -1]] = False
    assert np.max(np.abs(fd - psi_dot)[inner]) < 1e-3
    assert np.max(np.abs(np.diff(np.unwrap(psi)))) < math.radians(0.1)  # no jump anywhere


def test_blend_turning_towards_the_litter_after_until_litter_is_an_error():
    # a slow sweep passing 0.25 m beside the litter, then turning towards it: the blend after the closest
    # point of the first line comes closer still, so the segment would not end at the closest approach
    specs = [LineSpec(np.array([0.1, 0, 0]), until_litter=True, key="s0"), LineSpec(np.array([0, 0.1, 0]), 5.0, key="s1")]
    with pytest.raises(InputError, match="passes closer") as err:
        build_reference([0, 0, 0], specs, np.array([4.0, 0.25, 0]), 0.3, max_accel=A_MAX)
    assert err.value.key == "s0"
    # unsmoothed the segment simply ends at the first line's closest point (the old behaviour)
    ref = build_reference([0, 0, 0], specs, np.array([4.0, 0.25, 0]), 0.3)
    assert ref.start_times[1] == pytest.approx(40.0, rel=1e-12)
