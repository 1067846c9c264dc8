"""A plan checked whole against physics and one robot's limits: `check_plan(...) -> [Refusal]` (pure).

Each robot's runner core runs these rules on every plan before it may hold it; a push succeeds
only when both robots accept (mission/runner_core.py: a plan that passes is *staged*, and it is
held only once the peer has passed it too). World frame W (x north, y west, z up), metres,
seconds. The plan is sampled at t_k = k / rate_hz; between samples it is linear.

=================  ===================================================================================
rule               a plan is refused when ...
=================  ===================================================================================
finite             a time, position or velocity is NaN or infinite
time               t_0 != 0, t not strictly increasing, or t_{k+1} - t_k != 1/rate_hz (±1 µs)
geofence           this robot's own trajectory leaves its `limits.geofence` (polygon and [z_min, z_max])
separation         ‖p1 - p2‖ < limits.min_separation + limits.plan.separation_margin anywhere,
                   between samples included (the closest approach of the two linear segments)
slack              ‖p1 - p2‖ > rope_length - limits.plan.slack_margin at a sample (a taut rope is a
                   failure, not a plan; checked when the plan states its rope)
speed              ‖p_{k+1} - p_k‖ / Δt or the feed-forward ‖v_k‖ above limits.max_speed (either robot)
acceleration       ‖p_{k+1} - 2 p_k + p_{k-1}‖ / Δt² above limits.max_accel (either robot)
velocity           ‖v_k - (p_{k+1} - p_{k-1}) / 2Δt‖ > velocity_tolerance + 10 %·‖v_k‖ (one-sided
                   differences at the ends): the feed-forward must be the positions' own velocity
hook               the hook reference is not the rope model's lowest point between the robots:
                   ‖hook - ((A1 + A2)/2 - a d²/4 e_z)‖ or |‖A1 - A2‖ - d| above hook_tolerance
                   (A_i = p_i - attach_offset e_z, the attachment points)
rope_model         the rope model's arc length g(a, d) differs from rope_length by more than 1 %, or the
                   servo reference (a, b) is not (a, a·d) (planner/rope.py, planner/frames.py)
rope               the robot config states a rope constant (perception.rope_length, ...) that differs
                   from the plan's (naming both values): the plan is the one source of the rope
=================  ===================================================================================

Jerk is not limited: the paper's per-step problem (max_separation_rate null) changes the
separation's rate in steps, which gives the shipped plans jerks of ~150 m/s³ between 20 ms samples
that PX4's jerk-limited position controller smooths; a limit would only reject those plans.

Each `Refusal` names the rule, the first sample time where it fails and the values with their limit.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping, Optional

import numpy as np

from planner.declare import setting
from planner.rope import arc_length

if TYPE_CHECKING:  # mission.safety holds these limits in SafetyLimits.plan
    from mission.safety import Geofence

#: |t_{k+1} - t_k - 1/rate_hz| allowed (s): the plan file's own check (planner/plan.py) uses the same.
RATE_TOLERANCE = 1e-6
#: relative share of ‖v‖ added to `velocity_tolerance`
VELOCITY_TOLERANCE_REL = 0.10
#: |g(a, d) - rope_length| / rope_length allowed
ARC_TOLERANCE_REL = 0.01
#: a robot config's rope constant agrees with the plan's within this (m or kg)
ROPE_CONSTANT_TOLERANCE = 1e-6


@dataclass(frozen=True)
class PlanRuleLimits:
    """The plan rules' own margins (the `limits.plan` section of a robot config) and the vehicle's
    kinematic limits (`limits.max_speed`, `limits.max_accel`). SI units."""

    max_speed: float = 2.0               # m/s, sample-to-sample speed and feed-forward, either robot
    max_accel: float = 4.0               # m/s², second differences, either robot
    # the `limits.plan` keys (max_speed, max_accel: mission/config.py reads them from `limits`)
    separation_margin: float = setting(0.15, "kept above limits.min_separation by the planned separation",
                                       unit="m", min=0.0, max=5.0)
    slack_margin: float = setting(0.10, "kept below the rope length by the planned separation", unit="m",
                                  min=0.0, max=5.0)
    velocity_tolerance: float = setting(0.10, "(+10 % of ‖v‖): feed-forward vs the positions' differences",
                                        unit="m/s", min=0.0, max=5.0)
    hook_tolerance: float = setting(0.03, "hook reference vs the robots and the rope model", unit="m", min=0.0,
                                    max=1.0)


@dataclass(frozen=True)
class Refusal:
    rule: str                            # "separation", "speed", ...
    t: Optional[float]                   # s, plan time of the first failing sample (None: the whole plan)
    detail: str                          # the values and the limit

    def __str__(self) -> str:
        at = f" at t = {self.t:.2f} s" if self.t is not None else ""
        return f"{self.rule}{at}: {self.detail}"


@dataclass(frozen=True)
class PlanArrays:
    """A plan as arrays: times t (N,) s, each robot's position/velocity (N, 3) world; optional rope."""

    t: np.ndarray
    position: Mapping[int, np.ndarray]   # robot -> (N, 3) m
    velocity: Mapping[int, np.ndarray]   # robot -> (N, 3) m/s
    rate_hz: Optional[float] = None
    hook: Optional[np.ndarray] = None    # (N, 3) m
    a: Optional[np.ndarray] = None       # (N,) 1/m
    d: Optional[np.ndarray] = None       # (N,) m
    rope_length: Optional[float] = None  # m
    attach_offset: Optional[float] = None  # m
    servo_a: Optional[np.ndarray] = None
    servo_b: Optional[np.ndarray] = None

    @classmethod
    def of(cls, plan: Any, sample_dt: float = 0.05) -> "PlanArrays":
        """From a `planner.plan.Plan` (its own samples), or from any object with `duration` and
        `robot1/robot2.sample(t)` (sampled every `sample_dt` s; no rope, rate or hook then)."""
        r1, r2 = plan.robot1, plan.robot2
        t = getattr(r1, "t", None)
        if t is not None and hasattr(r1, "position") and hasattr(r2, "position"):
            get = lambda name: None if getattr(plan, name, None) is None else np.asarray(getattr(plan, name), float)
            servo = getattr(plan, "servo_reference", None)
            return cls(np.asarray(t, float), {1: np.asarray(r1.position, float), 2: np.asarray(r2.position, float)},
                       {1: np.asarray(r1.velocity, float), 2: np.asarray(r2.velocity, float)},
                       rate_hz=getattr(plan, "rate_hz", None), hook=get("hook"), a=get("a"), d=get("d"),
                       rope_length=getattr(plan, "rope_length", None), attach_offset=getattr(plan, "attach_offset", None),
                       servo_a=None if servo is None else np.asarray(servo.a, float),
                       servo_b=None if servo is None else np.asarray(servo.b, float))
        duration = float(plan.duration)
        ts = np.append(np.arange(0.0, duration, sample_dt), duration) if duration > 0 else np.zeros(1)
        pos, vel = {}, {}
        for i, r in ((1, r1), (2, r2)):
            samples = [r.sample(float(x)) for x in ts]
            pos[i] = np.array([s[0] for s in samples], float)
            vel[i] = np.array([s[1] for s in samples], float)
        return cls(ts, pos, vel)


def _first(mask: np.ndarray) -> Optional[int]:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def _vec(v) -> str:
    return "(" + ", ".join(f"{x:.2f}" for x in v) + ")"


def closest_approach(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For relative positions r (N, 3) of two linearly interpolated paths: the smallest distance on
    each segment k -> k+1 (N-1,) and the fraction s ∈ [0, 1] where it lies: r(s) = r_k + s Δr_k,
    s* = clamp(-r_k·Δr_k / ‖Δr_k‖², 0, 1)."""
    r0, dr = r[:-1], np.diff(r, axis=0)
    dd = np.einsum("ij,ij->i", dr, dr)
    s = np.where(dd > 0, -np.einsum("ij,ij->i", r0, dr) / np.where(dd > 0, dd, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(r0 + s[:, None] * dr, axis=1), s


def check_plan(arr: PlanArrays, robot: int, geofence: "Geofence", min_separation: float,
               limits: PlanRuleLimits = PlanRuleLimits(),
               rope_constants: Optional[Mapping[str, float]] = None) -> list[Refusal]:
    """Every rule this robot's limits refuse `arr` by (empty: accepted). `robot`: whose geofence
    `geofence` is (the other robot's trajectory is checked by the other robot against its own).
    `rope_constants`: what this robot's config states of the rope ({"rope_length": 2.8, ...}),
    each compared with the plan's value of that name."""
    out: list[Refusal] = []
    t = np.asarray(arr.t, float)
    n = t.size
    P, V = arr.position, arr.velocity

    # finite (NaN never compares, so nothing below may see one)
    for i in (1, 2):
        for name, a in (("position", P[i]), ("velocity", V[i])):
            bad = ~np.all(np.isfinite(a), axis=1)
            if bad.any():
                k = int(np.argmax(bad))
                out.append(Refusal("finite", float(t[k]) if np.isfinite(t[k]) else None,
                                   f"robot{i} {name} sample {k} is {_vec(a[k])}"))
    if not np.all(np.isfinite(t)):
        k = int(np.argmax(~np.isfinite(t)))
        out.append(Refusal("finite", None, f"time sample {k} is {t[k]}"))
    if out:
        return out

    # time
    if n < 2:
        out.append(Refusal("time", None, f"a plan needs at least 2 samples, got {n}"))
        return out
    dt = np.diff(t)
    if abs(t[0]) > RATE_TOLERANCE:
        out.append(Refusal("time", float(t[0]), f"the first sample must be at t = 0, got {t[0]:g} s"))
    if (k := _first(dt <= 0)) is not None:
        out.append(Refusal("time", float(t[k + 1]), f"times must increase strictly: t[{k + 1}] = {t[k + 1]:.6f} s "
                                                     f"after t[{k}] = {t[k]:.6f} s"))
        return out
    if arr.rate_hz is not None:
        step = 1.0 / float(arr.rate_hz)
        if (k := _first(np.abs(dt - step) > RATE_TOLERANCE)) is not None:
            out.append(Refusal("time", float(t[k + 1]), f"samples {k} and {k + 1} are {dt[k] * 1e3:.3f} ms apart, the "
                                                         f"stated rate_hz {arr.rate_hz:g} means {step * 1e3:.3f} ms"))
            return out

    # geofence: own trajectory
    own = P[robot]
    outside = ~geofence.contains_many(own)
    if (k := _first(outside)) is not None:
        out.append(Refusal("geofence", float(t[k]), f"robot{robot} position {_vec(own[k])} m: "
                                                     f"{geofence.violation(own[k])}"))

    # separation band
    r = P[1] - P[2]
    sep = np.linalg.norm(r, axis=1)
    low = min_separation + limits.separation_margin
    seg_min, s = closest_approach(r)
    if (k := _first(seg_min < low)) is not None:
        tk = float(t[k] + s[k] * dt[k])
        out.append(Refusal("separation", tk, f"robots planned {seg_min[k]:.3f} m apart, below limits.min_separation "
                                             f"{min_separation:g} m + limits.plan.separation_margin "
                                             f"{limits.separation_margin:g} m = {low:.3f} m"))
    if arr.rope_length is not None:
        high = float(arr.rope_length) - limits.slack_margin
        if (k := _first(sep > high)) is not None:
            out.append(Refusal("slack", float(t[k]), f"robots planned {sep[k]:.3f} m apart on a {arr.rope_length:g} m "
                                                     f"rope: above rope_length - limits.plan.slack_margin "
                                                     f"{limits.slack_margin:g} m = {high:.3f} m (a taut rope)"))

    # kinematics, both robots against this vehicle's limits
    for i in (1, 2):
        speed = np.linalg.norm(np.diff(P[i], axis=0), axis=1) / dt
        if (k := _first(speed > limits.max_speed)) is not None:
            out.append(Refusal("speed", float(t[k]), f"robot{i} moves {speed[k]:.2f} m/s from sample {k} to {k + 1} "
                                                     f"({np.linalg.norm(P[i][k + 1] - P[i][k]):.3f} m in "
                                                     f"{dt[k] * 1e3:.0f} ms), above limits.max_speed "
                                                     f"{limits.max_speed:g} m/s"))
        ff = np.linalg.norm(V[i], axis=1)
        if (k := _first(ff > limits.max_speed)) is not None:
            out.append(Refusal("speed", float(t[k]), f"robot{i} velocity feed-forward {ff[k]:.2f} m/s above "
                                                     f"limits.max_speed {limits.max_speed:g} m/s"))
        if n >= 3:
            acc = np.linalg.norm(np.diff(P[i], 2, axis=0), axis=1) / (dt[:-1] * dt[1:])
            if (k := _first(acc > limits.max_accel)) is not None:
                out.append(Refusal("acceleration", float(t[k + 1]), f"robot{i} accelerates {acc[k]:.2f} m/s² at "
                                                                    f"sample {k + 1}, above limits.max_accel "
                                                                    f"{limits.max_accel:g} m/s²"))
        fd = np.empty_like(P[i])
        fd[1:-1] = (P[i][2:] - P[i][:-2]) / (t[2:] - t[:-2])[:, None]
        fd[0] = (P[i][1] - P[i][0]) / dt[0]
        fd[-1] = (P[i][-1] - P[i][-2]) / dt[-1]
        mismatch = np.linalg.norm(V[i] - fd, axis=1)
        tol = limits.velocity_tolerance + VELOCITY_TOLERANCE_REL * ff
        if (k := _first(mismatch > tol)) is not None:
            out.append(Refusal("velocity", float(t[k]), f"robot{i} feed-forward {_vec(V[i][k])} m/s but its positions "
                                                        f"move {_vec(fd[k])} m/s (differs by {mismatch[k]:.2f} m/s, "
                                                        f"limit {tol[k]:.2f} m/s)"))

    out += _rope_rules(arr, t, limits, rope_constants)
    return out


def _rope_rules(arr: PlanArrays, t: np.ndarray, limits: PlanRuleLimits,
                rope_constants: Optional[Mapping[str, float]]) -> list[Refusal]:
    out: list[Refusal] = []
    for name, value in (rope_constants or {}).items():
        if value is None:
            continue
        planned = getattr(arr, name, None)
        if planned is None:
            out.append(Refusal("rope", None, f"the robot config states {name} {value:g} but the plan states none"))
        elif abs(float(planned) - float(value)) > ROPE_CONSTANT_TOLERANCE:
            out.append(Refusal("rope", None, f"the plan's {name} is {float(planned):g}, this robot's config states "
                                             f"{float(value):g}: the plan is the one source of the rope's constants "
                                             "(remove the config's value or plan for this rope)"))
    if arr.hook is None or arr.a is None or arr.d is None or arr.attach_offset is None:
        return out
    up = np.array([0.0, 0.0, float(arr.attach_offset)])
    A1, A2 = arr.position[1] - up, arr.position[2] - up
    a, d = arr.a, arr.d
    span = np.linalg.norm(A1 - A2, axis=1)
    if (k := _first(np.abs(span - d) > limits.hook_tolerance)) is not None:
        out.append(Refusal("hook", float(t[k]), f"the attachment points are {span[k]:.3f} m apart but the plan's "
                                                f"rope spans d = {d[k]:.3f} m (tolerance {limits.hook_tolerance:g} m)"))
    lowest = 0.5 * (A1 + A2) - np.outer(a * d ** 2 / 4.0, [0.0, 0.0, 1.0])
    err = np.linalg.norm(arr.hook - lowest, axis=1)
    if (k := _first(err > limits.hook_tolerance)) is not None:
        out.append(Refusal("hook", float(t[k]), f"hook reference {_vec(arr.hook[k])} m is {err[k]:.3f} m from the rope "
                                                f"model's lowest point {_vec(lowest[k])} m between the robots "
                                                f"(tolerance {limits.hook_tolerance:g} m)"))
    if arr.rope_length is not None:
        g = np.where(a > 1e-9, arc_length(np.maximum(a, 1e-9), d), d)
        rel = np.abs(g - arr.rope_length) / arr.rope_length
        if (k := _first(rel > ARC_TOLERANCE_REL)) is not None:
            out.append(Refusal("rope_model", float(t[k]), f"the parabola (a = {a[k]:.3f} 1/m, d = {d[k]:.3f} m) is "
                                                          f"{g[k]:.3f} m long, the plan's rope_length is "
                                                          f"{arr.rope_length:g} m (tolerance "
                                                          f"{ARC_TOLERANCE_REL:.0%})"))
    if arr.servo_a is not None and arr.servo_b is not None:
        bad = (np.abs(arr.servo_a - a) > 1e-6 * np.maximum(1.0, np.abs(a))) | \
              (np.abs(arr.servo_b - a * d) > 1e-6 * np.maximum(1.0, np.abs(a * d)))
        if (k := _first(bad)) is not None:
            out.append(Refusal("rope_model", float(t[k]), f"servo reference (a, b) = ({arr.servo_a[k]:.4f}, "
                                                          f"{arr.servo_b[k]:.4f}) is not the plan's shape "
                                                          f"(a, a·d) = ({a[k]:.4f}, {a[k] * d[k]:.4f})"))
    return out


__all__ = ["PlanArrays", "PlanRuleLimits", "Refusal", "check_plan", "closest_approach"]
