"""Setpoint generation pieces of the runner core: the transit profile and the correction filter.

World frame W (x north, y west, z up), metres, seconds, radians. Pure: time is an argument.

**Transit** (prepare -> ready): a straight line from the position p0 where the runner took over to
the plan's start position p1, with a trapezoidal speed profile (acceleration `accel` m/s², cruise
speed `speed` m/s; triangular when the distance D < speed²/accel):

    t_a = min(speed/accel, sqrt(D/accel)),  v_peak = accel·t_a,  t_c = (D - accel·t_a²)/v_peak,
    s(τ) = ½ a τ²                       for τ <= t_a
         = ½ a t_a² + v_peak (τ - t_a)   for τ <= t_a + t_c
         = D - ½ a (T - τ)²             up to T = 2 t_a + t_c,

position p0 + s(τ)·u with u = (p1 - p0)/D and feed-forward velocity ṡ(τ)·u, so ‖v‖ <= speed always.
Yaw turns the short way from ψ0 to ψ1 at `yaw_rate` rad/s; the transit lasts as long as the longer of
the two.

**Corrections** Δp from the shape visual servoing are applied as

    target  = clamp(Δp, max)                    fresh correction (age <= stale_after)
            = 0                                 stale correction: decays back to the plan
            = applied                           frozen (peer silent): hold what is applied
    applied += clamp(target - applied, rate_max · dt)

so the applied correction never exceeds `max` in size nor `rate_max` in speed (m/s), and a stale
correction decays to zero at the rate limit (a smooth return to the plan rather than holding an
offset that nobody updates any more). The velocity feed-forward is the plan's; the correction's own
rate is not added (at 30 Hz camera / 50 Hz setpoints it would alternate between 0 and rate_max).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from planner.frames import wrap_angle


@dataclass(frozen=True)
class Setpoint:
    """What the vehicle is told to do, world frame: position (3,) m, velocity ff (3,) m/s, yaw rad."""

    position: np.ndarray
    velocity: np.ndarray
    yaw: float

    def to_record(self) -> dict:
        return {"position": [float(v) for v in self.position], "velocity": [float(v) for v in self.velocity],
                "yaw": float(self.yaw)}


def clamp_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """v scaled down to Euclidean norm `limit` when longer (direction kept)."""
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v


class TransitProfile:
    """Speed-limited straight-line transit from (p0, ψ0) to (p1, ψ1); `sample(τ)` with τ s since start."""

    def __init__(self, p0, p1, yaw0: float, yaw1: float, speed: float, accel: float, yaw_rate: float):
        if speed <= 0 or accel <= 0 or yaw_rate <= 0:
            raise ValueError("transit speed, accel and yaw_rate must be positive")
        self.p0, self.p1 = np.asarray(p0, float).copy(), np.asarray(p1, float).copy()
        self.yaw0, self.dyaw = float(yaw0), float(wrap_angle(yaw1 - yaw0))
        self.speed, self.accel, self.yaw_rate = speed, accel, yaw_rate
        d = self.p1 - self.p0
        self.distance = float(np.linalg.norm(d))
        self.u = d / self.distance if self.distance > 0 else np.zeros(3)
        self.t_acc = min(speed / accel, math.sqrt(self.distance / accel))
        self.v_peak = accel * self.t_acc
        self.t_cruise = (self.distance - accel * self.t_acc ** 2) / self.v_peak if self.v_peak > 0 else 0.0
        self.t_move = 2 * self.t_acc + self.t_cruise
        self.t_yaw = abs(self.dyaw) / yaw_rate
        self.duration = max(self.t_move, self.t_yaw)

    def _s(self, tau: float) -> tuple[float, float]:
        a, ta, tc, T = self.accel, self.t_acc, self.t_cruise, self.t_move
        if tau <= 0:
            return 0.0, 0.0
        if tau >= T:
            return self.distance, 0.0
        if tau <= ta:
            return 0.5 * a * tau * tau, a * tau
        if tau <= ta + tc:
            return 0.5 * a * ta * ta + self.v_peak * (tau - ta), self.v_peak
        r = T - tau
        return self.distance - 0.5 * a * r * r, a * r

    def sample(self, tau: float) -> Setpoint:
        s, v = self._s(tau)
        frac = min(max(tau, 0.0) / self.t_yaw, 1.0) if self.t_yaw > 0 else 1.0
        yaw = float(wrap_angle(self.yaw0 + frac * self.dyaw))
        return Setpoint(self.p0 + s * self.u, v * self.u, yaw)

    def done(self, tau: float) -> bool:
        return tau >= self.duration


def transit_min_distance(a: TransitProfile, b: TransitProfile, dt: float = 0.05) -> float:
    """Closest approach (m) of two transits started at the same moment, sampled every dt s."""
    T = max(a.duration, b.duration)
    ts = np.append(np.arange(0.0, T, dt), T)
    return float(min(np.linalg.norm(a.sample(t).position - b.sample(t).position) for t in ts))


@dataclass
class CorrectionFilter:
    """Clamps the servo correction in size and rate; stale corrections decay, frozen ones hold."""

    max_norm: float          # m
    rate_max: float          # m/s
    stale_after: float       # s

    def __post_init__(self):
        self.applied = np.zeros(3)
        self.status = "none"

    def reset(self) -> None:
        self.applied = np.zeros(3)
        self.status = "none"

    def update(self, dt: float, delta: Optional[np.ndarray], age: Optional[float], freeze: bool = False) -> np.ndarray:
        """Advance by dt s with the latest correction (None = never received) and its age (s)."""
        if freeze:
            target, self.status = self.applied, "frozen"
        elif delta is None or age is None or age > self.stale_after:
            target, self.status = np.zeros(3), ("none" if delta is None else "stale")
        else:
            target, self.status = clamp_norm(delta, self.max_norm), "live"
        step = clamp_norm(target - self.applied, self.rate_max * max(dt, 0.0))
        self.applied = clamp_norm(self.applied + step, self.max_norm)
        return self.applied.copy()


class SetpointGuard:
    """The last line of defence before a setpoint leaves the core (world frame, metres, seconds).

    A setpoint is refused (the core aborts with the reason) when

    - it is the first one after taking control and lies further than `takeover_distance` from the
      vehicle's position: ‖p_sp - p_vehicle‖ > takeover_distance;
    - or it lies further from the previous setpoint than the vehicle may fly in the time between
      them: ‖p_k - p_{k-1}‖ > max_speed · (t_k - t_{k-1}) + tolerance.

    `max_speed` is the vehicle's `limits.max_speed` plus the correction's `rate_max` (the plan's
    samples keep to the first, the correction adds at most the second); `tolerance` covers rounding
    and a tick that comes early. `reset()` when control ends: the next setpoint is a take-over again.
    """

    def __init__(self, max_speed: float, tolerance: float, takeover_distance: float):
        self.max_speed, self.tolerance, self.takeover_distance = max_speed, tolerance, takeover_distance
        self._last: Optional[tuple[float, np.ndarray]] = None

    def reset(self) -> None:
        self._last = None

    def check(self, now: float, position: np.ndarray, vehicle_position: np.ndarray) -> Optional[str]:
        """Why the setpoint `position` at time `now` must not be sent (None: send it; remembered)."""
        p = np.asarray(position, float)
        if not np.all(np.isfinite(p)):
            return f"setpoint {p.tolist()} is not finite"
        if self._last is None:
            dist = float(np.linalg.norm(p - np.asarray(vehicle_position, float)))
            if dist > self.takeover_distance:
                return (f"first setpoint {dist:.2f} m from the vehicle when taking control "
                        f"(limits.takeover_distance {self.takeover_distance:g} m)")
        else:
            t_last, p_last = self._last
            elapsed = max(now - t_last, 0.0)
            step = float(np.linalg.norm(p - p_last))
            allowed = self.max_speed * elapsed + self.tolerance
            if step > allowed:
                return (f"setpoint moved {step:.3f} m in {elapsed * 1e3:.0f} ms, more than "
                        f"{self.max_speed:g} m/s (limits.max_speed + limits.correction.rate_max) x the period "
                        f"+ {self.tolerance:g} m = {allowed:.3f} m")
        self._last = (now, p)
        return None
