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

Smoothing (`hook_reference.max_accel` = A [m/s²]; None chains the segments as given, with velocity
steps at t = 0, between segments and at the end):
    start / stop   `Warp`: the first (last) segment re-timed along its own path, σ̇ = smoothstep 0 → 1
                   (1 → 0) over T ≥ 1.5 |v| / A (exact for a line: |a| peaks at 1.5 |v| / T); the hook
                   leaves `start` at rest and ends at rest at the segment's own end point. Each adds
                   T/2 to the plan. A first waypoint path starts at rest and a last one ends at rest
                   (its spline's clamped end velocities), so they need no warp.
    joins          `Blend`: v(τ) the cubic Hermite interpolant from (v0, a0) at the end of a segment
                   to (v1, a1) at the start of the next, T from 1.5 |v1 - v0| / A (and 1.5 |a1 - a0| /
                   BLEND_JERK) grown until max |a| ≤ A; half of T is taken from each neighbour of given
                   duration, so a join of two lines is the classic corner blend and the raw timing of
                   everything after it is kept. Waypoint paths start with the incoming velocity and
                   acceleration instead.
    result         C² (position, velocity, acceleration continuous), |a| ≤ A everywhere (every raw
                   segment is checked too: an arc needs speed²/R ≤ A), v = 0 at both ends, velocities
                   and accelerations in closed form.
    until: litter  the segment keeps its whole length: it still ends at its closest approach, the
                   start warp keeps its path and the blend after it starts there; a blend that would
                   pass closer than that end is an `InputError`, so the closest approach of the
                   smoothed path is the segment's end. `litter_tolerance` is checked on it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # scipy is imported by the waypoint segment alone (0.4 s of `mission plan` otherwise)
    from scipy.interpolate import BSpline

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


@dataclass(frozen=True)
class Blend:
    """A transition of duration T [s] from (v0, a0) to (v1, a1): the velocity is the cubic Hermite
    interpolant in x = τ/T (so position is C² at both ends), the position its exact integral from `start`.

        v(x) = h00 v0 + h10 T a0 + h01 v1 + h11 T a1
        p(x) = start + T (H00 v0 + H10 T a0 + H01 v1 + H11 T a1),   H = ∫₀ˣ h
        a(x) = (h00' v0 + h01' v1) / T + h10' a0 + h11' a1

    With a0 = a1 = 0 this is the smoothstep velocity blend: |a| peaks at 1.5 |v1 - v0| / T (x = 1/2).
    """

    start: np.ndarray
    v0: np.ndarray
    a0: np.ndarray
    v1: np.ndarray
    a1: np.ndarray
    duration: float
    key: str = "blend"

    def evaluate(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        T = self.duration
        x = (np.clip(np.asarray(tau, dtype=float), 0.0, T) / T)[:, None]
        x2, x3, x4 = x * x, x ** 3, x ** 4
        v = (2 * x3 - 3 * x2 + 1) * self.v0 + (x3 - 2 * x2 + x) * T * self.a0 \
            + (3 * x2 - 2 * x3) * self.v1 + (x3 - x2) * T * self.a1
        p = self.start + T * ((x4 / 2 - x3 + x) * self.v0 + (x4 / 4 - 2 * x3 / 3 + x2 / 2) * T * self.a0
                              + (x3 - x4 / 2) * self.v1 + (x4 / 4 - x3 / 3) * T * self.a1)
        a = (6 * x2 - 6 * x) * (self.v0 - self.v1) / T + (3 * x2 - 4 * x + 1) * self.a0 + (3 * x2 - 2 * x) * self.a1
        return p, v, a

    def heading(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u, u̇) with u a positive multiple of the horizontal velocity that stays defined where the blend
        brings the horizontal motion to rest (or starts it from rest):
            to rest   (v1, a1 without horizontal part): v = (1-x)² [(1+2x) v0 + x T a0]  → u = [...]
            from rest (v0, a0 without horizontal part): v = x² [(3-2x) v1 + (x-1) T a1]  → u = [...]
        otherwise u = v, u̇ = a."""
        _, v, a = self.evaluate(tau)
        T = self.duration
        x = (np.clip(np.asarray(tau, dtype=float), 0.0, T) / T)[:, None]
        flat = lambda w: float(np.hypot(w[0], w[1])) <= 1e-12  # noqa: E731
        if flat(self.v1) and flat(self.a1) and not (flat(self.v0) and flat(self.a0)):
            u = (1 + 2 * x) * self.v0 + x * T * self.a0
            return u, np.broadcast_to((2 * self.v0 + T * self.a0) / T, u.shape).copy()
        if flat(self.v0) and flat(self.a0) and not (flat(self.v1) and flat(self.a1)):
            u = (3 - 2 * x) * self.v1 + (x - 1) * T * self.a1
            return u, np.broadcast_to((T * self.a1 - 2 * self.v1) / T, u.shape).copy()
        return v, a


@dataclass(frozen=True)
class Warp:
    """A piece of `path` (a line, arc or spline) re-timed to start or stop at rest: same points, new speed.

    Over t ∈ [0, T] the path's own time is σ(t) = σ0 + r0 t + (r1 - r0) T (x³ - x⁴/2), x = t/T, so
    σ̇ = r0 + (r1 - r0)(3x² - 2x³) ramps from r0 to r1 (0 → 1 from rest, 1 → 0 to rest) with σ̈ = 0 at
    both ends, and covers (r0 + r1) T / 2 of the path's time:
        p = p_path(σ),  v = v_path(σ) σ̇,  a = a_path(σ) σ̇² + v_path(σ) σ̈.
    """

    path: "Line | Arc | SplinePath"
    sigma0: float  # [s] of the path's own time where the warp starts
    r0: float
    r1: float
    duration: float
    key: str = "warp"

    def _time(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(σ, σ̇, σ̈) at the warp's times τ [s] (clipped to [0, T]); σ̇, σ̈ as columns (N, 1)."""
        T = self.duration
        t = np.clip(np.asarray(tau, dtype=float), 0.0, T)
        x = t / T
        dr = self.r1 - self.r0
        sigma = self.sigma0 + self.r0 * t + dr * T * (x ** 3 - x ** 4 / 2)
        rate = (self.r0 + dr * (3 * x * x - 2 * x ** 3))[:, None]
        rate_dot = (dr * 6 * x * (1 - x) / T)[:, None]
        return sigma, rate, rate_dot

    def evaluate(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        sigma, rate, rate_dot = self._time(tau)
        p, v, a = self.path.evaluate(sigma)
        return p, v * rate, a * rate * rate + v * rate_dot

    def heading(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u, u̇): the path's own velocity, parallel to v = u σ̇ and defined at rest too."""
        sigma, rate, _ = self._time(tau)
        _, v, a = self.path.evaluate(sigma)
        return v, a * rate


Segment = Line | Arc | SplinePath | Blend | Warp


@dataclass(frozen=True)
class HookReference:
    """A chain of segments; `evaluate(t)` at any times t [s] from the start (clamped to [0, duration])."""

    segments: tuple[Segment, ...]
    start_times: np.ndarray  # (n_segments,) [s]
    ends_at_rest: bool = False  # smoothed (max_accel): `sample` then ends on a sample at rest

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

    def heading(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u, u̇) (n,3): a positive multiple of the horizontal velocity and its rate, defined also where a
        start or stop ramp (Warp, Blend) is at rest; the velocity and acceleration elsewhere."""
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        idx = self.segment_index(t)
        u, du = np.zeros((t.size, 3)), np.zeros((t.size, 3))
        for i, seg in enumerate(self.segments):
            sel = idx == i
            if np.any(sel):
                tau = t[sel] - self.start_times[i]
                if isinstance(seg, (Warp, Blend)):
                    u[sel], du[sel] = seg.heading(tau)
                else:
                    _, u[sel], du[sel] = seg.evaluate(tau)
        return u, du

    def travel_yaw(self, t: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`travel_yaw` of samples at times t, holding the *exact* final direction of the previous segment.

        Samples of a segment without horizontal motion (a vertical ascent) before any of its own
        valid samples take the yaw at the exact end of the last earlier segment that moved
        horizontally, not that of its last sample (which lags by up to one sample period).
        """
        if any(isinstance(s, (Warp, Blend)) for s in self.segments):
            # ramps to and from rest: the direction of travel as the speed tends to 0 (no hold inside)
            velocity, acceleration = self.heading(t)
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
            direction = _end_direction(s)
            if direction is not None:
                held = math.atan2(direction[1], direction[0])
        return psi, psi_dot

    def sample(self, rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t, p, v, a) at the uniform times k / rate_hz, k = 0 … ⌊duration·rate⌋ (⌈duration·rate⌉ when the
        reference ends at rest: the last sample is then the final pose at rest, held past the end)."""
        if self.ends_at_rest:
            n = int(math.ceil(self.duration * rate_hz - 1e-9)) + 1
        else:
            n = int(math.floor(self.duration * rate_hz + 1e-9)) + 1
        t = np.arange(n) / rate_hz
        return (t, *self.evaluate(t))


def _end_direction(seg: Segment) -> np.ndarray | None:
    """Horizontal direction of travel (x, y) at the end of a segment, None if it ends without one.

    A ramp that brings the horizontal motion to rest still has a direction as τ → T (its `heading`):
    the yaw held afterwards is that limit, not the previous segment's direction."""
    end = np.array([seg.duration])
    ve = seg.heading(end)[0] if isinstance(seg, (Warp, Blend)) else seg.evaluate(end)[1]
    if ve[0, 0] ** 2 + ve[0, 1] ** 2 >= MIN_HORIZONTAL_SPEED ** 2:
        return ve[0, :2]
    return None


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
               tol: float, source, a_in: np.ndarray | None = None, v_out: np.ndarray | None = None) -> SplinePath:
    from scipy.interpolate import make_interp_spline
    from scipy.optimize import minimize_scalar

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
    v1 = spec.speed * last if v_out is None else np.asarray(v_out, dtype=float)
    zero = np.zeros(3)
    acc0 = zero if a_in is None else np.asarray(a_in, dtype=float)
    spline = make_interp_spline(knots, pts, k=7, bc_type=([(1, v0), (2, acc0), (3, zero)],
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
                    key: str = "hook_reference.segments", max_accel: float | None = None) -> HookReference:
    """Chain the segments from `start` (world, m). Errors are `InputError`s naming the segment's key.

    `max_accel` [m/s²]: start from rest, end at rest and blend velocity changes between segments with
    |acceleration| ≤ max_accel (see "Smoothing" in the module docstring); None chains the segments as
    given (velocity steps at the start, the end and between segments).
    """
    if not specs:
        raise InputError("needs at least one segment", key, source)
    litter = np.asarray(litter, dtype=float)
    if max_accel is not None:
        return _build_smooth(np.asarray(start, dtype=float), specs, litter, litter_tolerance, source, key,
                             float(max_accel))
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
# Smoothing: from rest, to rest, blended velocity changes (max_accel)
# --------------------------------------------------------------------------------------------------
#: Jerk [m/s³] that sizes a blend changing only the acceleration (an arc joining a line tangentially).
BLEND_JERK = 1.0
_BLEND_X = np.linspace(0.0, 1.0, 401)  # where a ramp's |a| is checked (smooth in x: its peak to far below 0.1 %)
_ZERO = np.zeros(3)


def _state(seg: Segment, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p, v, a = seg.evaluate(np.array([tau]))
    return p[0], v[0], a[0]


def _blend_peak(v0, a0, v1, a1, T: float) -> float:
    _, _, a = Blend(_ZERO, v0, a0, v1, a1, T).evaluate(_BLEND_X * T)
    return float(np.max(np.linalg.norm(a, axis=1)))


def _blend_duration(v0, a0, v1, a1, max_accel: float, key: str, source) -> float:
    """Shortest T (to 5 %) whose blend keeps |a| ≤ max_accel; 0 when nothing changes.

    Starts from the smoothstep optimum 1.5 |Δv| / max_accel (and 1.5 |Δa| / BLEND_JERK) and grows
    while the end accelerations push the peak above the limit.
    """
    dv, da = float(np.linalg.norm(v1 - v0)), float(np.linalg.norm(a1 - a0))
    if dv <= 1e-12 and da <= 1e-12:
        return 0.0
    T = max(1.5 * dv / max_accel, 1.5 * da / BLEND_JERK, 1e-3)
    for _ in range(200):
        if _blend_peak(v0, a0, v1, a1, T) <= max_accel:
            return T
        T *= 1.05
    raise InputError(f"cannot join this segment to the previous one within hook_reference.max_accel = "
                     f"{max_accel:g} m/s² (their accelerations are too large)", key, source)


def _peak_accel(seg: Segment) -> float:
    """The largest |a| [m/s²] of a raw segment: 0 on a line, R ω² on an arc, sampled on a spline."""
    if isinstance(seg, Line):
        return 0.0
    if isinstance(seg, Arc):
        return seg.radius * seg.omega ** 2
    tau = np.concatenate([np.linspace(0.0, seg.duration, max(2001, int(seg.duration * 200) + 1)), seg.knots])
    return float(np.max(np.linalg.norm(seg.evaluate(tau)[2], axis=1)))


def _shortened(seg: Segment, by: float, spec: SegmentSpec, source, max_accel: float) -> Segment:
    """The segment `by` [s] shorter (same start): a blend took over that part of its duration."""
    if by <= 0.0:
        return seg
    duration = seg.duration - by
    if duration <= 1e-9:
        raise InputError(f"too short for hook_reference.max_accel = {max_accel:g} m/s²: the blends at its ends need "
                         f"more than its {seg.duration:.2f} s; make it longer or max_accel larger", spec.key, source)
    if isinstance(seg, Line):
        return Line(seg.start, seg.velocity, duration, seg.key)
    if isinstance(seg, SplinePath):
        return SplinePath(seg.spline, duration, seg.knots, seg.key)
    assert isinstance(seg, Arc)
    return Arc(seg.center, seg.radius, seg.z, seg.theta0, seg.omega, duration, seg.key)


def _trimmable(spec: SegmentSpec | None) -> bool:
    """Lines and arcs of a given duration/angle share their time with the blends at their ends."""
    return isinstance(spec, (LineSpec, ArcSpec)) and not spec.until_litter


def _advanced(seg: Segment, by: float, spec: SegmentSpec, source, max_accel: float) -> Segment:
    """The rest of the segment after its first `by` [s] (a warp from rest covered them)."""
    duration = seg.duration - by
    if duration <= 1e-9:
        raise InputError(f"too short to start from rest within hook_reference.max_accel = {max_accel:g} m/s² "
                         f"(it lasts {seg.duration:.2f} s, the start needs {2 * by:.2f} s of it at full speed); "
                         "make it longer or max_accel larger", spec.key, source)
    if isinstance(seg, Line):
        return Line(seg.start + by * seg.velocity, seg.velocity, duration, seg.key)
    if isinstance(seg, Arc):
        return Arc(seg.center, seg.radius, seg.z, seg.theta0 + seg.omega * by, seg.omega, duration, seg.key)
    raise TypeError("only lines and arcs start with a warp (waypoint paths start at rest)")  # pragma: no cover


def _warp_duration(path: Segment, stop: bool, max_accel: float, key: str, source) -> float:
    """Shortest T (to 5 %) of the warp from rest into `path` (or, `stop`, from its end to rest) with
    |a| ≤ max_accel, grown from 1.5 |v| / max_accel (exact on a line)."""
    speed = float(np.linalg.norm(_state(path, path.duration if stop else 0.0)[1]))
    T = max(1.5 * speed / max_accel, 1e-3)
    for _ in range(200):
        warp = Warp(path, path.duration - 0.5 * T, 1.0, 0.0, T) if stop else Warp(path, 0.0, 0.0, 1.0, T)
        if float(np.max(np.linalg.norm(warp.evaluate(_BLEND_X * T)[2], axis=1))) <= max_accel:
            return T
        T *= 1.05
    raise InputError(f"cannot start or stop this segment within hook_reference.max_accel = {max_accel:g} m/s²",
                     key, source)  # pragma: no cover - the raw segment's own |a| is checked before


def _build_smooth(start: np.ndarray, specs, litter: np.ndarray, tol: float, source, key: str,
                  max_accel: float) -> HookReference:
    """The chain of `build_reference`, starting and ending at rest, with blends between segments.

    Between segments: a `Blend` starts where the previous segment ends and the next segment starts
    where the blend ends. Half of a blend's duration is taken from each neighbour of given duration
    (line, arc), so between lines the path is the classic corner blend and everything after it keeps
    its raw timing; an `until: litter` segment keeps its whole length (it still ends at its closest
    approach, and the blend after it starts there). A blend into an arc ends on the arc with its
    velocity (a fixed point: the arc's radius is the distance of its start from the centre). Waypoint
    paths need no blend: their spline starts with the incoming velocity and acceleration.
    Start and end: the first and last segments are re-timed (`Warp`) to leave and reach rest along their
    own path (each adds half its ramp time to the plan); a last waypoint path simply ends at rest.
    """
    segments: list[Segment] = []
    spec_of: list[SegmentSpec] = []  # the spec each segment came from (blends: the one they lead into)
    n = len(specs)

    for i, spec in enumerate(specs):
        first = i == 0
        if first:
            p0, v0, a0 = start, _ZERO, _ZERO
        else:
            p0, v0, a0 = _state(segments[-1], segments[-1].duration)
        blend = None
        if isinstance(spec, WaypointsSpec):
            at_rest = i == n - 1 and not spec.until_litter
            seg = _waypoints(spec, p0, v0, litter, tol, source, a_in=a0, v_out=_ZERO if at_rest else None)
        else:
            make = _line if isinstance(spec, LineSpec) else _arc

            def build(q, spec=spec, make=make):
                s = make(spec, q, litter, tol, source)
                return (s, *_state(s, 0.0)[1:])

            if first:
                seg = build(start)[0]
            else:
                segments[-1], blend, seg = _join(build, spec, segments[-1], spec_of[-1], source, max_accel)
                if blend is not None and _trimmable(spec):
                    seg = _shortened(seg, 0.5 * blend.duration, spec, source, max_accel)
        peak = _peak_accel(seg)
        if peak > max_accel * (1 + 1e-9):
            raise InputError(f"needs {peak:.3f} m/s², more than hook_reference.max_accel = {max_accel:g} m/s² "
                             "(arc: speed²/radius; waypoints: slower or farther apart)", spec.key, source)
        if blend is not None:
            segments.append(blend)
            spec_of.append(spec)
        segments.append(seg)
        spec_of.append(spec)
    _check_litter_after_blends(segments, spec_of, litter, source)

    _rest_at_ends(segments, spec_of, source, max_accel)
    durations = np.array([s.duration for s in segments])
    if durations.sum() <= 0.0:
        raise InputError("the reference has zero duration", key, source)
    return HookReference(tuple(segments), np.concatenate([[0.0], np.cumsum(durations)[:-1]]), ends_at_rest=True)


def _join(build, spec: SegmentSpec, prev_full: Segment, prev_spec: SegmentSpec, source, max_accel: float):
    """(previous segment shortened, blend or None, next segment) for build(q) -> (segment, v1, a1) at q.

    A fixed point over the previous segment's shortening and the point where the blend ends."""
    trim, q = 0.0, None
    for _ in range(100):
        prev_now = _shortened(prev_full, trim, prev_spec, source, max_accel) if trim > 0 else prev_full
        p0, v0, a0 = _state(prev_now, prev_now.duration)
        q = p0 if q is None else q
        for _ in range(100):
            seg, v1, a1 = build(q)
            T = _blend_duration(v0, a0, v1, a1, max_accel, spec.key, source)
            blend = Blend(p0, v0, a0, v1, a1, T, spec.key) if T > 0 else None
            q_new = _state(blend, T)[0] if blend is not None else p0
            if np.linalg.norm(q_new - q) <= 1e-12:
                break
            q = q_new
        else:  # pragma: no cover - a contraction for any blend shorter than the arc's radius / speed
            raise InputError("the blend into this arc does not settle: start it farther from its centre",
                             spec.key, source)
        new_trim = 0.5 * T if _trimmable(prev_spec) else 0.0
        if abs(new_trim - trim) <= 1e-12:
            return prev_now, blend, seg
        trim = new_trim
    raise InputError("the blend into this segment does not settle", spec.key, source)  # pragma: no cover


def _rest_at_ends(segments: list[Segment], spec_of: list[SegmentSpec], source, max_accel: float) -> None:
    """Start from rest and stop at rest along the first and last segments' own paths (in place)."""
    head = segments[0]
    if float(np.linalg.norm(_state(head, 0.0)[1])) > 1e-12:
        T = _warp_duration(head, False, max_accel, spec_of[0].key, source)
        rest = _advanced(head, 0.5 * T, spec_of[0], source, max_accel)
        segments[0:1] = [Warp(head, 0.0, 0.0, 1.0, T, head.key), rest]
        spec_of[0:1] = [spec_of[0], spec_of[0]]
    tail = segments[-1]
    if float(np.linalg.norm(_state(tail, tail.duration)[1])) > 1e-12:
        T = _warp_duration(tail, True, max_accel, spec_of[-1].key, source)
        kept = _shortened(tail, 0.5 * T, spec_of[-1], source, max_accel)
        segments[-1:] = [kept, Warp(tail, tail.duration - 0.5 * T, 1.0, 0.0, T, tail.key)]
        spec_of[-1:] = [spec_of[-1], spec_of[-1]]


def _check_litter_after_blends(segments: list[Segment], spec_of: list[SegmentSpec], litter: np.ndarray,
                               source) -> None:
    """An `until: litter` segment must stay the closest approach of the blended path around it."""
    for j, seg in enumerate(segments):
        spec = spec_of[j]
        if isinstance(seg, Blend) or not getattr(spec, "until_litter", False):
            continue
        best = float(_horizontal_distance(_state(seg, seg.duration)[0], litter))
        for k in (j - 1, j + 1):
            if 0 <= k < len(segments) and isinstance(segments[k], Blend):
                b = segments[k]
                closest = float(np.min(_horizontal_distance(b.evaluate(_BLEND_X * b.duration)[0], litter)))
                if closest < best - 1e-9:
                    raise InputError(
                        f"until: litter — with hook_reference.max_accel the blend {'into' if k < j else 'after'} this "
                        f"segment passes closer to the litter ({closest:.3f} m) than the segment's end ({best:.3f} m); "
                        "end the segment by a duration or change the next segment's direction", spec.key, source)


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
