"""Re-planning in flight (pure): from a litter track's prediction to a plan amendment.

    result = amend(plan, track, t_now, ReplanSettings(), t0=t0, base_digest=digest)
    if isinstance(result, Amendment): ...   # result.plan is the amended plan, result.to_dict() the wire form
    else: ...                               # a Refusal: the current plan keeps flying (result.reason)

World frame W (x north, y west, z up), metres, seconds. Plan time τ = t - t0 (t0: the plan's start on
the track's clock). The litter floats on the water surface z = 0.

The receding-horizon step
-------------------------
1. The prediction: the track's position and velocity at t_now, extrapolated at constant velocity
   (the tracker's own water-current model over the next seconds): x_L(τ) = x_L,0 + v_L (τ - τ_L).
2. The switch time τ_s: the first plan sample at least `lead` after now — time for the amendment
   to cross the link and both robots to check it and vote (the amended plan equals the current one
   before τ_s).
3. The predicted catch τ_c: the sample of the current plan after τ_s where its hook is closest to the
   predicted litter (3-D distance to (x_L(τ), 0)). The miss Δ = x_L(τ_c) - hook_xy(τ_c).
4. The re-aim: the rest of the hook path shifted horizontally by δ(τ) = Δ s(x), x = (τ - τ_s)/T,
   with the quintic smoothstep s = 10x³ - 15x⁴ + 6x⁵ (s, s', s'' = 0 at x = 0; s' = s'' = 0 at x = 1),
   so the hook is continuous in position, velocity and acceleration at τ_s, and passes through the
   predicted litter at τ_c exactly (δ = Δ from τ_s + T <= τ_c on). Peak |δ̈| = (10/√3) |Δ| / T², so
   T >= √(10 |Δ| / (√3 max_accel)); T is as long as the catch allows less `settle` s of straight approach.
   The path after the catch (the lift) keeps its shape, shifted by Δ. The rope is translated, not
   turned: ψ stays the plan's (a turn would swing both robots around the hook; the shift is a
   fraction of the rope's width).
5. The shape planner re-run on it (planner/shape.py, the paper's per-step problem): the weight
   w_gr,k = w / (1 + exp(-k_gr (k_pos - ‖p_hook,k - x_L(τ_k)‖))) with the predicted litter, so the
   separation opens near where the litter will be. At τ_s the weight blends from the current plan's
   to the new one over `blend` s (the same smoothstep), so the separation, and with it the robots'
   positions, are continuous too.

Refusals (the current plan keeps flying): the track too uncertain, the plan nearly over, the hook
already past the litter, on course already (|Δ| < min_shift), too far off (|Δ| > max_shift), too late
to re-aim within max_accel.

The amendment is small data (`Amendment.to_dict`, a few hundred bytes): the plan it amends (by
digest), the switch, ramp and catch times, Δ and the prediction. Each robot composes the amended plan
itself with `apply(base, amendment)` (deterministic, a few ms) and checks it with every plan rule;
a long plan never crosses the link or gets parsed again in flight.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any, Optional, Protocol

import numpy as np

from planner import rope as rp
from planner.frames import planned_parabola_in_P
from planner.plan import Plan, RobotTrajectory, ServoReference
from planner.replan_settings import ReplanSettings
from planner.shape import (StepProblem, robot_trajectories, separation_rate_per_step, sigmoid_weight,
                           sigmoid_weight_rate, solve_rate_limited, solve_steps_numpy)

FORMAT = "litter-amendment/1"
#: peak |s''| of the quintic smoothstep, in units of 1/T²: 10/√3
_PEAK_ACCEL = 10.0 / math.sqrt(3.0)


class Predicts(Protocol):
    """What amend needs of a track (mission/litter_tracker.py `LitterTrack`): xy (2,) m and cov (2,2) m²."""

    def predict(self, t: float) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class LitterPrediction:
    """A constant-velocity prediction: at time t [s] the litter is at xy [m] moving at v [m/s];
    cov (2,2) [m²] the position's covariance at t, growing by q [m²/s] per second (a random walk)."""

    t: float
    xy: np.ndarray
    v: np.ndarray
    cov: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))
    q: float = 0.0

    def predict(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        dt = float(t) - self.t
        return (np.asarray(self.xy, float) + np.asarray(self.v, float) * dt,
                np.asarray(self.cov, float) + abs(dt) * self.q * np.eye(2))


@dataclass(frozen=True)
class Refusal:
    """No amendment: `kind` (uncertain, ending, passed, on_course, too_far, late) and a sentence."""

    kind: str
    reason: str

    def __str__(self) -> str:
        return f"no amendment ({self.kind}): {self.reason}"


@dataclass(frozen=True)
class Amendment:
    """A change of the rest of a plan (plan times τ [s], world xy [m]); `plan` the amended plan."""

    base: str                   # digest of the plan amended (the one both robots fly)
    switch_time: float          # τ_s, on a plan sample: the amended plan equals the base before it
    ramp_end: float             # τ_s + T: the shift is complete
    catch_time: float           # τ_c: the hook is at the predicted litter
    shift: np.ndarray           # Δ (2,)
    litter_t: float             # τ_L of the prediction
    litter_xy: np.ndarray       # (2,) at τ_L
    litter_v: np.ndarray        # (2,) m/s
    litter_sigma: float         # m, 1-σ of the prediction at the catch
    blend: float                # s, the shape's blend from the base plan's
    plan: Optional[Plan] = field(default=None, compare=False, repr=False)

    @property
    def catch_xy(self) -> np.ndarray:
        """The predicted litter position at the catch (2,) [m]."""
        return np.asarray(self.litter_xy, float) + np.asarray(self.litter_v, float) * (self.catch_time - self.litter_t)

    def to_dict(self) -> dict:
        return {"format": FORMAT, "base": self.base, "switch_time": float(self.switch_time),
                "ramp_end": float(self.ramp_end), "catch_time": float(self.catch_time),
                "shift": [float(x) for x in self.shift], "blend": float(self.blend),
                "litter": {"t": float(self.litter_t), "xy": [float(x) for x in self.litter_xy],
                           "v": [float(x) for x in self.litter_v], "sigma": float(self.litter_sigma)}}

    def digest(self) -> str:
        """sha256 of the canonical JSON of `to_dict` (names the amended plan once it is flown)."""
        data = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False).encode()
        return hashlib.sha256(data).hexdigest()

    @classmethod
    def from_dict(cls, d: Any) -> "Amendment":
        """Validate the wire form; ValueError names the field."""
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ValueError(f"an amendment must be an object with format {FORMAT!r}")
        known = {"format", "base", "switch_time", "ramp_end", "catch_time", "shift", "blend", "litter"}
        if unknown := set(d) - known:
            raise ValueError(f"unknown keys in an amendment: {sorted(unknown)}")

        def num(v: Any, name: str) -> float:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"amendment {name}: must be a finite number, got {v!r}")
            return float(v)

        def vec(v: Any, name: str) -> np.ndarray:
            if not isinstance(v, list) or len(v) != 2:
                raise ValueError(f"amendment {name}: must be [x, y], got {v!r}")
            return np.array([num(x, name) for x in v])

        base = d.get("base")
        if not isinstance(base, str) or len(base) != 64 or any(c not in "0123456789abcdef" for c in base):
            raise ValueError("amendment base: must be a sha256 hex digest")
        lit = d.get("litter")
        if not isinstance(lit, dict) or set(lit) != {"t", "xy", "v", "sigma"}:
            raise ValueError("amendment litter: must be {t, xy, v, sigma}")
        a = cls(base, num(d.get("switch_time"), "switch_time"), num(d.get("ramp_end"), "ramp_end"),
                num(d.get("catch_time"), "catch_time"), vec(d.get("shift"), "shift"), num(lit["t"], "litter.t"),
                vec(lit["xy"], "litter.xy"), vec(lit["v"], "litter.v"), num(lit["sigma"], "litter.sigma"),
                num(d.get("blend"), "blend"))
        if not (0.0 <= a.switch_time < a.ramp_end <= a.catch_time) or a.blend <= 0.0:
            raise ValueError("amendment times: need 0 <= switch_time < ramp_end <= catch_time and blend > 0")
        return a


# --------------------------------------------------------------------------------------------------
def smoothstep5(tau: np.ndarray, t_start: float, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, ṡ, s̈) of the quintic smoothstep from 0 at t_start to 1 at t_start + duration [s]."""
    x = np.clip((np.asarray(tau, float) - t_start) / duration, 0.0, 1.0)
    s = x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x)
    s1 = 30.0 * x * x * (1.0 - x) ** 2 / duration
    s2 = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x) / duration ** 2
    return s, s1, s2


def _prediction(track: Any, t_now: float) -> LitterPrediction:
    """The track as a constant-velocity prediction at t_now (its own velocity when it has one)."""
    if isinstance(track, LitterPrediction):
        return track
    xy, cov = track.predict(t_now)
    v = getattr(track, "v", None)
    if v is None:
        xy1, _ = track.predict(t_now + 1.0)
        v = np.asarray(xy1, float) - np.asarray(xy, float)
    xy2, cov2 = track.predict(t_now + 1.0)
    q = max(float(np.trace(np.asarray(cov2, float) - np.asarray(cov, float))) / 2.0, 0.0)
    return LitterPrediction(float(t_now), np.asarray(xy, float)[:2], np.asarray(v, float)[:2],
                            np.asarray(cov, float)[:2, :2], q)


def _sigma(cov: np.ndarray) -> float:
    """1-σ [m] along the worst direction of a (2,2) covariance."""
    return float(math.sqrt(max(float(np.max(np.linalg.eigvalsh(0.5 * (cov + cov.T)))), 0.0)))


def amend(plan: Plan, track: Predicts, t_now: float, settings: Optional[ReplanSettings] = None, *,
          t0: float = 0.0, base_digest: Optional[str] = None) -> Amendment | Refusal:
    """The amendment of `plan` (flown from t0 on the track's clock) that re-aims the hook at the
    litter `track` predicts, decided at t_now [s, the track's clock]; or why there is none.
    `base_digest`: the digest both robots know the plan by (default `plan.digest()`, which hashes it)."""
    settings = settings if settings is not None else ReplanSettings()
    pred = _prediction(track, t_now)
    rate = float(plan.rate_hz)
    t = np.asarray(plan.t, float)
    tau_now = float(t_now) - t0
    k_s = int(math.ceil((max(tau_now, 0.0) + settings.lead) * rate - 1e-9))
    if k_s >= t.size - 2:
        return Refusal("ending", f"the plan ends at {plan.duration:.1f} s, before a switch {settings.lead:g} s "
                                 f"after now ({tau_now:.1f} s)")
    tau_s = float(t[k_s])
    tail = t[k_s:]
    litter_xy = pred.xy[None, :] + pred.v[None, :] * (tail + t0 - pred.t)[:, None]
    hook = np.asarray(plan.hook, float)
    rel = hook[k_s:] - np.column_stack([litter_xy, np.zeros(tail.size)])
    # the catch is made where the hook skims the water (the plan's lowest hook), not in the lift after it
    low = hook[:, 2] <= float(np.min(hook[:, 2])) + settings.water_band
    dist = np.where(low[k_s:], np.linalg.norm(rel, axis=1), np.inf)
    j = int(np.argmin(dist))
    if j == 0 or not np.isfinite(dist[j]):
        return Refusal("passed", f"the hook has passed the predicted litter (no approach on the water after "
                                 f"the switch at {tau_s:.2f} s)")
    tau_c = float(tail[j])
    sigma = _sigma(pred.predict(tau_c + t0)[1])
    if sigma > settings.max_sigma:
        return Refusal("uncertain", f"the prediction at the catch ({tau_c:.1f} s) is uncertain to {sigma:.2f} m "
                                    f"(1-σ), more than max_sigma {settings.max_sigma:g} m")
    shift = -rel[j, :2]
    miss = float(np.linalg.norm(shift))
    if miss < settings.min_shift:
        return Refusal("on_course", f"the plan passes within {miss:.3f} m of the predicted litter at "
                                    f"{tau_c:.1f} s (min_shift {settings.min_shift:g} m)")
    if miss > settings.max_shift:
        return Refusal("too_far", f"the predicted litter is {miss:.2f} m off the plan at {tau_c:.1f} s "
                                  f"(max_shift {settings.max_shift:g} m)")
    need = math.sqrt(_PEAK_ACCEL * miss / settings.max_accel)
    have = tau_c - tau_s
    if have < need:
        return Refusal("late", f"re-aiming by {miss:.2f} m needs {need:.1f} s at max_accel "
                               f"{settings.max_accel:g} m/s², only {have:.1f} s are left before the catch "
                               f"at {tau_c:.1f} s")
    duration = min(have, max(need, have - settings.settle))
    a = Amendment(base_digest if base_digest is not None else plan.digest(), tau_s, tau_s + duration, tau_c,
                  shift, pred.t - t0, pred.xy.copy(), pred.v.copy(), sigma, settings.blend)
    return Amendment(**{**a.__dict__, "plan": apply(plan, a)})


# --------------------------------------------------------------------------------------------------
def _scenario_number(plan: Plan, section: str, key: str, fallback: Optional[float] = None) -> float:
    value = (plan.scenario.get(section) or {}).get(key, fallback) if isinstance(plan.scenario, dict) else fallback
    if value is None:
        raise ValueError(f"the plan's scenario has no {section}.{key}: it cannot be amended")
    return float(value)


def apply(base: Plan, a: Amendment) -> Plan:
    """The amended plan: `base` up to the switch, the re-aimed hook and re-planned shape after it
    (the module docstring). Deterministic: every robot composes the same plan from the same data.
    ValueError when the amendment does not fit the plan (switch off a sample or past its end)."""
    rate = float(base.rate_hz)
    t = np.asarray(base.t, float)
    k_s = int(round(a.switch_time * rate))
    if abs(k_s / rate - a.switch_time) > 1e-6 or not 0 < k_s < t.size - 1:
        raise ValueError(f"amendment switch_time {a.switch_time:g} s is not a sample inside the plan "
                         f"(0 .. {base.duration:g} s at {rate:g} Hz)")
    tau = t[k_s:]
    s, s1, s2 = smoothstep5(tau, a.switch_time, a.ramp_end - a.switch_time)
    shift = np.append(np.asarray(a.shift, float), 0.0)
    hook = np.asarray(base.hook, float)[k_s:] + s[:, None] * shift
    v_hook = np.asarray(base.hook_velocity, float)[k_s:] + s1[:, None] * shift

    # the shape: the paper's weight with the predicted litter, blended in from the base plan's
    L = float(base.rope_length)
    Lh = float(base.hook_length if base.hook_length is not None else _scenario_number(base, "rope", "hook_length"))
    m = float(base.rope_mass if base.rope_mass is not None else _scenario_number(base, "rope", "mass"))
    robot_mass = _scenario_number(base, "robots", "mass")
    d_min = float(base.d_min if base.d_min is not None else _scenario_number(base, "robots", "min_separation"))
    w, k_gr, k_pos = (_scenario_number(base, "weights", k) for k in ("w", "k_gr", "k_pos"))
    litter = np.column_stack([np.asarray(a.litter_xy, float)[None, :]
                              + np.asarray(a.litter_v, float)[None, :] * (tau - a.litter_t)[:, None],
                              np.zeros(tau.size)])
    litter_v = np.append(np.asarray(a.litter_v, float), 0.0)
    rel = hook - litter
    dist = np.linalg.norm(rel, axis=1)
    dist_rate = np.einsum("ij,ij->i", rel, v_hook - litter_v) / np.maximum(dist, 1e-9)
    w_new = sigmoid_weight(dist, w, k_gr, k_pos)
    w_new_rate = sigmoid_weight_rate(dist, dist_rate, w, k_gr, k_pos)
    w_old = np.asarray(base.w_gr, float)
    w_old_rate = np.gradient(w_old, t)[k_s:] if t.size > 1 else np.zeros(1)
    w_old = w_old[k_s:]
    b, b1, _ = smoothstep5(tau, a.switch_time, a.blend)
    w_gr = w_old + b * (w_new - w_old)
    w_rate = w_old_rate + b * (w_new_rate - w_old_rate) + b1 * (w_new - w_old)

    d_max = np.asarray(base.d_max, float)[k_s:]
    d_h = np.asarray(base.d_max_height, float)[k_s:] if base.d_max_height is not None else d_max
    d_t = float(base.d_max_roll) if base.d_max_roll is not None else math.inf
    problem = StepProblem(L, Lh, m, w_gr, rp.u_from_separation(d_max, L), float(rp.u_from_separation(d_min, L)))
    u = solve_steps_numpy(problem)
    d = rp.separation_from_u(u, L)
    max_rate = (base.scenario.get("robots") or {}).get("max_separation_rate") if isinstance(base.scenario, dict) else None
    d_prev = float(base.d[k_s - 1])
    if max_rate is not None and np.max(np.abs(np.diff(np.append(d_prev, d)))) > float(max_rate) / rate:
        u, _ = solve_rate_limited(u, problem, d_min, d_max, float(max_rate) / rate)
        d = rp.separation_from_u(u, L)
        d_rate = np.gradient(np.append(base.d[:k_s], d), t)[k_s:]
    else:
        d_rate = separation_rate_per_step(u, problem, w_rate, d_max, d_h, d_t, v_hook[:, 2])

    psi = np.asarray(base.psi, float)[k_s:]
    psi_rate = np.asarray(base.psi_rate, float)[k_s:] if base.psi_rate is not None else np.zeros(tau.size)
    r1, r2 = robot_trajectories(tau, hook, v_hook, psi, psi_rate, u, d_rate, L, float(base.attach_offset))
    curv = rp.curvature_from_u(u, L)
    sa, sb, _ = planned_parabola_in_P(curv, d)
    new = {"hook": hook, "hook_velocity": v_hook, "a": curv, "d": d, "psi": psi, "tension": rp.tension(u, m),
           "roll_deg": np.degrees(rp.required_roll(u, m, robot_mass)), "w_gr": w_gr, "d_max": d_max,
           "separation_rate": d_rate, "sag": u * d / 4.0, "hook_width": rp.hook_width_from_u(u, L, Lh)[0]}

    def joined_robot(old: RobotTrajectory, tail: RobotTrajectory) -> RobotTrajectory:
        return RobotTrajectory(np.concatenate([old.position[:k_s], tail.position]),
                               np.concatenate([old.velocity[:k_s], tail.velocity]),
                               np.concatenate([old.yaw[:k_s], tail.yaw]), t,
                               None if old.yaw_rate is None else np.concatenate([old.yaw_rate[:k_s], tail.yaw_rate]))

    required = ("hook", "hook_velocity", "a", "d", "psi", "tension", "roll_deg", "w_gr", "d_max")
    series = {name: np.concatenate([np.asarray(getattr(base, name), float)[:k_s], value])
              for name, value in new.items() if name in required or getattr(base, name, None) is not None}
    servo = ServoReference(np.concatenate([base.servo_reference.a[:k_s], sa]),
                           np.concatenate([base.servo_reference.b[:k_s], sb]), series["psi"].copy(), t)
    solver = dict(base.solver or {})
    solver["amendments"] = list(solver.get("amendments", [])) + [a.to_dict()]
    fields = dict(base.__dict__)
    fields.update(series)
    fields.update(robot1=joined_robot(base.robot1, r1), robot2=joined_robot(base.robot2, r2),
                  servo_reference=servo, solver=solver)
    return Plan(**fields)


__all__ = ["amend", "apply", "Amendment", "Refusal", "ReplanSettings", "LitterPrediction", "smoothstep5", "FORMAT"]
