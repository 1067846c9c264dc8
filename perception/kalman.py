"""Constant-velocity Kalman filter on the parabola parameters s = (a, b, ψ) with ψ wrapped.

State x = (a, b, ψ, ȧ, ḃ, ψ̇). Each parameter follows an independent constant-velocity model driven
by white acceleration of spectral density q [unit²/s³]: over dt

    F = [[1, dt], [0, 1]],   Q = q·[[dt³/3, dt²/2], [dt²/2, dt]]   (per parameter).

Measurement z = (a, b, ψ) with variances r. The ψ innovation is wrapped to [-π, π) and the state's ψ
is wrapped after each update, so a rope yaw crossing ±π is filtered without a 2π jump. A
constant-state model lags a turning rope (DESIGN.md §5); the velocity states remove that lag.
Estimates flagged `endpoints_only` (no rope pixels) get their variances scaled by `endpoints_only_scale`;
estimates that are not `ok` or are flagged `low_quality` only advance the prediction (the filtered
estimate keeps the flag: the servo freezes on it).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from perception.settings import KalmanSettings
from planner.frames import wrap_angle


class ShapeKalman:
    """Build once per sequence; call `update(estimate)` per estimate (RopeEstimate-like: t, a, b, psi,
    ok, endpoints_only) and get the filtered estimate back (same type, a, b, psi replaced)."""

    def __init__(self, settings: KalmanSettings | None = None):
        self.s = settings or KalmanSettings()
        self.x: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self.t: float | None = None

    def reset(self) -> None:
        self.x = self.P = self.t = None

    def _predict(self, t: float) -> None:
        dt = max(float(t) - self.t, 0.0)
        self.t = float(t)
        if dt == 0.0:
            return
        F = np.eye(6)
        F[0:3, 3:6] = dt * np.eye(3)
        q = np.array([self.s.q_a, self.s.q_b, self.s.q_psi])
        Q = np.zeros((6, 6))
        Q[0:3, 0:3] = np.diag(q * dt**3 / 3)
        Q[0:3, 3:6] = Q[3:6, 0:3] = np.diag(q * dt**2 / 2)
        Q[3:6, 3:6] = np.diag(q * dt)
        self.x = F @ self.x
        self.x[2] = wrap_angle(self.x[2])
        self.P = F @ self.P @ F.T + Q

    def update(self, est):
        """Filter one estimate; returns a copy of it with the filtered (a, b, ψ)."""
        r = np.array([self.s.r_a, self.s.r_b, self.s.r_psi])
        if getattr(est, "endpoints_only", False):
            r = r * self.s.endpoints_only_scale
        z = np.array([est.a, est.b, est.psi], float)
        if self.x is None:
            if (not est.ok or getattr(est, "low_quality", False) or not np.all(np.isfinite(z))
                    or not np.isfinite(float(est.t))):
                return est
            self.x = np.concatenate([z, np.zeros(3)])
            self.P = np.diag(np.concatenate([r, [1.0, 1.0, 1.0]]))
            self.t = float(est.t)
            return dataclasses.replace(est)
        t = float(est.t) if est.t is not None else float("nan")
        if not np.isfinite(t):  # a frame without a usable time cannot advance the model
            return dataclasses.replace(est, ok=False, a=float(self.x[0]), b=float(self.x[1]), psi=float(self.x[2]))
        self._predict(t)
        if est.ok and not getattr(est, "low_quality", False) and np.all(np.isfinite(z)):
            innovation = z - self.x[:3]
            innovation[2] = wrap_angle(innovation[2])
            S = self.P[:3, :3] + np.diag(r)
            K = np.linalg.solve(S, self.P[:3, :]).T  # P Hᵀ S⁻¹ with H = [I 0]; S and P symmetric
            self.x = self.x + K @ innovation
            self.x[2] = wrap_angle(self.x[2])
            self.P = self.P - K @ self.P[:3, :]
            self.P = 0.5 * (self.P + self.P.T)
        return dataclasses.replace(est, a=float(self.x[0]), b=float(self.x[1]), psi=float(self.x[2]))

    @property
    def rates(self) -> np.ndarray | None:
        """(ȧ, ḃ, ψ̇) of the current state, or None before the first estimate."""
        return None if self.x is None else self.x[3:].copy()
