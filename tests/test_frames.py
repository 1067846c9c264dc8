"""World <-> geodetic <-> PX4 local NED, against PX4's published projection, with two different origins.

PX4 (PX4-Autopilot src/lib/geo/geo.cpp, MapProjection; CONSTANTS_RADIUS_OF_EARTH = 6371000 in
src/lib/geo/geo.h) maps latitude/longitude to its local north/east with the azimuthal equidistant
projection on a sphere (the formula it cites: mathworld.wolfram.com/AzimuthalEquidistantProjection):
a point at great-circle distance s and initial bearing β from the reference is at s·(cos β, sin β);
altitudes are AMSL with down = origin altitude - altitude. The references below are that definition
written with the textbook great-circle formulas (haversine distance, initial bearing, destination
point), independent of mission.frames' code."""
import math

import numpy as np
import pymap3d
import pytest

from mission.frames import (EARTH_RADIUS_M, GeoPoint, WorldNedTransform, geodetic_to_ned, geodetic_to_world,
                            ned_to_geodetic, ned_to_world, ned_vec_to_world, world_to_geodetic, world_to_ned,
                            world_vec_to_ned, yaw_ned_to_world, yaw_world_to_ned)
from planner.validate import InputError

BASE = GeoPoint(37.4100, -5.9900, 30.0)
ORIGIN1 = GeoPoint(37.41012, -5.98985, 31.2)  # ~13 m north, ~13 m east, 1.2 m above the base
ORIGIN2 = GeoPoint(37.40991, -5.99021, 29.4)  # the other vehicle: south-west, lower
R = 6371000.0


def great_circle_ned(geo: GeoPoint, ref: GeoPoint) -> np.ndarray:
    """AEQD by definition: haversine distance s and initial bearing β from ref; down from altitudes."""
    p1, p2 = math.radians(ref.lat_deg), math.radians(geo.lat_deg)
    dl = math.radians(geo.lon_deg - ref.lon_deg)
    h = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    s = 2 * R * math.asin(math.sqrt(h))
    beta = math.atan2(math.sin(dl) * math.cos(p2), math.cos(p1) * math.sin(p2) - math.sin(p1) * math.cos(p2) * math.cos(dl))
    return np.array([s * math.cos(beta), s * math.sin(beta), ref.alt_m - geo.alt_m])


def destination(ref: GeoPoint, north: float, east: float, down: float) -> GeoPoint:
    """The point reached from ref along the great circle of bearing atan2(e, n) for √(n²+e²) m."""
    d, theta = math.hypot(north, east) / R, math.atan2(east, north)
    p1, l1 = math.radians(ref.lat_deg), math.radians(ref.lon_deg)
    p2 = math.asin(math.sin(p1) * math.cos(d) + math.cos(p1) * math.sin(d) * math.cos(theta))
    l2 = l1 + math.atan2(math.sin(theta) * math.sin(d) * math.cos(p1), math.cos(d) - math.sin(p1) * math.sin(p2))
    return GeoPoint(math.degrees(p2), math.degrees(l2), ref.alt_m - down)


def test_the_sphere_is_px4s():
    assert EARTH_RADIUS_M == 6371000.0


@pytest.mark.parametrize("distance", [0.0, 150.0, 1000.0])
@pytest.mark.parametrize("bearing_deg", [0.0, 37.0, 90.0, 200.0, 315.0])
def test_ned_is_px4s_projection_within_a_millimetre(distance, bearing_deg):
    b = math.radians(bearing_deg)
    geo = destination(ORIGIN1, distance * math.cos(b), distance * math.sin(b), -4.0)
    ned = geodetic_to_ned(geo, ORIGIN1)
    assert np.linalg.norm(ned - great_circle_ned(geo, ORIGIN1)) < 1e-3
    assert np.linalg.norm(ned[:2]) == pytest.approx(distance, abs=1e-3)
    assert ned[2] == pytest.approx(-4.0, abs=1e-9)  # down = origin altitude - altitude, no curvature term
    back = ned_to_geodetic(ned, ORIGIN1)
    assert np.linalg.norm(great_circle_ned(back, geo)[:2]) < 1e-3 and back.alt_m == pytest.approx(geo.alt_m)


def test_a_wgs84_tangent_plane_would_be_off_by_decimetres_at_150_m():
    """The error issue 13 found: 0.2 % of the distance to the origin (the suite catches a regression)."""
    geo = destination(ORIGIN1, 150.0, 0.0, 0.0)
    tangent = np.array(pymap3d.geodetic2ned(geo.lat_deg, geo.lon_deg, geo.alt_m,
                                            ORIGIN1.lat_deg, ORIGIN1.lon_deg, ORIGIN1.alt_m))
    px4 = geodetic_to_ned(geo, ORIGIN1)
    assert 0.1 < np.linalg.norm(px4[:2] - tangent[:2]) < 0.5


def test_world_axes_are_north_west_up():
    north = world_to_geodetic([10.0, 0.0, 0.0], BASE)
    west = world_to_geodetic([0.0, 10.0, 0.0], BASE)
    up = world_to_geodetic([0.0, 0.0, 10.0], BASE)
    assert north.lat_deg > BASE.lat_deg and north.lon_deg == pytest.approx(BASE.lon_deg, abs=1e-12)
    assert west.lon_deg < BASE.lon_deg and west.lat_deg == pytest.approx(BASE.lat_deg, abs=1e-6)
    assert up.alt_m == pytest.approx(40.0, abs=1e-6)
    assert geodetic_to_world(north, BASE) == pytest.approx([10, 0, 0], abs=1e-6)
    # W is PX4's own kind of local frame around the base: x = north, y = -east, z = alt - base alt
    g = world_to_geodetic([120.0, -80.0, 3.0], BASE)
    assert great_circle_ned(g, BASE) == pytest.approx([120.0, 80.0, -3.0], abs=1e-3)


@pytest.mark.parametrize("origin", [ORIGIN1, ORIGIN2])
def test_transform_is_the_geodetic_chain_within_a_millimetre_over_a_kilometre(origin):
    T = WorldNedTransform(BASE, origin)
    rng = np.random.default_rng(7)
    points = np.vstack([rng.uniform(-1000, 1000, (30, 3)) * [1, 1, 0.1], [[0, 0, 0], [1000, -1000, 50]]])
    got = T.world_to_ned(points)
    for p, g in zip(points, got):
        ref = great_circle_ned(destination(BASE, p[0], -p[1], -p[2]), origin)
        assert np.linalg.norm(g - ref) < 1e-3
        assert T.world_to_ned(p) == pytest.approx(g, abs=1e-9)  # scalar and vector paths agree
    assert T.ned_to_world(got) == pytest.approx(points, abs=1e-6)
    assert world_to_ned(points[5], BASE, origin) == pytest.approx(got[5], abs=1e-9)
    assert ned_to_world(got[5], BASE, origin) == pytest.approx(points[5], abs=1e-6)


def test_origins_150_m_apart_keep_the_span_between_two_robots():
    """Two vehicles with EKF origins 150 m away (opposite sides): the same two world points, through
    each vehicle's own NED and back through PX4's projection, keep their separation to < 1 mm."""
    o1 = destination(BASE, 150.0, 0.0, 1.0)
    o2 = destination(BASE, 0.0, -150.0, -0.5)
    a, b = np.array([3.0, 1.0, 2.0]), np.array([3.0, -0.4, 2.0])
    na, nb = world_to_ned(a, BASE, o1), world_to_ned(b, BASE, o2)
    ga, gb = ned_to_geodetic(na, o1), ned_to_geodetic(nb, o2)
    span = np.linalg.norm(great_circle_ned(ga, BASE)[:2] - great_circle_ned(gb, BASE)[:2])
    assert span == pytest.approx(1.4, abs=1e-3)


def test_two_origins_put_the_same_world_point_at_different_ned_and_back():
    p = np.array([3.0, -7.0, 2.5])
    n1, n2 = world_to_ned(p, BASE, ORIGIN1), world_to_ned(p, BASE, ORIGIN2)
    assert np.linalg.norm(n1 - n2) > 20.0
    # the difference is the offset between the origins (to the projection's distortion, µm at 20 m)
    assert n1 - n2 == pytest.approx(-geodetic_to_ned(ORIGIN1, ORIGIN2), abs=1e-3)
    g1, g2 = ned_to_geodetic(n1, ORIGIN1), ned_to_geodetic(n2, ORIGIN2)
    assert (g1.lat_deg, g1.lon_deg, g1.alt_m) == pytest.approx((g2.lat_deg, g2.lon_deg, g2.alt_m), abs=1e-9)
    assert geodetic_to_world(g1, BASE) == pytest.approx(p, abs=1e-6)


def test_the_base_is_the_world_origin_and_the_ekf_origin_is_ned_zero():
    assert world_to_ned(geodetic_to_world(ORIGIN1, BASE), BASE, ORIGIN1) == pytest.approx([0, 0, 0], abs=1e-6)
    assert ned_to_world([0, 0, 0], BASE, BASE) == pytest.approx([0, 0, 0], abs=1e-9)
    # with base == origin: n = x, e = -y, d = -z
    assert world_to_ned([1.0, 2.0, 3.0], BASE, BASE) == pytest.approx([1.0, -2.0, -3.0], abs=1e-6)


def test_vectors_rotate_without_offset():
    T = WorldNedTransform(BASE, ORIGIN2)
    v = np.array([0.5, -1.2, 0.3])
    got = world_vec_to_ned(v, BASE, ORIGIN2)
    # finite difference of the point map is the vector map
    p = np.array([4.0, 5.0, 1.0])
    assert got == pytest.approx(T.world_to_ned(p + v) - T.world_to_ned(p), abs=1e-6)
    assert got == pytest.approx([0.5, 1.2, -0.3], abs=1e-4)
    assert ned_vec_to_world(got, BASE, ORIGIN2) == pytest.approx(v, abs=1e-12)
    assert np.linalg.norm(got) == pytest.approx(np.linalg.norm(v), rel=1e-5)


def test_yaw_conversion_is_the_heading_of_the_rotated_direction():
    T = WorldNedTransform(BASE, ORIGIN1)
    for psi in np.linspace(-3.1, 3.1, 13):
        d_W = np.array([math.cos(psi), math.sin(psi), 0.0])
        d_N = T.world_vec_to_ned(d_W)
        assert yaw_world_to_ned(psi) == pytest.approx(math.atan2(d_N[1], d_N[0]), abs=1e-4)
        assert yaw_ned_to_world(yaw_world_to_ned(psi)) == pytest.approx(psi, abs=1e-12)
    assert -math.pi <= yaw_world_to_ned(-math.pi) < math.pi
    assert yaw_world_to_ned(np.array([0.5, 1.0])) == pytest.approx([-0.5, -1.0])


def test_geopoint_validation_and_parsing():
    assert GeoPoint.parse("37.41,-5.99,30") == GeoPoint(37.41, -5.99, 30.0)
    with pytest.raises(InputError, match="home.*lat,lon,alt"):
        GeoPoint.parse("37.41,-5.99")
    with pytest.raises(InputError, match="home: lat_deg: must be in"):
        GeoPoint.parse("97,0,0")
    with pytest.raises(InputError, match="three numbers"):
        GeoPoint.parse("a,b,c")
    with pytest.raises(InputError, match="lon_deg"):
        GeoPoint(0.0, float("nan"), 0.0)
    with pytest.raises(ValueError, match="3 components"):
        world_to_ned([1.0, 2.0], BASE, ORIGIN1)
