"""Each safety rule on its own, then the supervisor that combines them."""
import numpy as np
import pytest
from matplotlib.path import Path as MplPath

from mission.safety import (Geofence, PeerWatchdog, Response, SafetySupervisor, TrackingErrorRule,
                            battery_violation, clock_violation, gps_violation, separation_violation,
                            start_time_violation)
from tests.runner_helpers import LinePlan, limits, observation, peer, telemetry

# -- geofence ---------------------------------------------------------------------------------

CONCAVE = np.array([[0, 0], [10, 0], [10, 10], [5, 4], [0, 10]], float)   # a "V" notch from the top


@pytest.mark.slow
def test_geofence_polygon_agrees_with_matplotlib_on_random_points():
    fence = Geofence(CONCAVE, 0.5, 8.0)
    rng = np.random.default_rng(1)
    pts = rng.uniform(-2, 12, size=(2000, 2))
    ref = MplPath(CONCAVE).contains_points(pts)
    # Points within 1 mm of an edge are ambiguous for either method; leave them out.
    def dist_to_edges(p):
        d = []
        for a, b in zip(CONCAVE, np.roll(CONCAVE, -1, axis=0)):
            t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0, 1)
            d.append(np.linalg.norm(p - (a + t * (b - a))))
        return min(d)
    keep = np.array([dist_to_edges(p) > 1e-3 for p in pts])
    ours = np.array([fence.contains((x, y, 1.0)) for x, y in pts])
    assert keep.sum() > 1900
    assert np.array_equal(ours[keep], ref[keep])
    assert not fence.contains((5.0, 8.0, 1.0))          # inside the notch = outside the fence
    assert fence.contains((5.0, 2.0, 1.0))


def test_geofence_altitude_band_and_box():
    fence = Geofence.box((-5, -3), (5, 3), z_min=0.5, z_max=8.0)
    assert fence.contains((4.9, -2.9, 0.5)) and fence.contains((0, 0, 8.0))
    assert "below the geofence floor" in fence.violation((0, 0, 0.3))
    assert "above the geofence ceiling" in fence.violation((0, 0, 8.1))
    assert "outside the geofence polygon" in fence.violation((5.1, 0, 2))
    assert fence.violation((0, 0, 2)) is None


def test_geofence_rejects_self_intersecting_or_degenerate_polygons():
    with pytest.raises(ValueError, match="cross"):
        Geofence(np.array([[0, 0], [10, 10], [10, 0], [0, 10]], float), 0, 5)     # bow tie
    with pytest.raises(ValueError, match="zero area"):
        Geofence(np.array([[0, 0], [1, 1], [2, 2]], float), 0, 5)
    with pytest.raises(ValueError, match="z_min"):
        Geofence.box((0, 0), (1, 1), 5, 5)


# -- simple rules -----------------------------------------------------------------------------

def test_separation_battery_gps_clock_and_start_time_rules():
    assert separation_violation([0, 0, 2], [0, 0.79, 2], 0.8) is not None
    assert separation_violation([0, 0, 2], [0, 0.6, 2.6], 0.8) is None            # 3-D: 0.85 m
    assert battery_violation(29.9, 30) and battery_violation(30, 30) is None
    assert battery_violation(None, 30) is None and battery_violation(float("nan"), 30) is None
    assert gps_violation(4, 5) and gps_violation(5, 5) is None
    assert "unknown" in clock_violation(None, 0.05)
    assert clock_violation(0.06, 0.05) and clock_violation(-0.06, 0.05) and clock_violation(0.04, 0.05) is None
    assert "past" in start_time_violation(99.9, 100.0, 30)
    assert "ahead" in start_time_violation(131.0, 100.0, 30)
    assert start_time_violation(103.0, 100.0, 30) is None


def test_tracking_error_must_persist_for_the_duration():
    rule = TrackingErrorRule(limit=1.0, duration=2.0)
    sp = np.zeros(3)
    far = np.array([1.2, 0, 0])
    assert rule.check(0.0, far, sp) is None
    assert rule.check(1.9, far, sp) is None
    assert rule.check(2.0, np.array([0.5, 0, 0]), sp) is None     # back within: the timer restarts
    assert rule.check(3.0, far, sp) is None
    assert rule.check(4.9, far, sp) is None
    assert "1.20 m" in rule.check(5.1, far, sp)


def test_peer_watchdog_freezes_at_once_and_aborts_after_the_timeout():
    dog = PeerWatchdog(freeze_after=0.3, abort_after=2.0)
    assert dog.check(0.0, True, 0.05) is None
    v = dog.check(0.1, True, 0.35)                                # stale pose
    assert v.response is Response.FREEZE
    assert dog.check(1.0, True, 1.9).response is Response.FREEZE
    assert dog.check(1.2, True, 2.1).response is Response.ABORT   # the pose age itself counts
    dog.reset()
    # Liveliness lost while the last pose is still young: freeze now, abort 2 s after the first silent tick.
    assert dog.check(10.0, False, 0.01).response is Response.FREEZE
    assert dog.check(11.9, False, 0.01).response is Response.FREEZE
    assert dog.check(12.1, False, 0.01).response is Response.ABORT
    assert dog.check(12.2, True, 0.01) is None                   # heard again: all clear


def test_lost_liveliness_aborts_sooner_than_stale_poses():
    dog = PeerWatchdog(freeze_after=0.3, abort_after=2.0, lost_abort_after=0.3)
    assert dog.check(0.0, True, 0.01) is None
    assert dog.check(0.1, False, 0.03).response is Response.FREEZE   # the peer's session just ended
    v = dog.check(0.45, False, 0.38)
    assert v.response is Response.ABORT and "lost_abort_after" in v.reason
    dog.reset()
    # the same silence with the peer still alive (a slow link) only freezes
    assert dog.check(5.0, True, 0.45).response is Response.FREEZE
    assert dog.check(6.5, True, 1.95).response is Response.FREEZE
    assert "abort_after 2" in dog.check(6.6, True, 2.05).reason


# -- supervisor -------------------------------------------------------------------------------

def _rules(violations):
    return {(v.rule, v.response) for v in violations}


def test_supervisor_all_clear_then_each_rule_aborts():
    sup = SafetySupervisor(limits())
    ok = observation(telemetry((0, 0, 2)), peer((0, -1.5, 2)))
    assert sup.check(0.0, ok, np.array([0, 0, 2.0])) == []
    cases = {
        "separation": observation(telemetry((0, 0, 2)), peer((0, -0.5, 2))),
        "geofence": observation(telemetry((0, 0, 0.2)), peer((0, -1.5, 0.2))),
        "battery": observation(telemetry((0, 0, 2), battery_percent=20.0), peer()),
        "gps": observation(telemetry((0, 0, 2), gps_fix_type=2), peer()),
        "autopilot": observation(telemetry((0, 0, 2), connected=False), peer()),
    }
    for rule, obs in cases.items():
        sup.reset()
        assert (rule, Response.ABORT) in _rules(sup.check(0.0, obs, np.array([0, 0, 2.0]))), rule
    sup.reset()
    assert ("geofence", Response.ABORT) in _rules(sup.check(0.0, ok, np.array([25.0, 0, 2.0])))   # setpoint out
    sup.reset()
    assert _rules(sup.check(0.0, observation(telemetry((0, 0, 2), age=1.5), peer()), None)) == {
        ("autopilot", Response.ABORT)}
    # A missing battery reading does not abort a flight.
    assert sup.check(0.0, observation(telemetry((0, 0, 2), battery_percent=None), peer()), None) == []


def test_supervisor_peer_silence_and_tracking_error_over_time():
    sup = SafetySupervisor(limits())
    silent = observation(telemetry((0, 0, 2)), peer((0, -1.5, 2), age=0.5))
    assert _rules(sup.check(0.0, silent, None)) == {("peer_silent", Response.FREEZE)}
    assert sup.freeze_corrections(0.0, silent)
    assert ("peer_silent", Response.ABORT) in _rules(sup.check(0.0, observation(telemetry(), peer(age=2.5)), None))
    sup.reset()
    ok = observation(telemetry((0, 0, 2)), peer())
    sp = np.array([1.5, 0, 2.0])
    assert sup.check(0.0, ok, sp) == []
    assert sup.check(2.0, ok, sp) == []
    assert _rules(sup.check(2.1, ok, sp)) == {("tracking_error", Response.ABORT)}


def test_refusals_of_prepare_and_start():
    sup = SafetySupervisor(limits())
    ok = observation(telemetry((0, 0, 2)), peer(), peer_clock_offset=0.01)
    assert sup.refuse_prepare(ok, transit_min_distance=1.2) == []
    assert any("not in the air" in r for r in sup.refuse_prepare(observation(telemetry(in_air=False), peer())))
    assert any("transits" in r for r in sup.refuse_prepare(ok, transit_min_distance=0.5))
    assert any("peer" in r for r in sup.refuse_prepare(observation(telemetry(), None)))
    assert any("battery level unknown" in r for r in sup.refuse_prepare(
        observation(telemetry(battery_percent=None), peer())))
    assert sup.refuse_start(100.0, ok, 103.0) == []
    assert any("past" in r for r in sup.refuse_start(100.0, ok, 99.0))
    assert any("disagree" in r for r in sup.refuse_start(
        100.0, observation(telemetry(), peer(), peer_clock_offset=0.2), 103.0))
    assert any("unknown" in r for r in sup.refuse_start(100.0, observation(telemetry(), peer()), 103.0))


def test_plan_check_finds_fence_exit_and_too_close_robots():
    from mission.plan_rules import PlanArrays

    sup = SafetySupervisor(limits())
    check = lambda plan: [str(r) for r in sup.check_plan(PlanArrays.of(plan, sample_dt=0.01), 1)]  # noqa: E731
    assert check(LinePlan(start=(0, 0, 2), velocity=(0.5, 0, 0), d=1.5, duration=10)) == []
    out = LinePlan(start=(15, 0, 2), velocity=(1.0, 0, 0), d=1.5, duration=10)     # leaves x = 20 at t = 5 s
    (why,) = check(out)
    assert why.startswith("geofence at t = 5.01 s")
    close = LinePlan(d=0.9)                 # 0.9 m: above min_separation 0.8, below it + the 0.15 m margin
    (why,) = check(close)
    assert why.startswith("separation at t = 0.00 s") and "min_separation 0.8 m" in why and "0.950 m" in why


def test_vectorised_fence_test_agrees_with_the_pointwise_one():
    fence = Geofence(CONCAVE, 0.5, 8.0)
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(-2, 12, 3000), rng.uniform(-2, 12, 3000), rng.uniform(0, 9, 3000)])
    pts[:10, :2] = CONCAVE[[0, 1, 2, 3, 4, 0, 1, 2, 3, 4]]                 # vertices: on the boundary
    pts[:10, 2] = 1.0
    assert np.array_equal(fence.contains_many(pts), [fence.contains(p) for p in pts])
    assert fence.contains_many(pts[:10]).all()
