"""Hook reference trajectories p_hook(t): lines, horizontal arcs and smooth paths through waypoints.

World frame W (x north, y west, z up), metres, seconds. A reference is a chain of segments, each
starting where the previous one ended; every segment gives position, velocity and acceleration in
closed form at any time, so the planner's yaw rate and the robots' feed-forward velocities are
analytic derivatives, never finite differences.

Segments (τ = time since the segment started):
    line       p = p0 + v τ                                           (v constant; a = 0)
    arc        p = c + R (cos θ, sin θ, 0) + z0 e_z,  θ = θ0 + ω τ     (horizontal, about the vertical
               axis through c; R = horizontal distance of the start from c, ω = ±speed / R)
    waypoints  the minimum-snap path through the points at the given speed: per axis, the
               interpolating spline of degree 7 with knots at the waypoint times t_i (legs timed
               chord / speed) and velocity, acceleration and jerk clamped at both ends. A clamped
               spline of degree 2m-1 minimises ∫ |p^(m)|² dt among all interpolants with those end
               conditions (the variational property of splines); m = 4 is snap. It is C⁶ at the
               interior waypoints. It starts with the incoming velocity (or at `speed` along the
               first leg when it is the first segment) and zero acceleration and jerk, and ends at
               `speed` along its last leg.

`until: litter` ends a segment at the time the hook's *horizontal* distance to the litter is
smallest (closed form for lines and arcs, sampled and refined for waypoints). A path that moves
away from the litter, or whose closest approach is farther than `litter_tolerance`, is an
`InputError` naming the segment's key.

`travel_yaw` gives ψ_ref = atan2(ẏ, ẋ) of the hook and its rate ψ̇ = (ẋ ÿ - ẏ ẍ)/(ẋ² + ẏ²),
holding the last valid yaw while the hook moves (almost) only vertically.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline
from scipy.optimize import minimize_scalar

from planner.frames import wrap_angle
from planner.validate import InputError

#: Below this horizontal speed [m/s] the direction of travel is undefined: the yaw is held.
MIN_HORIZONTAL_SPEED = 1e-3


# --------------------------------------------------------------------------------------------------
# Segment specifications (what the scenario file says) — built into segments by `build_reference`
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LineSpec:
    """Constant velocity [m/s] for `duration` [s], or until closest to the litter."""

    velocity: np.ndarray
    duration: float | None = None
    until_litter: bool = False
    key: str = "line"


@dataclass(frozen=True)
class ArcSpec:
    """Horizontal circle about the vertical axis through `center` (x, y [m]) at `speed` [m/s].

    `direction` +1 counter-clockwise seen from above (about z_W), -1 clockwise; `angle` [rad] > 0
    or `until_litter`.
    """

    center: np.ndarray
    speed: float
    angle: float | None = None
    direction: int = 1
    until_litter: bool = False
    key: str = "arc"


@dataclass(frozen=True)
class WaypointsSpec:
    """Smooth (minimum-snap) path through `points` (k, 3) [m] at `speed` [m/s]."""

    points: np.ndarray
    speed: float
    until_litter: bool = False
    key: str = "waypoints"


SegmentSpec = LineSpec | ArcSpec | WaypointsSpec


# --------------------------------------------------------------------------------------------------
# Segments: closed-form position, velocity and acceleration over local time τ ∈ [0, duration]
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Line:
    start: np.ndarray
    velocity: np.ndarray
    duration: float
    key: str = "line"

    def evaluate(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tau = np.asarray(tau, dtype=float)[:, None]
        p = self.start + tau * self.velocity
        return p, np.broadcast_to(self.velocity, p.shape).copy(), np.zeros_like(p)


@dataclass(frozen=True)
class Arc:
    center: np.ndarray  # (2,) x, y [m]
    radius: float  # [m]
    z: float  # height of the circle [m]
    theta0: float  # [rad] angle of the start about the centre, from x_W
    omega: float  # [rad/s], signed (+ counter-clockwise)
    duration: float
    key: str = "arc"

    def evaluate(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tau = np.asarray(tau, dtype=float)
        th = self.theta0 + self.omega * tau
        c, s = np.cos(th), np.sin(th)
        r, w = self.radius, self.omega
        zeros = np.zeros_like(th)
        p = np.stack([self.center[0] + r * c, self.center[1] + r * s, np.full_like(th, self.z)], -1)
        v = np.stack([-r * w * s, r * w * c, zeros], -1)
        a = np.stack([-r * w * w * c, -r * w * w * s, zeros], -1)
        return p, v, a


@dataclass(frozen=True)
class SplinePath:
    spline: BSpline  # vector-valued (3,) over τ ∈ [0, duration]
    duration: float
    knots: np.ndarray  # waypoint times [s] (start, points...)
    key: str = "waypoints"
    _d1: BSpline = field(init=False, repr=False)
    _d2: BSpline = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_d1", self.spline.derivative(1))
        object.__setattr__(self, "_d2", self.spline.derivative(2))

    def evaluate(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tau = np.clip(np.asarray(tau, dtype=float), 0.0, self.duration)
        return self.spline(tau), self._d1(tau), self._d2(tau)


Segment = Line | Arc | SplinePath


@dataclass(frozen=True)
class HookReference:
    """A chain of segments; `evaluate(t)` at any times t [s] from the start (clamped to [0, duration])."""

    segments: tuple[Segment, ...]
    start_times: np.ndarray  # (n_segments,) [s]

    @property
    def duration(self) -> float:
        return float(self.start_times[-1] + self.segments[-1].duration)

    def segment_index(self, t: np.ndarray) -> np.ndarray:
        """Index of the segment each time belongs to (a boundary time belongs to the later segment)."""
        idx = np.searchsorted(self.start_times, np.asarray(t, dtype=float), side="right") - 1
        return np.clip(idx, 0, len(self.segments) - 1)

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (n,3) [m], velocity (n,3) [m/s] and acceleration (n,3) [m/s²] of the hook at t (n,)."""
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        idx = self.segment_index(t)
        p, v, a = (np.zeros((t.size, 3)) for _ in range(3))
        for i, seg in enumerate(self.segments):
            sel = idx == i
            if np.any(sel):
                p[sel], v[sel], a[sel] = seg.evaluate(t[sel] - self.start_times[i])
        return p, v, a

    def travel_yaw(self, t: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`travel_yaw` of samples at times t, holding the *exact* final direction of the previous segment.

        Samples of a segment without horizontal motion (a vertical ascent) before any of its own
        valid samples take the yaw at the exact end of the last earlier segment that moved
        horizontally, not that of its last sample (which lags by up to one sample period).
        """
        psi, psi_dot = travel_yaw(velocity, acceleration)
        v = np.asarray(velocity, dtype=float)
        valid = v[:, 0] ** 2 + v[:, 1] ** 2 >= MIN_HORIZONTAL_SPEED ** 2
        seg = self.segment_index(t)
        held = math.nan
        for i, s in enumerate(self.segments):
            sel = np.flatnonzero(seg == i)
            if sel.size and not math.isnan(held):
                first = sel[np.argmax(valid[sel])] if np.any(valid[sel]) else sel[-1] + 1
                lead = sel[sel < first]
                psi[lead] = wrap_angle(held)
            _, ve, _ = s.evaluate(np.array([s.duration]))
            if ve[0, 0] ** 2 + ve[0, 1] ** 2 >= MIN_HORIZONTAL_SPEED ** 2:
                held = math.atan2(ve[0, 1], ve[0, 0])
        return psi, psi_dot

    def sample(self, rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t, p, v, a) at the uniform times k / rate_hz, k = 0 … ⌊duration·rate⌋."""
        n = int(math.floor(self.duration * rate_hz + 1e-9)) + 1
        t = np.arange(n) / rate_hz
        return (t, *self.evaluate(t))


# --------------------------------------------------------------------------------------------------
# Building a reference from specifications
# --------------------------------------------------------------------------------------------------
def _horizontal_distance(p: np.ndarray, litter: np.ndarray) -> np.ndarray:
    return np.hypot(p[..., 0] - litter[0], p[..., 1] - litter[1])


def _check_approach(distance: float, tolerance: float, key: str, source) -> None:
    if distance > tolerance:
        raise InputError(
            f"until: litter — the hook passes {distance:.2f} m from the litter at its closest, more than "
            f"hook_reference.litter_tolerance ({tolerance:g} m): the path never reaches the litter",
            key, source)


def _line(spec: LineSpec, p0: np.ndarray, litter: np.ndarray, tol: float, source) -> Line:
    v = np.asarray(spec.velocity, dtype=float)
    if not spec.until_litter:
        return Line(p0, v, float(spec.duration), spec.key)
    vh2 = v[0] ** 2 + v[1] ** 2
    if vh2 < MIN_HORIZONTAL_SPEED ** 2:
        raise InputError("until: litter — the line has no horizontal velocity, it never approaches the litter",
                         spec.key, source)
    rel = p0[:2] - litter[:2]
    t_star = -float(rel @ v[:2]) / vh2
    if t_star <= 1e-9 and np.hypot(*rel) <= tol:
        raise InputError("until: litter — the segment starts at its closest point to the litter (it would end "
                         "at once); give a duration instead", spec.key, source)
    if t_star <= 1e-9:
        raise InputError(
            f"until: litter — the line moves away from the litter (it is {np.hypot(*rel):.2f} m away, "
            "behind the start); the path never approaches it", spec.key, source)
    _check_approach(float(_horizontal_distance(p0 + t_star * v, litter)), tol, spec.key, source)
    return Line(p0, v, t_star, spec.key)


def _arc(spec: ArcSpec, p0: np.ndarray, litter: np.ndarray, tol: float, source) -> Arc:
    c = np.asarray(spec.center, dtype=float)[:2]
    radius = float(np.hypot(*(p0[:2] - c)))
    if radius < 1e-6:
        raise InputError("the arc starts at its centre (radius 0): put the centre away from the hook's start",
                         spec.key + ".center", source)
    theta0 = math.atan2(p0[1] - c[1], p0[0] - c[0])
    omega = spec.direction * spec.speed / radius
    if spec.until_litter:
        r_l = float(np.hypot(*(litter[:2] - c)))
        if r_l < 1e-6:
            raise InputError("until: litter — the litter is at the arc's centre: every point of the arc is "
                             "equally far from it", spec.key, source)
        _check_approach(abs(r_l - radius), tol, spec.key, source)
        theta_l = math.atan2(litter[1] - c[1], litter[0] - c[0])
        sweep = (spec.direction * (theta_l - theta0)) % (2.0 * math.pi)
        if sweep < 1e-9 or sweep > 2.0 * math.pi - 1e-9:
            raise InputError("until: litter — the arc starts at its closest point to the litter "
                             "(it would end at once)", spec.key, source)
        duration = sweep / abs(omega)
    else:
        duration = float(spec.angle) / abs(omega)
    return Arc(c, radius, float(p0[2]), theta0, omega, duration, spec.key)


def _waypoints(spec: WaypointsSpec, p0: np.ndarray, v_in: np.ndarray | None, litter: np.ndarray,
               tol: float, source) -> SplinePath:
    pts = np.vstack([p0, np.asarray(spec.points, dtype=float)])
    chords = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    if np.any(chords < 1e-6):
        i = int(np.argmin(chords))
        where = "the start" if i == 0 else f"points[{i - 1}]"
        raise InputError(f"points[{i}] repeats {where}: consecutive waypoints must differ", spec.key + ".points", source)
    knots = np.concatenate([[0.0], np.cumsum(chords / spec.speed)])
    first = (pts[1] - pts[0]) / chords[0]
    last = (pts[-1] - pts[-2]) / chords[-1]
    v0 = spec.speed * first if v_in is None else np.asarray(v_in, dtype=float)
    v1 = spec.speed * last
    zero = np.zeros(3)
    spline = make_interp_spline(knots, pts, k=7, bc_type=([(1, v0), (2, zero), (3, zero)],
                                                          [(1, v1), (2, zero), (3, zero)]))
    path = SplinePath(spline, float(knots[-1]), knots, spec.key)
    if not spec.until_litter:
        return path
    # the closest sample, then a bounded 1-D refinement between its neighbours
    tau = np.linspace(0.0, path.duration, max(2001, int(path.duration * 200) + 1))
    dist = _horizontal_distance(spline(tau), litter)
    i = int(np.argmin(dist))
    if i == 0:
        raise InputError("until: litter — the waypoint path moves away from the litter from its start; "
                         "it never approaches it", spec.key, source)
    lo, hi = tau[i - 1], tau[min(i + 1, tau.size - 1)]
    res = minimize_scalar(lambda s: float(_horizontal_distance(spline(s), litter)), bounds=(lo, hi),
                          method="bounded", options={"xatol": 1e-10})
    t_star = float(res.x) if res.fun <= dist[i] else float(tau[i])
    _check_approach(float(_horizontal_distance(spline(t_star), litter)), tol, spec.key, source)
    return SplinePath(spline, t_star, knots, spec.key)


def build_reference(start: np.ndarray, specs: list[SegmentSpec] | tuple[SegmentSpec, ...], litter: np.ndarray,
                    litter_tolerance: float = 0.5, source: str | Path | None = None,
                    key: str = "hook_reference.segments") -> HookReference:
    """Chain the segments from `start` (world, m). Errors are `InputError`s naming the segment's key."""
    if not specs:
        raise InputError("needs at least one segment", key, source)
    litter = np.asarray(litter, dtype=float)
    p = np.asarray(start, dtype=float)
    v_end: np.ndarray | None = None
    segments: list[Segment] = []
    for spec in specs:
        if isinstance(spec, LineSpec):
            seg: Segment = _line(spec, p, litter, litter_tolerance, source)
        elif isinstance(spec, ArcSpec):
            seg = _arc(spec, p, litter, litter_tolerance, source)
        elif isinstance(spec, WaypointsSpec):
            seg = _waypoints(spec, p, v_end, litter, litter_tolerance, source)
        else:  # pragma: no cover - the scenario parser only makes the three kinds
            raise TypeError(f"unknown segment spec {spec!r}")
        segments.append(seg)
        pe, ve, _ = seg.evaluate(np.array([seg.duration]))
        p, v_end = pe[0], ve[0]
    durations = np.array([s.duration for s in segments])
    if durations.sum() <= 0.0:
        raise InputError("the reference has zero duration", key, source)
    starts = np.concatenate([[0.0], np.cumsum(durations)[:-1]])
    return HookReference(tuple(segments), starts)


# --------------------------------------------------------------------------------------------------
# Yaw of the direction of travel
# --------------------------------------------------------------------------------------------------
def travel_yaw(velocity: np.ndarray, acceleration: np.ndarray,
               min_speed: float = MIN_HORIZONTAL_SPEED) -> tuple[np.ndarray, np.ndarray]:
    """ψ_ref [rad] (wrapped to [-π, π)) and ψ̇ [rad/s] of the hook's horizontal direction of travel.

    Where the horizontal speed is below `min_speed` the last valid yaw is held (ψ̇ = 0); before the
    first valid sample the first valid yaw is used; with no horizontal motion at all ψ = 0 (north).
    """
    v = np.asarray(velocity, dtype=float)
    acc = np.asarray(acceleration, dtype=float)
    vx, vy = v[:, 0], v[:, 1]
    speed2 = vx * vx + vy * vy
    valid = speed2 >= min_speed ** 2
    psi = np.arctan2(vy, vx)
    psi_dot = np.where(valid, (vx * acc[:, 1] - vy * acc[:, 0]) / np.where(valid, speed2, 1.0), 0.0)
    if not np.any(valid):
        return np.zeros(len(v)), np.zeros(len(v))
    # forward-fill the last valid index, back-fill the leading gap with the first valid one
    idx = np.where(valid, np.arange(len(v)), -1)
    idx = np.maximum.accumulate(idx)
    idx[idx < 0] = int(np.argmax(valid))
    return wrap_angle(psi[idx]), psi_dot
