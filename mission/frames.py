"""World frame <-> geodetic <-> each vehicle's PX4 local NED (DESIGN.md §2), one place, tested.

**PX4's local projection** (PX4-Autopilot src/lib/geo/geo.cpp `MapProjection::project` /
`reproject`, radius `CONSTANTS_RADIUS_OF_EARTH` = 6 371 000 m in src/lib/geo/geo.h): an azimuthal
equidistant projection on a sphere of radius R around a reference point (lat0, lon0) — the point at
great-circle angle c and initial bearing β from the reference lands at (north, east) = R·c·(cos β, sin β):

    cos c = sin φ0 sin φ + cos φ0 cos φ cos Δλ,        k = c / sin c   (k = 1 at c = 0)
    north = k R (cos φ0 sin φ - sin φ0 cos φ cos Δλ),  east = k R cos φ sin Δλ

and back, with c = √(north² + east²)/R:

    φ = asin(cos c sin φ0 + (north/R) sin c cos φ0 / c),
    λ = λ0 + atan2((east/R) sin c, c cos φ0 cos c - (north/R) sin φ0 sin c).

Altitudes are AMSL as PX4 reports them; PX4's local down is **origin altitude - altitude** (no
curvature term). A WGS-84 tangent plane (what this module used before, through ECEF) differs from
this by ~0.2 % of the distance to the origin: ~0.29 m at 150 m (issue 13).

World W: origin at the RTK base (`base`, a GeoPoint), x north, y west, z up (m). W is built the way
PX4 builds a local frame, with the base as the reference point: (x, -y) = project(lat, lon; base),
z = alt - base.alt. So W and each vehicle's NED are the same kind of frame around different points,
and W -> NED goes through geodetic coordinates exactly as PX4's own conversions do.

Vehicle local NED: origin at that vehicle's EKF origin (GPS_GLOBAL_ORIGIN, not HOME), x north, y
east, z down (m). Each vehicle has its own origin, so the same world point has different NED
coordinates on the two vehicles.

`WorldNedTransform` maps points exactly (closed form, vectorised: a few µs per call) and free
vectors (velocity, acceleration, force) with the Jacobian of the point map at the base (the
projection is not affine: the Jacobian varies by ~1e-5 per 100 m, i.e. µm/s on a 0.5 m/s velocity).

Yaw: world yaw ψ (from north, counter-clockwise about up) is NED yaw -ψ (from north, clockwise
seen from above); the meridian convergence between base and origin (≈ 1e-5 rad per km) is neglected.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.frames import wrap_angle
from planner.validate import InputError



@dataclass(frozen=True)
class GeoPoint:
    """A geodetic position: latitude and longitude in degrees (WGS-84), altitude in metres AMSL (above
    mean sea level: PX4's datum for its EKF origin and altitudes, and so the world origin's too)."""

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


#: PX4's CONSTANTS_RADIUS_OF_EARTH (m), src/lib/geo/geo.h
EARTH_RADIUS_M = 6371000.0


def _project1(lat_deg: float, lon_deg: float, ref: GeoPoint) -> tuple[float, float]:
    lat, dlon = math.radians(lat_deg), math.radians(lon_deg - ref.lon_deg)
    lat0 = math.radians(ref.lat_deg)
    s0, c0, s, c, cdl = math.sin(lat0), math.cos(lat0), math.sin(lat), math.cos(lat), math.cos(dlon)
    ang = math.acos(min(max(s0 * s + c0 * c * cdl, -1.0), 1.0))
    k = ang / math.sin(ang) if ang > 0 else 1.0
    return k * (c0 * s - s0 * c * cdl) * EARTH_RADIUS_M, k * c * math.sin(dlon) * EARTH_RADIUS_M


def _reproject1(north: float, east: float, ref: GeoPoint) -> tuple[float, float]:
    x, y = north / EARTH_RADIUS_M, east / EARTH_RADIUS_M
    ang = math.hypot(x, y)
    if ang == 0:
        return ref.lat_deg, ref.lon_deg
    lat0 = math.radians(ref.lat_deg)
    s0, c0, sc, cc = math.sin(lat0), math.cos(lat0), math.sin(ang), math.cos(ang)
    lat = math.asin(min(max(cc * s0 + x * sc * c0 / ang, -1.0), 1.0))
    return math.degrees(lat), ref.lon_deg + math.degrees(math.atan2(y * sc, ang * c0 * cc - x * s0 * sc))


def project(lat_deg, lon_deg, ref: GeoPoint):
    """PX4's MapProjection::project: (lat, lon) degrees -> (north, east) m around `ref`.
    Scalars in, floats out; arrays in, arrays out."""
    if np.ndim(lat_deg) == 0 and np.ndim(lon_deg) == 0:
        return _project1(float(lat_deg), float(lon_deg), ref)
    lat = np.radians(np.asarray(lat_deg, float))
    dlon = np.radians(np.asarray(lon_deg, float) - ref.lon_deg)
    lat0 = math.radians(ref.lat_deg)
    s0, c0 = math.sin(lat0), math.cos(lat0)
    s, c, cdl = np.sin(lat), np.cos(lat), np.cos(dlon)
    ang = np.arccos(np.clip(s0 * s + c0 * c * cdl, -1.0, 1.0))
    sin_ang = np.sin(ang)
    k = np.divide(ang, sin_ang, out=np.ones_like(ang), where=ang > 0)
    return k * (c0 * s - s0 * c * cdl) * EARTH_RADIUS_M, k * c * np.sin(dlon) * EARTH_RADIUS_M


def reproject(north, east, ref: GeoPoint):
    """PX4's MapProjection::reproject: (north, east) m around `ref` -> (lat, lon) degrees.
    Scalars in, floats out; arrays in, arrays out."""
    if np.ndim(north) == 0 and np.ndim(east) == 0:
        return _reproject1(float(north), float(east), ref)
    x, y = np.asarray(north, float) / EARTH_RADIUS_M, np.asarray(east, float) / EARTH_RADIUS_M
    lat0 = math.radians(ref.lat_deg)
    s0, c0 = math.sin(lat0), math.cos(lat0)
    ang = np.hypot(x, y)
    sc, cc = np.sin(ang), np.cos(ang)
    x_over = np.divide(x * sc, ang, out=np.zeros_like(ang), where=ang > 0)
    lat = np.arcsin(np.clip(cc * s0 + x_over * c0, -1.0, 1.0))
    lon = math.radians(ref.lon_deg) + np.arctan2(y * sc, ang * c0 * cc - x * s0 * sc)
    return np.degrees(lat), np.degrees(lon)


def world_to_geodetic(p_W, base: GeoPoint) -> GeoPoint | list[GeoPoint]:
    """World point (m) -> GeoPoint. For an (N,3) array, a list of GeoPoints."""
    p = _vec3(p_W, "p_W")
    lat, lon = reproject(p[..., 0], -p[..., 1], base)
    alt = base.alt_m + p[..., 2]
    if p.ndim == 1:
        return GeoPoint(float(lat), float(lon), float(alt))
    return [GeoPoint(float(a), float(b), float(c)) for a, b, c in zip(lat, lon, alt)]


def geodetic_to_world(geo: GeoPoint, base: GeoPoint) -> np.ndarray:
    """GeoPoint -> world point (m)."""
    n, e = project(geo.lat_deg, geo.lon_deg, base)
    return np.array([float(n), -float(e), geo.alt_m - base.alt_m])


def geodetic_to_ned(geo: GeoPoint, ekf_origin: GeoPoint) -> np.ndarray:
    """GeoPoint -> local NED (m) of a vehicle whose EKF origin is `ekf_origin`, as PX4 computes it."""
    n, e = project(geo.lat_deg, geo.lon_deg, ekf_origin)
    return np.array([float(n), float(e), ekf_origin.alt_m - geo.alt_m])


def ned_to_geodetic(p_ned, ekf_origin: GeoPoint) -> GeoPoint:
    """Local NED (m) -> GeoPoint, as PX4 computes it."""
    p = _vec3(p_ned, "p_ned")
    lat, lon = reproject(p[0], p[1], ekf_origin)
    return GeoPoint(float(lat), float(lon), ekf_origin.alt_m - float(p[2]))


# -- the transform ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class WorldNedTransform:
    """W <-> one vehicle's local NED: points exactly through geodetic coordinates (PX4's projection
    at both ends), free vectors with R_ned_world, the Jacobian of the point map at the base."""

    base: GeoPoint
    ekf_origin: GeoPoint
    R_ned_world: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        h = 1.0  # m; the map is smooth at this scale (second derivative ~1/R)
        cols = [(self.world_to_ned(h * e) - self.world_to_ned(-h * e)) / (2 * h) for e in np.eye(3)]
        R = np.array(cols, dtype=float).T
        R.setflags(write=False)
        Ri = np.linalg.inv(R)
        Ri.setflags(write=False)
        object.__setattr__(self, "R_ned_world", R)
        object.__setattr__(self, "_R_world_ned", Ri)

    def world_to_ned(self, p_W) -> np.ndarray:
        """World point(s) (m, shape (3,) or (N,3)) -> local NED (m)."""
        p = _vec3(p_W, "p_W")
        if p.ndim == 1:
            lat, lon = _reproject1(float(p[0]), -float(p[1]), self.base)
            n, e = _project1(lat, lon, self.ekf_origin)
            return np.array([n, e, self.ekf_origin.alt_m - (self.base.alt_m + float(p[2]))])
        lat, lon = reproject(p[..., 0], -p[..., 1], self.base)
        n, e = project(lat, lon, self.ekf_origin)
        d = self.ekf_origin.alt_m - (self.base.alt_m + p[..., 2])
        return np.stack([n, e, d], axis=-1)

    def ned_to_world(self, p_ned) -> np.ndarray:
        p = _vec3(p_ned, "p_ned")
        if p.ndim == 1:
            lat, lon = _reproject1(float(p[0]), float(p[1]), self.ekf_origin)
            x, e = _project1(lat, lon, self.base)
            return np.array([x, -e, (self.ekf_origin.alt_m - float(p[2])) - self.base.alt_m])
        lat, lon = reproject(p[..., 0], p[..., 1], self.ekf_origin)
        x, e = project(lat, lon, self.base)
        z = (self.ekf_origin.alt_m - p[..., 2]) - self.base.alt_m
        return np.stack([x, -e, z], axis=-1)

    def world_vec_to_ned(self, v_W) -> np.ndarray:
        """A free vector (velocity m/s, acceleration m/s², force N): the map's Jacobian at the base."""
        return _vec3(v_W, "v_W") @ self.R_ned_world.T

    def ned_vec_to_world(self, v_ned) -> np.ndarray:
        return _vec3(v_ned, "v_ned") @ self._R_world_ned.T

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
