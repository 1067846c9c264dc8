"""World frame <-> geodetic <-> each vehicle's PX4 local NED (DESIGN.md §2), one place, tested.

World W: origin at the RTK base (`base`, a GeoPoint), x north, y west, z up (m). As a local
tangent frame it is ENU rotated: (e, n, u) = (-y, x, z).

Vehicle local NED: origin at that vehicle's EKF origin (GPS_GLOBAL_ORIGIN), x north, y east, z
down (m). Each vehicle has its own origin, so the same world point has different NED coordinates on
the two vehicles.

Both are tangent planes of the WGS-84 ellipsoid (pymap3d's ENU/NED), so W -> NED is an exact affine
map through ECEF:

    p_ecef = ecef(base) + R_ecef_enu(base) · S · p_W,      S = [[0,-1,0],[1,0,0],[0,0,1]]  (W -> ENU)
    p_ned  = R_ned_ecef(origin) · (p_ecef - ecef(origin))

`WorldNedTransform` precomputes the 3x3 matrix and the offset (a few µs per call instead of a full
geodetic chain); tests check it against pymap3d's geodetic chain.

Yaw: world yaw ψ (from north, counter-clockwise about up) is NED yaw -ψ (from north, clockwise
seen from above). The two tangent planes are also rotated about the vertical by the meridian
convergence Δlon·sin(lat) (≈ 1e-5 rad per km of separation between base and origin), which is
neglected for yaw.

Altitudes: `alt_m` is the height the GeoPoint was given in (the project uses AMSL as PX4 reports it,
treated as the ellipsoidal height of pymap3d; the offset between the two cancels in every difference
taken here). PX4's own local frame is an azimuthal-equidistant projection with z = -(alt - alt_origin);
it differs from the tangent plane by r²/(2R) in z: 0.8 mm at 100 m from the origin, 8 cm at 1 km.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pymap3d

from planner.frames import wrap_angle
from planner.validate import InputError

_W_TO_ENU = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
_NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class GeoPoint:
    """A geodetic position: latitude and longitude in degrees (WGS-84), altitude in metres."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        for name, lo, hi in (("lat_deg", -90.0, 90.0), ("lon_deg", -180.0, 180.0), ("alt_m", -1000.0, 20000.0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise InputError(f"must be a number, got {value!r}", name)
            if not (math.isfinite(value) and lo <= value <= hi):
                raise InputError(f"must be in [{lo:g}, {hi:g}], got {value}", name)
            object.__setattr__(self, name, float(value))

    @classmethod
    def parse(cls, text: str, key: str = "home") -> "GeoPoint":
        """'lat,lon,alt' (degrees, degrees, metres) -> GeoPoint; an InputError naming `key` otherwise."""
        parts = [p.strip() for p in str(text).split(",")]
        if len(parts) != 3:
            raise InputError(f"must be 'lat,lon,alt' (degrees, degrees, metres), got {text!r}", key)
        try:
            lat, lon, alt = (float(p) for p in parts)
        except ValueError:
            raise InputError(f"must be three numbers 'lat,lon,alt', got {text!r}", key) from None
        try:
            return cls(lat, lon, alt)
        except InputError as exc:
            raise InputError(f"{exc.key}: {exc.message}", key) from None

    def __str__(self) -> str:
        return f"{self.lat_deg:.7f},{self.lon_deg:.7f},{self.alt_m:.2f}"


def _vec3(p, name: str) -> np.ndarray:
    a = np.asarray(p, dtype=float)
    if a.shape[-1:] != (3,):
        raise ValueError(f"{name} must have 3 components (last axis), got shape {a.shape}")
    return a


# -- full chain via pymap3d (the reference; geodetic in and out) ---------------------------------
def world_to_geodetic(p_W, base: GeoPoint) -> GeoPoint | list[GeoPoint]:
    """World point (m) -> GeoPoint. For an (N,3) array, a list of GeoPoints."""
    p = _vec3(p_W, "p_W")
    lat, lon, alt = pymap3d.enu2geodetic(-p[..., 1], p[..., 0], p[..., 2], base.lat_deg, base.lon_deg, base.alt_m)
    if p.ndim == 1:
        return GeoPoint(float(lat), float(lon), float(alt))
    return [GeoPoint(float(a), float(b), float(c)) for a, b, c in zip(lat, lon, alt)]


def geodetic_to_world(geo: GeoPoint, base: GeoPoint) -> np.ndarray:
    """GeoPoint -> world point (m)."""
    e, n, u = pymap3d.geodetic2enu(geo.lat_deg, geo.lon_deg, geo.alt_m, base.lat_deg, base.lon_deg, base.alt_m)
    return np.array([float(n), -float(e), float(u)])


def geodetic_to_ned(geo: GeoPoint, ekf_origin: GeoPoint) -> np.ndarray:
    """GeoPoint -> local NED (m) of a vehicle whose EKF origin is `ekf_origin`."""
    n, e, d = pymap3d.geodetic2ned(geo.lat_deg, geo.lon_deg, geo.alt_m,
                                   ekf_origin.lat_deg, ekf_origin.lon_deg, ekf_origin.alt_m)
    return np.array([float(n), float(e), float(d)])


def ned_to_geodetic(p_ned, ekf_origin: GeoPoint) -> GeoPoint:
    """Local NED (m) -> GeoPoint."""
    p = _vec3(p_ned, "p_ned")
    lat, lon, alt = pymap3d.ned2geodetic(p[0], p[1], p[2], ekf_origin.lat_deg, ekf_origin.lon_deg, ekf_origin.alt_m)
    return GeoPoint(float(lat), float(lon), float(alt))


# -- the cached affine map -------------------------------------------------------------------------
def _ecef(geo: GeoPoint) -> np.ndarray:
    return np.array(pymap3d.geodetic2ecef(geo.lat_deg, geo.lon_deg, geo.alt_m), dtype=float)


def _R_ecef_enu(geo: GeoPoint) -> np.ndarray:
    """Columns: the east, north, up unit vectors at `geo`, in ECEF (from pymap3d.enu2uvw)."""
    cols = [pymap3d.enu2uvw(*basis, geo.lat_deg, geo.lon_deg) for basis in np.eye(3)]
    return np.array(cols, dtype=float).T


@dataclass(frozen=True)
class WorldNedTransform:
    """W <-> one vehicle's local NED, precomputed: p_ned = R_ned_world p_W + t_ned (exact affine map)."""

    base: GeoPoint
    ekf_origin: GeoPoint
    R_ned_world: np.ndarray = field(init=False, repr=False, compare=False)
    t_ned: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        R_ecef_ned = _R_ecef_enu(self.ekf_origin) @ _NED_TO_ENU
        R_ecef_world = _R_ecef_enu(self.base) @ _W_TO_ENU
        R = R_ecef_ned.T @ R_ecef_world
        t = R_ecef_ned.T @ (_ecef(self.base) - _ecef(self.ekf_origin))
        R.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "R_ned_world", R)
        object.__setattr__(self, "t_ned", t)

    def world_to_ned(self, p_W) -> np.ndarray:
        """World point(s) (m, shape (3,) or (N,3)) -> local NED (m)."""
        return _vec3(p_W, "p_W") @ self.R_ned_world.T + self.t_ned

    def ned_to_world(self, p_ned) -> np.ndarray:
        return (_vec3(p_ned, "p_ned") - self.t_ned) @ self.R_ned_world

    def world_vec_to_ned(self, v_W) -> np.ndarray:
        """A free vector (velocity m/s, force N): rotation only."""
        return _vec3(v_W, "v_W") @ self.R_ned_world.T

    def ned_vec_to_world(self, v_ned) -> np.ndarray:
        return _vec3(v_ned, "v_ned") @ self.R_ned_world

    @staticmethod
    def yaw_world_to_ned(psi):
        return yaw_world_to_ned(psi)

    @staticmethod
    def yaw_ned_to_world(yaw_ned):
        return yaw_ned_to_world(yaw_ned)


# -- functional forms (cache a WorldNedTransform in loops) -------------------------------------------
def world_to_ned(p_W, base: GeoPoint, ekf_origin: GeoPoint) -> np.ndarray:
    """World point(s) (m) -> the local NED (m) of the vehicle with EKF origin `ekf_origin`."""
    return WorldNedTransform(base, ekf_origin).world_to_ned(p_W)


def ned_to_world(p_ned, base: GeoPoint, ekf_origin: GeoPoint) -> np.ndarray:
    return WorldNedTransform(base, ekf_origin).ned_to_world(p_ned)


def world_vec_to_ned(v_W, base: GeoPoint, ekf_origin: GeoPoint) -> np.ndarray:
    return WorldNedTransform(base, ekf_origin).world_vec_to_ned(v_W)


def ned_vec_to_world(v_ned, base: GeoPoint, ekf_origin: GeoPoint) -> np.ndarray:
    return WorldNedTransform(base, ekf_origin).ned_vec_to_world(v_ned)


def yaw_world_to_ned(psi):
    """World yaw ψ (rad, CCW from north about up) -> PX4 NED yaw (rad, CW from north), wrapped to [-π, π)."""
    return wrap_angle(-np.asarray(psi, dtype=float) if np.ndim(psi) else -float(psi))


def yaw_ned_to_world(yaw_ned):
    """PX4 NED yaw (rad) -> world yaw ψ (rad), wrapped to [-π, π)."""
    return wrap_angle(-np.asarray(yaw_ned, dtype=float) if np.ndim(yaw_ned) else -float(yaw_ned))
