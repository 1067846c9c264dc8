"""Setpoint generation pieces of the runner core: the transit profile and the correction filter.

World frame W (x north, y west, z up), metres, seconds, radians. Pure: time is an argument.

**Transit** (prepare -> ready): a straight line from the position p0 where the runner took over to
the plan's start position p1, along a **jerk-limited** speed profile: the speed rises from 0 to v_p
and falls back along the quintic smoothstep h(u) = 10u³ - 15u⁴ + 6u⁵ (u = τ/t_a), with a cruise at
v_p between (issue 13: a trapezoid's acceleration steps, flown without acceleration feed-forward,
overshot the start pose by ~0.15 m on a PX4-like controller):

    t_a = 1.875 v_p / accel       (peak of h' is 15/8: the acceleration never exceeds `accel`)
    v_p = min(speed, sqrt(D accel / 1.875))   (no cruise when the move is short)
    s(τ) = v_p t_a H(τ/t_a)                  for τ <= t_a,   H(u) = 2.5u⁴ - 3u⁵ + u⁶ (∫h, H(1) = 1/2)
         = v_p t_a / 2 + v_p (τ - t_a)       cruise, up to T - t_a
         = D - v_p t_a H((T - τ)/t_a)        up to T = 2 t_a + t_c,  t_c = D / v_p - t_a,

position p0 + s(τ)·u with u = (p1 - p0)/D, velocity ṡ(τ)·u and **acceleration s̈(τ)·u as
feed-forward** (MAVSDK 4's `set_position_velocity_acceleration_ned` sends all three; PX4's position
controller adds them). Acceleration and jerk are continuous and zero at both ends, ‖v‖ <= speed,
‖a‖ <= accel; the vehicle arrives at rest with nothing to overshoot. Yaw turns the short way from ψ0
to ψ1 along the same smoothstep (rate <= `yaw_rate`); the transit lasts as long as the longer of the two.

**Separation during the transits** (`transit_min_distance`): the two robots' transits are checked
before the take-over for every relative start delay up to `skew` s either way (each robot's transit
starts when its own PX4 reports OFFBOARD, not at the same instant), e.g. robots handed over side by
side 1.8 m apart converging onto start poses 0.9 m apart.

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
    """What the vehicle is told to do, world frame: position (3,) m, velocity ff (3,) m/s, yaw rad,
    and optionally acceleration ff (3,) m/s² (None: zero)."""

    position: np.ndarray
    velocity: np.ndarray
    yaw: float
    acceleration: Optional[np.ndarray] = None

    def to_record(self) -> dict:
        rec = {"position": [float(v) for v in self.position], "velocity": [float(v) for v in self.velocity],
               "yaw": float(self.yaw)}
        if self.acceleration is not None:
            rec["acceleration"] = [float(v) for v in self.acceleration]
        return rec


def clamp_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """v scaled down to Euclidean norm `limit` when longer (direction kept)."""
    v = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v


_H_PEAK = 1.875  # max of h'(u) = 30u²(1 - u)², at u = 1/2


def _smooth(u: float) -> tuple[float, float, float]:
    """(H(u), h(u), h'(u)) of the quintic smoothstep h = 10u³ - 15u⁴ + 6u⁵ on u in [0, 1]."""
    u = min(max(u, 0.0), 1.0)
    u2, u3 = u * u, u * u * u
    return 2.5 * u2 * u2 - 3.0 * u2 * u3 + u3 * u3, u3 * (10.0 - 15.0 * u + 6.0 * u2), 30.0 * u2 * (1.0 - u) ** 2


class TransitProfile:
    """Jerk-limited straight-line transit from (p0, ψ0) to (p1, ψ1); `sample(τ)` with τ s since start."""

    def __init__(self, p0, p1, yaw0: float, yaw1: float, speed: float, accel: float, yaw_rate: float):
        if speed <= 0 or accel <= 0 or yaw_rate <= 0:
            raise ValueError("transit speed, accel and yaw_rate must be positive")
        self.p0, self.p1 = np.asarray(p0, float).copy(), np.asarray(p1, float).copy()
        self.yaw0, self.dyaw = float(yaw0), float(wrap_angle(yaw1 - yaw0))
        self.speed, self.accel, self.yaw_rate = speed, accel, yaw_rate
        d = self.p1 - self.p0
        self.distance = float(np.linalg.norm(d))
        self.u = d / self.distance if self.distance > 0 else np.zeros(3)
        self.v_peak = min(speed, math.sqrt(self.distance * accel / _H_PEAK))
        self.t_acc = _H_PEAK * self.v_peak / accel
        self.t_cruise = max(self.distance / self.v_peak - self.t_acc, 0.0) if self.v_peak > 0 else 0.0
        self.t_move = 2 * self.t_acc + self.t_cruise
        self.t_yaw = _H_PEAK * abs(self.dyaw) / yaw_rate       # smoothstep: peak rate 1.875 Δψ / t_yaw
        self.duration = max(self.t_move, self.t_yaw)

    def _s(self, tau: float) -> tuple[float, float, float]:
        """(distance m, speed m/s, acceleration m/s²) along the line at τ."""
        ta, T, vp = self.t_acc, self.t_move, self.v_peak
        if tau <= 0 or T <= 0:
            return 0.0, 0.0, 0.0
        if tau >= T:
            return self.distance, 0.0, 0.0
        if tau <= ta:
            H, h, dh = _smooth(tau / ta)
            return vp * ta * H, vp * h, vp * dh / ta
        if tau <= T - ta:
            return 0.5 * vp * ta + vp * (tau - ta), vp, 0.0
        H, h, dh = _smooth((T - tau) / ta)
        return self.distance - vp * ta * H, vp * h, -vp * dh / ta

    def sample(self, tau: float) -> Setpoint:
        s, v, a = self._s(tau)
        frac = _smooth(tau / self.t_yaw)[1] if self.t_yaw > 0 else 1.0
        yaw = float(wrap_angle(self.yaw0 + frac * self.dyaw))
        return Setpoint(self.p0 + s * self.u, v * self.u, yaw, a * self.u)

    def done(self, tau: float) -> bool:
        return tau >= self.duration


def transit_min_distance(a: TransitProfile, b: TransitProfile, dt: float = 0.05, skew: float = 0.0) -> float:
    """Closest approach (m) of two transits, b starting δ s after a for every δ in [-skew, skew]
    (steps of dt), each holding its start before it begins and its end after it ends."""
    T = max(a.duration, b.duration) + skew
    ts = np.append(np.arange(-skew, T, dt), T)
    pa = np.array([a.sample(t).position for t in ts])
    pb = np.array([b.sample(t).position for t in ts])
    shifts = range(-int(round(skew / dt)), int(round(skew / dt)) + 1)
    best = math.inf
    n = len(ts)
    for k in shifts:          # b's clock is a's shifted by k·dt
        if k >= 0:
            d = np.linalg.norm(pa[k:] - pb[:n - k], axis=1)
        else:
            d = np.linalg.norm(pa[:n + k] - pb[-k:], axis=1)
        best = min(best, float(d.min()))
    return best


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
