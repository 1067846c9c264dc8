"""World <-> geodetic <-> PX4 local NED, against pymap3d's full geodetic chain, with two different origins."""
import math

import numpy as np
import pymap3d
import pytest

from mission.frames import (GeoPoint, WorldNedTransform, geodetic_to_ned, geodetic_to_world, ned_to_geodetic,
                            ned_to_world, ned_vec_to_world, world_to_geodetic, world_to_ned, world_vec_to_ned,
                            yaw_ned_to_world, yaw_world_to_ned)
from planner.validate import InputError

BASE = GeoPoint(37.4100, -5.9900, 30.0)
ORIGIN1 = GeoPoint(37.41012, -5.98985, 31.2)  # ~13 m north, ~13 m east, 1.2 m above the base
ORIGIN2 = GeoPoint(37.40991, -5.99021, 29.4)  # the other vehicle: south-west, lower


def reference_world_to_ned(p_W, base, origin):
    """W -> ENU at base -> geodetic -> NED at origin, all by pymap3d."""
    lat, lon, alt = pymap3d.enu2geodetic(-p_W[1], p_W[0], p_W[2], base.lat_deg, base.lon_deg, base.alt_m)
    return np.array(pymap3d.geodetic2ned(lat, lon, alt, origin.lat_deg, origin.lon_deg, origin.alt_m))


def test_world_axes_are_north_west_up():
    # 10 m along x_W is north, along y_W is west, along z_W is up: check with pymap3d's geodetic offsets
    north = world_to_geodetic([10.0, 0.0, 0.0], BASE)
    west = world_to_geodetic([0.0, 10.0, 0.0], BASE)
    up = world_to_geodetic([0.0, 0.0, 10.0], BASE)
    assert north.lat_deg > BASE.lat_deg and north.lon_deg == pytest.approx(BASE.lon_deg, abs=1e-12)
    assert west.lon_deg < BASE.lon_deg and west.lat_deg == pytest.approx(BASE.lat_deg, abs=1e-6)
    assert up.alt_m == pytest.approx(40.0, abs=1e-6)
    assert geodetic_to_world(north, BASE) == pytest.approx([10, 0, 0], abs=1e-6)


@pytest.mark.parametrize("origin", [ORIGIN1, ORIGIN2])
def test_transform_matches_full_pymap3d_chain_within_a_millimetre_over_a_kilometre(origin):
    T = WorldNedTransform(BASE, origin)
    rng = np.random.default_rng(7)
    points = np.vstack([rng.uniform(-1000, 1000, (50, 3)) * [1, 1, 0.1], [[0, 0, 0], [1000, -1000, 50]]])
    got = T.world_to_ned(points)
    for p, g in zip(points, got):
        assert np.linalg.norm(g - reference_world_to_ned(p, BASE, origin)) < 1e-3
    assert T.ned_to_world(got) == pytest.approx(points, abs=1e-6)
    # the functional forms agree with the cached one
    assert world_to_ned(points[5], BASE, origin) == pytest.approx(got[5], abs=1e-9)
    assert ned_to_world(got[5], BASE, origin) == pytest.approx(points[5], abs=1e-6)


def test_two_origins_put_the_same_world_point_at_different_ned_and_back():
    p = np.array([3.0, -7.0, 2.5])
    n1, n2 = world_to_ned(p, BASE, ORIGIN1), world_to_ned(p, BASE, ORIGIN2)
    assert np.linalg.norm(n1 - n2) > 20.0
    # the difference is the offset between the origins, as pymap3d sees it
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
    assert got == pytest.approx(T.world_to_ned(p + v) - T.world_to_ned(p), abs=1e-9)
    assert got == pytest.approx([0.5, 1.2, -0.3], abs=1e-4)
    assert ned_vec_to_world(got, BASE, ORIGIN2) == pytest.approx(v, abs=1e-12)
    assert np.linalg.norm(got) == pytest.approx(np.linalg.norm(v), rel=1e-12)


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
