"""The pure pieces of the runner shell (mission/runner_adapt.py): the frame conversion at the vehicle
boundary against PX4's projection written independently (tests/test_frames.py), the absolute-deadline schedule against brute force, the
peer-halt rule, the correction rate limit, command mapping."""
import math

import numpy as np
import pytest

from mission.frames import GeoPoint
from mission.link.messages import Command
from mission.observation import Abort, Prepare, Start
from mission.runner_adapt import (DeadlineSchedule, FrameCache, JitterStats, PeerHaltWatch, RateLimiter,
                                  command_from_message, setpoint_to_ned, telemetry_from_state)
from mission.setpoints import Setpoint
from mission.vehicle import VehicleState
from tests.test_frames import destination, great_circle_ned

BASE = GeoPoint(37.4125, -6.0011, 10.0)
ORIGINS = [GeoPoint(37.4131, -6.0020, 12.5), GeoPoint(37.4110, -5.9990, 8.0)]


def world_from_ned_reference(p_ned, origin: GeoPoint) -> np.ndarray:
    """NED of `origin` -> geodetic -> PX4-like frame of the base -> W (x = n, y = -e, z = -d), by the
    great-circle definition of PX4's projection."""
    n, e, d = great_circle_ned(destination(origin, *p_ned), BASE)
    return np.array([n, -e, -d])


@pytest.mark.parametrize("origin", ORIGINS)
def test_telemetry_is_the_world_position_of_the_vehicle(origin):
    cache = FrameCache(BASE)
    p_ned, v_ned, yaw_ned = np.array([23.0, -41.0, -3.5]), np.array([0.4, -0.2, -0.1]), 0.7
    vs = VehicleState(time=100.0, connected=True, position_ned=p_ned, velocity_ned=v_ned, position_time=99.95,
                      yaw_ned=yaw_ned, ekf_origin=origin, flight_mode="OFFBOARD", armed=True, in_air=True,
                      gps_fix_type=6, battery_fraction=0.8)
    tel = telemetry_from_state(vs, cache.update(origin), now_mono=100.0)
    np.testing.assert_allclose(tel.position, world_from_ned_reference(p_ned, origin), atol=1e-3)
    # velocity: the difference quotient of the reference chain along v (a free vector)
    h = 1.0
    v_ref = (world_from_ned_reference(p_ned + h * v_ned, origin) - world_from_ned_reference(p_ned, origin)) / h
    np.testing.assert_allclose(tel.velocity, v_ref, atol=1e-5)
    assert tel.yaw == pytest.approx(-0.7)
    assert tel.age == pytest.approx(0.05)
    assert tel.battery_percent == pytest.approx(80.0)
    assert tel.ekf_origin_known and tel.flight_mode == "OFFBOARD" and tel.gps_fix_type == 6


def test_two_origins_see_the_same_world_point_differently_and_setpoints_round_trip():
    target = Setpoint(np.array([-4.2, 3.1, 1.6]), np.array([0.0, 0.5, 0.1]), math.radians(90))
    neds = []
    for origin in ORIGINS:
        tf = FrameCache(BASE).update(origin)
        p, v, yaw = setpoint_to_ned(target, tf)
        np.testing.assert_allclose(world_from_ned_reference(p, origin), target.position, atol=1e-3)
        assert yaw == pytest.approx(-math.pi / 2)
        assert v[1] == pytest.approx(-0.5, abs=1e-4) and v[2] == pytest.approx(-0.1, abs=1e-4)   # west = -east; up = -down (tangent planes tilt ~1e-5 rad per 100 m)
        neds.append(p)
    assert np.linalg.norm(neds[0] - neds[1]) > 100.0   # the origins are ~250 m apart


def test_no_origin_means_no_position_and_the_cache_follows_origin_changes():
    vs = VehicleState(time=5.0, connected=True, position_ned=np.zeros(3), velocity_ned=np.zeros(3),
                      position_time=5.0, yaw_ned=0.0)
    cache = FrameCache(BASE)
    tel = telemetry_from_state(vs, cache.update(None), 5.0)
    assert not tel.ekf_origin_known and np.all(np.isnan(tel.position))
    no_pos = VehicleState(time=5.0, connected=True)
    assert telemetry_from_state(no_pos, cache.update(ORIGINS[0]), 5.0).age == math.inf
    first = cache.transform
    assert cache.update(ORIGINS[0]) is first and cache.changes == 0
    assert cache.update(ORIGINS[1]) is not first and cache.changes == 1


def test_deadline_schedule_keeps_the_grid_and_skips_missed_deadlines():
    rng = np.random.default_rng(3)
    T, start = 0.02, 1000.0
    s = DeadlineSchedule(T, start)
    total_skipped = 0
    for _ in range(2000):
        prev = s.deadline
        # a tick finishes somewhere between on time and 5 periods late
        now = prev + rng.exponential(0.3) * T * (5 if rng.random() < 0.05 else 1)
        d = s.advance(now)
        k = (d - start) / T
        assert abs(k - round(k)) < 1e-6                       # on the absolute grid: no drift
        assert d > prev
        # brute force: the first grid deadline after prev that is not more than one period past
        expect = prev + T
        while now - expect > T:
            expect += T
            total_skipped += 1
        assert d == pytest.approx(expect)
    assert s.skipped == total_skipped
    with pytest.raises(ValueError):
        DeadlineSchedule(0.0, 0.0)


def test_peer_halt_forwards_news_once():
    w = PeerHaltWatch(peer=2)
    assert w.update(None, "", own_active=False) is None
    assert w.update("aborted", "old run", own_active=False) is None     # found halted, we are on the ground
    assert w.update("waiting_plan", "", own_active=False) is None       # it restarted
    a = w.update("passive", "pilot switched to POSCTL", own_active=False)
    assert isinstance(a, Abort) and a.origin == "peer" and "robot 2 is passive" in a.reason and "POSCTL" in a.reason
    assert w.update("passive", "", own_active=True) is None             # once
    flying = PeerHaltWatch(peer=1)
    assert flying.update("aborted", "geofence", own_active=True) is not None


def test_peer_halt_merges_the_state_message_and_the_pose():
    """The State message (state, reason) wins; a pose that already shows a halt the State does not
    (lost or late) halts at once, without a reason; with neither there is nothing to decide."""
    assert PeerHaltWatch(peer=2).observe(None, None, own_active=True) is None
    assert PeerHaltWatch(peer=2).observe(("executing", ""), "executing", own_active=True) is None
    a = PeerHaltWatch(peer=2).observe(("aborted", "geofence"), "aborted", own_active=True)
    assert a.reason == "robot 2 is aborted: geofence"
    assert PeerHaltWatch(peer=2).observe(("executing", ""), "passive", own_active=True).reason == "robot 2 is passive"
    assert PeerHaltWatch(peer=2).observe(None, "aborted", own_active=True).reason == "robot 2 is aborted"


def test_correction_rate_limit_at_50_hz_ticks():
    rl = RateLimiter(1 / 30)
    ticks = np.arange(0, 10, 0.02)
    sent = [t for t in ticks if rl.ready(t)]
    assert len(sent) <= 10 * 30 + 1
    assert np.min(np.diff(sent)) >= 1 / 30 - 1e-9
    assert len(sent) >= 10 * 25 - 1        # every second tick: 25 Hz


def test_commands_map_to_core_commands_and_jitter_summary():
    d = "ab" * 32
    assert command_from_message(Command("prepare", 1, 0.0, plan_digest=d)) == Prepare(d)
    assert command_from_message(Command("start", 2, 0.0, t0=12.5, plan_digest=d)) == Start(12.5, d)
    a = command_from_message(Command("abort", 3, 0.0, reason="wind"))
    assert a == Abort("wind", "ground")
    j = JitterStats()
    assert j.summary()["n"] == 0
    xs = np.random.default_rng(1).exponential(0.001, 1000)
    for x in xs:
        j.add(x)
    s = j.summary()
    assert s["p99_ms"] == pytest.approx(np.percentile(xs, 99) * 1e3) and s["max_ms"] == pytest.approx(xs.max() * 1e3)
