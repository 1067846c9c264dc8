"""Constant-velocity Kalman filter on (a, b, ψ): no lag on ramps, ψ wrap-around, skipped frames."""
import math

import numpy as np
import pytest

from perception.kalman import ShapeKalman
from perception.pipeline import RopeEstimate
from perception.settings import KalmanSettings


def Est(t, a, b, psi, ok=True, endpoints_only=False) -> RopeEstimate:
    """The estimator's own output type, as the filter gets it."""
    return RopeEstimate(t=t, a=a, b=b, psi=psi, ok=ok, endpoints_only=endpoints_only)


def _wrap(x):
    return (x + math.pi) % (2 * math.pi) - math.pi


def test_ramp_is_tracked_without_lag():
    """A turning rope (ψ̇ = 0.3 rad/s) and a changing shape: after the transient the filtered error is
    far below the measurement noise and shows no lag (mean error ≈ 0), unlike a constant-state filter."""
    rng = np.random.default_rng(0)
    kf = ShapeKalman(KalmanSettings())
    dt, n = 1 / 30, 300
    errs = []
    for k in range(n):
        t = k * dt
        a, b, psi = 2.0 + 0.2 * t, 2.8 + 0.1 * t, 0.3 * t
        out = kf.update(Est(t, a + rng.normal(0, 0.05), b + rng.normal(0, 0.05), psi + rng.normal(0, 0.005)))
        if k > 150:
            errs.append((out.a - a, out.b - b, _wrap(out.psi - psi)))
    errs = np.array(errs)
    assert np.all(np.abs(errs.mean(0)) < [0.01, 0.01, 0.001])  # no lag
    assert np.all(errs.std(0) < 0.8 * np.array([0.05, 0.05, 0.005]))  # noise reduced
    # reference: a constant-state (random walk) filter with the same measurement noise lags by v/gain
    x, P, q, r = 0.0, 1.0, 1e-4, 0.005**2
    lag = []
    for k in range(n):
        t = k * dt
        P += q
        K = P / (P + r)
        x += K * (0.3 * t - x)
        P *= 1 - K
        if k > 150:
            lag.append(0.3 * t - x)
    assert np.mean(lag) > 5 * abs(errs[:, 2].mean())


def test_psi_crossing_pi_does_not_jump():
    kf = ShapeKalman(KalmanSettings())
    dt = 1 / 30
    worst = 0.0
    for k in range(200):
        t = k * dt
        psi = _wrap(3.0 + 0.5 * t)  # crosses +π at t ≈ 0.28 s and keeps going
        out = kf.update(Est(t, 2.0, 2.8, psi))
        assert -math.pi <= out.psi < math.pi
        if k > 20:
            worst = max(worst, abs(_wrap(out.psi - psi)))
    assert worst < 0.01


def test_not_ok_estimates_only_predict_and_endpoints_only_count_less():
    kf = ShapeKalman(KalmanSettings())
    for k in range(60):
        kf.update(Est(k / 30, 2.0, 2.8, 0.1))
    held = kf.update(Est(2.0, 50.0, 50.0, 3.0, ok=False))
    assert held.ok is False and abs(held.a - 2.0) < 1e-6 and abs(held.psi - 0.1) < 1e-6
    full = ShapeKalman(KalmanSettings())
    weak = ShapeKalman(KalmanSettings())
    for kf_ in (full, weak):
        for k in range(60):
            kf_.update(Est(k / 30, 2.0, 2.8, 0.1))
    step_full = full.update(Est(2.0, 2.5, 2.8, 0.1)).a - 2.0
    step_weak = weak.update(Est(2.0, 2.5, 2.8, 0.1, endpoints_only=True)).a - 2.0
    assert 0 < step_weak < 0.2 * step_full


def test_an_estimate_without_a_time_does_not_corrupt_the_state():
    kf = ShapeKalman(KalmanSettings())
    for k in range(30):
        kf.update(Est(k / 30, 2.0, 2.8, 0.1))
    out = kf.update(Est(float("nan"), 9.0, 9.0, 1.0))
    assert not out.ok and out.a == pytest.approx(2.0, abs=1e-6)
    after = kf.update(Est(1.0, 2.0, 2.8, 0.1))
    assert np.isfinite(after.a) and after.a == pytest.approx(2.0, abs=1e-3)
