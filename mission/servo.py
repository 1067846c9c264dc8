"""Rope-shape visual servoing (paper, Methods, "Rope Shape Visual Servoing"), as a pure law.

Shape s = (a [1/m], b [-], ψ [rad]) in frame P (planner/frames.py), error e = s - s_ref with the yaw
component wrapped to [-π, π). The model s(r) of mission/servo_model.py maps the relative position
r = A2 - A1 (world, m) of the attachment points to the shape; J = ∂s/∂r is its interaction matrix.

    v_rel = -J⁺ (k_c e + k_i I),     I = Σ_{last n_w estimates} e_j Δt_j   (≈ ∫ e dt over the window)

so that ṡ = J ṙ = J v_rel gives ė = -k_c e (k_i = 0) near the reference: the error of every
component decays at the designed rate k_c [1/s]. J⁺ is the damped least-squares inverse
J⁺ = Σ σ_i/(σ_i² + λ²) v_i u_iᵀ: bounded (≤ 1/(2λ)) whatever the shape. J is evaluated at the
*reference* shape, not at the estimate: the planned shape is well conditioned by construction, a
noisy or taut estimate is not (J → ∞ as the rope goes taut, which would stall the correction of a
taut rope), and the two agree to first order near the reference.

Split (r = p2 - p1, so ṙ = ṗ2 - ṗ1 = v_rel):

    Δṗ1 = -v_rel / 2,     Δṗ2 = +v_rel / 2

The midpoint of the attachment points does not move, so neither does the hook's horizontal path;
its height follows the sag, which the servo brings back to the plan. (The paper prints the opposite
signs, which make the error grow.) Too much sag (a > a_ref) gives a v_rel along A2 - A1: the robots
move apart. Δp = ∫ v/2 dt is accumulated here; it is the correction the runner adds to both
planned positions. A constant position error (a GPS bias, a wrong start) is removed by the
proportional term alone, since Δp integrates v_rel. A drifting one (δ = ė without servo) leaves a
steady error δ/(k_c + k_i·T_w), T_w = n_w·Δt the window's span: the windowed integral reduces it,
a full integral (n_w → ∞) would remove it. The same sample count n_w covers a different span at
another camera rate.

Limits: |v_rel| ≤ v_rel_max (scaled, direction kept), |Δp_i| = |Δr|/2 ≤ dp_max (projected onto the
ball), and the commanded span |r_ref + Δr| ≤ max(max_span·L, |r_ref|) with r_ref the planned
relative position (the inverse model of s_ref), so that a wrong estimate ("too much sag") can never
make the servo stretch the rope between the robots (a step that would cross this bound is shortened
to end on it). The span bound acts on commanded positions: a robot whose GPS is biased is not
protected from its own bias, and near a taut plan the servo cannot move the robots apart at all.
Anti-windup: while a limit acts the new error sample is not added to the window. Freeze (Δp held,
v_rel = 0, window untouched) when the estimate is missing, flagged (ok false or low quality: the
estimator does not trust its fit, e.g. litter in view), made of the endpoints only (the camera saw no rope: the shape then only restates the GPS positions, and servoing on it
would undo the corrections), stale or from the future, not finite, or when the peer robot is silent.

The law may be called at any rate ≥ the camera's: each estimate enters the window once (by its t),
and Δr integrates the latest command over the time since the previous call.

Pure: time comes in as `now` (s, the same clock as the estimates' t), no clock, no I/O.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from mission.servo_model import interaction_matrix, relative_from_shape
from planner.frames import wrap_angle
from planner.declare import read_settings, setting
from planner.validate import Section


class ShapeEstimate(Protocol):
    """What the law needs from perception's `RopeEstimate`."""

    t: float  # s, time of the camera frame
    a: float  # 1/m, frame P
    b: float  # -, frame P
    psi: float  # rad, world yaw of the rope frame
    ok: bool  # False: the estimator flags this estimate as unusable
    endpoints_only: bool  # True: no rope points were seen, only the two attachment points
    low_quality: bool  # True: the estimator does not trust its fit (perception.pipeline.Quality)


@dataclass(frozen=True)
class ShapeSample:
    """A `ShapeEstimate` given directly (the exact-model simulation, benchmarks and tests): a shape seen
    at time t [s], (a [1/m], b [-]) in frame P at yaw ψ [rad]."""

    t: float
    a: float
    b: float
    psi: float
    ok: bool = True
    endpoints_only: bool = False
    low_quality: bool = False


@dataclass(frozen=True)
class ServoSettings:
    """Gains and limits of the shape servo (robot config, section `servo`)."""

    enabled: bool = setting(True, "run the shape servo (leader); false: fly the plan uncorrected")
    k_c: float = setting(0.5, "proportional gain = designed decay rate of the shape error", unit="1/s",
                         min=0.0, max=20.0, min_exclusive=True)
    k_i: float = setting(0.05, "integral gain on the windowed error integral", unit="1/s²", min=0.0, max=20.0)
    window: int = setting(30, "n_w: number of estimates in the sliding integration window", min=1, max=100_000)
    v_rel_max: float = setting(0.3, "bound on |v_rel|; each robot moves at most half of it", unit="m/s",
                               min=0.0, max=5.0, min_exclusive=True)
    dp_max: float = setting(0.5, "bound on each robot's accumulated correction |Δp_i|", unit="m",
                            min=0.0, max=5.0, min_exclusive=True)
    stale_after_s: float = setting(0.5, "an estimate older than this freezes the servo", unit="s",
                                   min=0.0, max=10.0, min_exclusive=True)
    damping: float = setting(0.02, "λ of the damped least-squares inverse of J (J's rows in 1/m², 1/m, rad/m)",
                             min=0.0, max=10.0)
    max_span: float = setting(0.98, "the servo never commands the attachment points farther apart than this "
                                    "fraction of the rope length (nor farther than the plan itself, if the plan "
                                    "is closer to taut)", min=0.5, max=1.0)

    @classmethod
    def from_section(cls, section: Section) -> "ServoSettings":
        """Read the `servo` section of a robot config; unknown keys are errors naming the key."""
        return read_settings(cls, section)


@dataclass(frozen=True)
class ServoOutput:
    """One step of the law. Vectors in the world frame."""

    dp1: np.ndarray  # (3,) m, accumulated correction to add to robot 1's planned position
    dp2: np.ndarray  # (3,) m, the same for robot 2 (= -dp1)
    v_rel: np.ndarray  # (3,) m/s, commanded velocity of robot 2 relative to robot 1 (after limits)
    error: np.ndarray  # (3,) e = s - s_ref: (a [1/m], b [-], ψ [rad]); NaN when no valid estimate
    frozen: bool
    reason: str | None  # why it is frozen, else None
    saturated: bool = False  # a limit (|v_rel| or |Δp|) acted this step


def damped_pinv(J: np.ndarray, damping: float) -> np.ndarray:
    """Damped least-squares inverse Σ σ/(σ² + λ²) v uᵀ of J; its norm is at most 1/(2λ) for λ > 0."""
    if damping <= 0.0:
        return np.linalg.pinv(J)
    u, sigma, vt = np.linalg.svd(J)
    return (vt.T * (sigma / (sigma * sigma + damping * damping))) @ u.T


def _shape_error(estimate: ShapeEstimate, s_ref: np.ndarray) -> np.ndarray:
    e = np.array([estimate.a, estimate.b, estimate.psi], dtype=float) - s_ref
    e[2] = wrap_angle(e[2])
    return e


@dataclass
class ShapeServo:
    """The PI shape servo of both robots; one instance per mission (robot 1 runs it)."""

    settings: ServoSettings
    rope_length: float  # L [m]
    _dr: np.ndarray = field(init=False, repr=False)  # accumulated Δr = Δp2 - Δp1 [m]
    _window: deque = field(init=False, repr=False)  # e_j·Δt_j of the last n_w estimates
    _window_sum: np.ndarray = field(init=False, repr=False)  # their sum, I
    _appends: int = field(init=False, repr=False)
    _t_prev: float | None = field(init=False, repr=False)  # time of the previous update [s]
    _t_est: float | None = field(init=False, repr=False)  # time of the last estimate sampled [s]

    def __post_init__(self) -> None:
        if not (self.rope_length > 0 and math.isfinite(self.rope_length)):
            raise ValueError(f"rope_length must be positive and finite, got {self.rope_length!r}")
        self.reset()

    def reset(self) -> None:
        """Forget corrections, integral and timing (before a new mission)."""
        self._dr = np.zeros(3)
        self._window = deque()
        self._window_sum = np.zeros(3)
        self._appends = 0
        self._t_prev = None
        self._t_est = None

    # -- the law ------------------------------------------------------------------------------------
    def update(self, now: float, estimate: ShapeEstimate | None, s_ref: Sequence[float], peer_ok: bool) -> ServoOutput:
        """Advance the law to time `now` [s] with the latest estimate and the planned shape s_ref."""
        cfg = self.settings
        dt = 0.0 if self._t_prev is None else min(max(now - self._t_prev, 0.0), cfg.stale_after_s)
        self._t_prev = now
        s_ref = np.asarray(s_ref, dtype=float).reshape(3)

        error = np.full(3, np.nan)
        if estimate is not None and np.all(np.isfinite([estimate.a, estimate.b, estimate.psi])):
            error = _shape_error(estimate, s_ref)
        reason = self._freeze_reason(now, estimate, s_ref, error, peer_ok)
        if reason is not None:
            return self._output(np.zeros(3), error, reason)
        try:  # J at the planned shape (module docstring); r_ref = the planned A2 - A1
            r_ref = relative_from_shape(s_ref[0], s_ref[1], s_ref[2], self.rope_length)
            J = interaction_matrix(np.zeros(3), r_ref, self.rope_length)
        except (ValueError, ArithmeticError):
            return self._output(np.zeros(3), error, "reference is not a shape of this rope")

        new_sample = self._t_est is None or estimate.t > self._t_est
        dt_est = 0.0
        if new_sample:
            dt_est = 0.0 if self._t_est is None else min(estimate.t - self._t_est, cfg.stale_after_s)
            self._t_est = estimate.t
        integral = self._window_sum
        if new_sample:  # the window as it will be once this sample is in: the newest n_w
            integral = integral + error * dt_est
            if len(self._window) >= cfg.window:
                integral = integral - self._window[0]

        v = -damped_pinv(J, cfg.damping) @ (cfg.k_c * error + cfg.k_i * integral)

        saturated = False
        speed = float(np.linalg.norm(v))
        if speed > cfg.v_rel_max:
            v *= cfg.v_rel_max / speed
            saturated = True
        dr = self._dr + v * dt
        limit = 2.0 * cfg.dp_max  # |Δp_i| = |Δr| / 2
        size = float(np.linalg.norm(dr))
        if size > limit:
            dr *= limit / size
            saturated = True
        dr, limited = self._limit_span(r_ref, dr)
        saturated = saturated or limited
        if saturated:
            v = (dr - self._dr) / dt if dt > 0 else np.zeros(3)
        self._dr = dr
        if new_sample and not saturated:  # anti-windup: integrate only while no limit acts
            self._push(error * dt_est)
        return self._output(v, error, None, saturated)

    # -- helpers ------------------------------------------------------------------------------------
    def _push(self, sample: np.ndarray) -> None:
        """Append e·Δt to the window, dropping the oldest beyond n_w; keep the running sum."""
        self._window.append(sample)
        self._window_sum = self._window_sum + sample
        if len(self._window) > self.settings.window:
            self._window_sum = self._window_sum - self._window.popleft()
        self._appends += 1
        if self._appends % max(self.settings.window, 100) == 0:  # no drift of the running sum
            self._window_sum = np.sum(self._window, axis=0)

    def _limit_span(self, r_ref: np.ndarray, dr: np.ndarray) -> tuple[np.ndarray, bool]:
        """Keep the commanded span |r_ref + Δr| ≤ max(max_span·L, |r_ref|): never pull the rope taut.

        The step from the current Δr is shortened (direction kept) to end on the bound, rather than
        projected onto it: sliding along the bound would turn a blocked "move apart" into a height
        difference between the robots. If the plan moved so that the current Δr is already outside,
        Δr is projected back inside (that only brings the robots closer).
        """
        span = max(self.settings.max_span * self.rope_length, float(np.linalg.norm(r_ref)))
        c = r_ref + self._dr
        c_norm = float(np.linalg.norm(c))
        if c_norm > span:
            return c * (span / c_norm) - r_ref, True
        step = dr - self._dr
        if float(np.linalg.norm(c + step)) <= span:
            return dr, False
        # largest α in [0, 1] with |c + α·step| = span (c inside, so the root is ≥ 0)
        ss, cs = float(step @ step), float(c @ step)
        alpha = (-cs + math.sqrt(max(cs * cs - ss * (c_norm * c_norm - span * span), 0.0))) / ss
        return self._dr + min(max(alpha, 0.0), 1.0) * step, True

    def _freeze_reason(self, now: float, estimate: ShapeEstimate | None, s_ref: np.ndarray,
                       error: np.ndarray, peer_ok: bool) -> str | None:
        if not self.settings.enabled:
            return "servo disabled"
        if not peer_ok:
            return "peer robot silent"
        if estimate is None:
            return "no estimate"
        if not estimate.ok:
            return "estimate flagged"
        if estimate.endpoints_only:
            return "rope not seen (endpoints only)"
        if getattr(estimate, "low_quality", False):
            return "estimate low quality"
        if not math.isfinite(estimate.t):
            return "estimate time not finite"
        age = now - estimate.t
        if age > self.settings.stale_after_s:
            return f"estimate stale ({age:.2f} s old)"
        if age < -self.settings.stale_after_s:
            return f"estimate from the future ({-age:.2f} s ahead)"
        if not np.all(np.isfinite(error)):
            return "estimate or reference not finite"
        if s_ref[0] < 0.0:
            return "reference is not a shape of this rope"
        return None

    def _output(self, v: np.ndarray, error: np.ndarray, reason: str | None, saturated: bool = False) -> ServoOutput:
        half = 0.5 * self._dr
        return ServoOutput(dp1=-half, dp2=half.copy(), v_rel=np.array(v, dtype=float), error=error,
                           frozen=reason is not None, reason=reason, saturated=saturated)

    @property
    def correction(self) -> np.ndarray:
        """The accumulated Δr = Δp2 - Δp1 [m] (world)."""
        return self._dr.copy()
