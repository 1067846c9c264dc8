"""Weighted parabola fit in frame P with the rope-length band, solved exactly (no solver to build).

Frame P (DESIGN.md §2): origin A1, axes of the tool frame at the estimated yaw; A2 is at y = y_B < 0.
Data: points (y_i, z_i) with weights w_i — A1 itself at (0, 0) with w_m, the depth points with w_d,
A2 at (y_B, z_B) with w_p. With θ = (a, b, c) and φ(y) = (y², y, 1) the objective is

    Q(θ) = Σ w_i (φ(y_i)·θ - z_i)²   (squared residuals; the paper prints linear ones)

subject to a ≥ 0 (the rope hangs below the robots) and g_lo ≤ g(a, b) ≤ g_hi, g the arc length of
the parabola between y_B and 0, g_lo = 0.9 L and g_hi = 1.1 L by default.

Arc length. With D = -y_B > 0 write the end slopes s0 = z'(0) = b and s1 = z'(y_B) = b - 2aD, and
m = (s0 + s1)/2 (the chord's slope), h = (s0 - s1)/2 = a·D ≥ 0. Since √(1+s²) is convex,

    g(m, h) = D · mean_{s ∈ [m-h, m+h]} √(1+s²) = D · (F(m+h) - F(m-h)) / (4h),   F(v) = v√(1+v²) + asinh v,

is increasing in h, from D√(1+m²) at h = 0: for each chord slope m there is exactly one h with g = g0.

Solution. Q is a convex quadratic with a 3x3 normal matrix M. If its unconstrained minimiser is
feasible it is the answer. Otherwise the minimum lies on the boundary of the feasible set (a convex
function has no other local minimum inside): the curves g = g_lo and g = g_hi, each parametrised
by m (h = h(m) by safeguarded Newton), and the segment a = 0 (h = 0, |m| between the band's limits).
On each piece c is eliminated in closed form, and the remaining 1-D function of m is minimised by a
grid search then Newton steps on finite differences — a test checks the result against IPOPT (CasADi).

Endpoints only (no rope points): Q is then degenerate; the estimate is the parabola through A1 and
A2 whose length is exactly L (c = 0, m = z_B / y_B, h = h(m; L)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def F(v):
    """F(v) = v√(1+v²) + asinh v; F' = 2√(1+v²)."""
    return v * np.sqrt(1.0 + v * v) + np.arcsinh(v)


def arc_length(a, b, y_end):
    """Arc length [m] of z = a y² + b y (+c) between y = y_end < 0 and y = 0; exact closed form."""
    D = -np.asarray(y_end, float)
    h = np.asarray(a, float) * D
    m = np.asarray(b, float) - h
    return _g(m, h, D)


def _g(m, h, D):
    """g(m, h) = D·(F(m+h) - F(m-h))/(4h), with its series D·(√(1+m²) + h²/(6(1+m²)^1.5)) for small h."""
    m, h = np.asarray(m, float), np.asarray(h, float)
    small = h < 1e-4
    hs = np.where(small, 1.0, h)
    exact = (F(m + hs) - F(m - hs)) / (4.0 * hs)
    one = 1.0 + m * m
    series = np.sqrt(one) + h * h / (6.0 * one ** 1.5)
    return D * np.where(small, series, exact)


def _g_and_slope(m: np.ndarray, h: np.ndarray, D: float) -> tuple[np.ndarray, np.ndarray]:
    """(g, ∂g/∂h) together (one evaluation of F at m ± h); the series where h is small."""
    small = h < 1e-4
    any_small = bool(small.any())
    hs = np.where(small, 1.0, h) if any_small else h
    p, q = m + hs, m - hs
    sp, sq = np.sqrt(1.0 + p * p), np.sqrt(1.0 + q * q)
    E = p * sp + np.arcsinh(p) - q * sq - np.arcsinh(q)
    g = D * E / (4.0 * hs)
    slope = D * (2.0 * (sp + sq) * hs - E) / (4.0 * hs * hs)
    if any_small:
        one = 1.0 + m * m
        g = np.where(small, D * (np.sqrt(one) + h * h / (6.0 * one ** 1.5)), g)
        slope = np.where(small, D * h / (3.0 * one ** 1.5), slope)
    return g, slope


def _g_scalar(m: float, h: float, D: float) -> float:
    """`_g` for Python floats (the per-frame fast path)."""
    if h < 1e-4:
        one = 1.0 + m * m
        return D * (math.sqrt(one) + h * h / (6.0 * one ** 1.5))
    f1, f0 = m + h, m - h
    return D * ((f1 * math.sqrt(1 + f1 * f1) + math.asinh(f1)) - (f0 * math.sqrt(1 + f0 * f0) + math.asinh(f0))) / (4.0 * h)


def solve_h(m, g0: float, D: float, iterations: int = 40, h0=None) -> np.ndarray:
    """h ≥ 0 with g(m, h) = g0 for each m (vectorised); h = 0 where even the chord is longer than g0.
    `h0`: optional starting values (warm start)."""
    m = np.atleast_1d(np.asarray(m, float))
    base = D * np.sqrt(1.0 + m * m)
    lo = np.zeros_like(m)
    hi = np.full_like(m, 2.0 * g0 / D + 2.0)  # g(m, h) ≥ D·h/2 for h ≥ |m|: g(hi) > g0
    # start from the small-h series inverted, clipped into the bracket
    one = 1.0 + m * m
    if h0 is None:
        h = np.sqrt(np.maximum(6.0 * one ** 1.5 * (g0 / D - np.sqrt(one)), 0.0))
    else:
        h = np.broadcast_to(np.asarray(h0, float), m.shape)
    h = np.clip(h, lo, hi)
    done = base >= g0
    for _ in range(iterations):
        g, slope = _g_and_slope(m, h, D)
        r = g - g0
        lo = np.where(r < 0, h, lo)
        hi = np.where(r > 0, h, hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(slope > 0, r / slope, np.inf)
        new = h - step
        bad = ~np.isfinite(new) | (new <= lo) | (new >= hi)
        new = np.where(bad, 0.5 * (lo + hi), new)
        if np.all(np.abs(new - h) <= 1e-12 * (1.0 + h)):
            h = new
            break
        h = new
    return np.where(done, 0.0, h)


def solve_h_scalar(m: float, g0: float, D: float) -> float:
    """`solve_h` for one chord slope m, in plain floats (the per-frame path): Newton with bisection."""
    if D * math.sqrt(1.0 + m * m) >= g0:
        return 0.0
    one = 1.0 + m * m
    lo, hi = 0.0, 2.0 * g0 / D + 2.0
    h = min(max(math.sqrt(6.0 * one ** 1.5 * (g0 / D - math.sqrt(one))), lo), hi)
    for _ in range(60):
        r = _g_scalar(m, h, D) - g0
        if r < 0:
            lo = h
        else:
            hi = h
        if h < 1e-4:
            slope = D * h / (3.0 * one ** 1.5)
        else:
            f1, f0 = m + h, m - h
            E = (f1 * math.sqrt(1 + f1 * f1) + math.asinh(f1)) - (f0 * math.sqrt(1 + f0 * f0) + math.asinh(f0))
            dE = 2.0 * (math.sqrt(1.0 + f1 * f1) + math.sqrt(1.0 + f0 * f0))
            slope = D * (dE * h - E) / (4.0 * h * h)
        new = h - r / slope if slope > 0 else 0.5 * (lo + hi)
        if not (lo < new < hi):
            new = 0.5 * (lo + hi)
        if abs(new - h) <= 1e-13 * (1.0 + h):
            return new
        h = new
    return h


@dataclass(frozen=True)
class ParabolaFit:
    a: float
    b: float
    c: float
    length: float  # arc length g of the fitted parabola between A2 and A1 [m]
    active: str  # which constraint is active: "none", "band_low", "band_high", "a=0", "endpoints", "infeasible"
    cost: float  # Q at the solution


class ParabolaFitter:
    """Exact solver of the weighted, length-banded parabola fit (module docstring). Stateless apart
    from its settings; build once and call `fit` per frame."""

    def __init__(self, rope_length: float, band: tuple[float, float] = (0.9, 1.1)):
        self.L = float(rope_length)
        self.g_lo, self.g_hi = band[0] * self.L, band[1] * self.L

    def endpoints_only(self, y_b: float, z_b: float) -> ParabolaFit:
        """The parabola through A1 (origin) and A2 = (y_b, z_b) of length exactly L."""
        D = -float(y_b)
        if D <= 1e-6:
            raise ValueError("A2 must lie at y < 0 in frame P")
        m = float(z_b) / float(y_b)
        h = solve_h_scalar(m, self.L, D)
        a, b = h / D, m + h
        active = "endpoints" if D * math.sqrt(1 + m * m) < self.L else "infeasible"
        return ParabolaFit(a, b, 0.0, float(_g(m, h, D)), active, 0.0)

    def fit(self, y: np.ndarray, z: np.ndarray, w: np.ndarray, y_b: float) -> ParabolaFit:
        """Minimise Σ w (a y² + b y + c - z)² s.t. a ≥ 0, g_lo ≤ g(a, b; y_b) ≤ g_hi.

        y, z, w: all data points including A1 and A2 (frame P, m; weights > 0); y_b: A2's y (< 0)."""
        y2 = y * y
        Phi = np.column_stack([y2, y, np.ones_like(y)])
        Wphi = Phi * w[:, None]
        return self.fit_normal(Phi.T @ Wphi, Wphi.T @ z, float(w @ (z * z)), y_b)

    def fit_normal(self, M: np.ndarray, r: np.ndarray, zz: float, y_b: float) -> ParabolaFit:
        """The same fit from its normal equations: M = Σ w φφᵀ (3x3), r = Σ w φ z, zz = Σ w z²."""
        D = -float(y_b)
        if D <= 1e-6:
            raise ValueError("A2 must lie at y < 0 in frame P")

        def cost(a, b, c):
            th = np.stack([a, b, c])  # (3, K)
            return np.einsum("ik,ij,jk->k", th, M, th) - 2.0 * (r @ th) + zz

        def best_c(a, b):
            return (r[2] - M[2, 0] * a - M[2, 1] * b) / M[2, 2]

        try:
            theta = np.linalg.solve(M, r)
            ok = bool(np.all(np.isfinite(theta))) and abs(np.linalg.det(M)) > 1e-12 * float(np.trace(M)) ** 3
        except np.linalg.LinAlgError:
            ok = False
        if ok:
            a, b, c = (float(v) for v in theta)
            g = _g_scalar(b - a * D, a * D, D)
            if a >= 0 and self.g_lo <= g <= self.g_hi:
                q = float(theta @ M @ theta - 2.0 * (r @ theta) + zz)
                return ParabolaFit(a, b, c, g, "none", q)

        candidates = []  # (cost, a, b, c, g, active)
        # Which boundary pieces can hold the minimum: with a* ≥ 0 the segment from a feasible point to
        # θ* leaves the band through the violated side only (Q falls along it), so only that curve counts.
        low_side = high_side = True
        if ok and theta[0] >= 0:
            low_side, high_side = g < self.g_lo, g > self.g_hi

        def on_curve(g0: float, name: str) -> None:
            if g0 <= D:
                return
            m_max = math.sqrt((g0 / D) ** 2 - 1.0)

            grid = np.linspace(-m_max, m_max, 33)
            grid_h = solve_h(grid, g0, D)

            def evaluate(ms):  # a few points: plain-float Newton per point is cheaper than numpy
                hs = np.array([solve_h_scalar(float(mi), g0, D) for mi in ms])
                a, b = hs / D, ms + hs
                c = best_c(a, b)
                return cost(a, b, c), a, b, c

            a_g, b_g = grid_h / D, grid + grid_h
            q = cost(a_g, b_g, best_c(a_g, b_g))
            k = int(np.argmin(q))
            m = float(grid[k])
            lo_b, hi_b = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, len(grid) - 1)])
            delta = 1e-5 * (1.0 + abs(m))  # central differences: error O(δ²), far above round-off
            for _ in range(12):  # Newton on finite differences, kept inside the bracket
                probe = np.array([m - delta, m, m + delta])
                qq = evaluate(probe)[0]
                d1 = (qq[2] - qq[0]) / (2 * delta)
                d2 = (qq[2] - 2 * qq[1] + qq[0]) / (delta * delta)
                new = m - d1 / d2 if d2 > 0 else (lo_b if d1 > 0 else hi_b)
                new = min(max(new, lo_b), hi_b)
                converged = abs(new - m) < 1e-10 * (1.0 + abs(m))
                m = new
                if converged:
                    break
            q, a, b, c = evaluate(np.array([m]))
            candidates.append((float(q[0]), float(a[0]), float(b[0]), float(c[0]), g0, name))

        if low_side:
            on_curve(self.g_lo, "band_low")
        if high_side:
            on_curve(self.g_hi, "band_high")
        # a = 0: the line z = m y + c with D√(1+m²) within the band: |m| in [m_lo, m_hi]
        if self.g_hi > D:
            m_lo = math.sqrt(max((self.g_lo / D) ** 2 - 1.0, 0.0))
            m_hi = math.sqrt((self.g_hi / D) ** 2 - 1.0)
            # Q(0, m, c(m)) is a convex quadratic in m: its minimiser clipped to each interval
            det = M[1, 1] - M[1, 2] ** 2 / M[2, 2]
            m_star = (r[1] - M[1, 2] * r[2] / M[2, 2]) / det if det > 1e-15 else 0.0
            for lo_m, hi_m in ((m_lo, m_hi), (-m_hi, -m_lo)):
                m = min(max(m_star, lo_m), hi_m)
                c = best_c(0.0, m)
                q = float(cost(np.array([0.0]), np.array([m]), np.array([c]))[0])
                candidates.append((q, 0.0, m, c, float(D * math.sqrt(1 + m * m)), "a=0"))
        if not candidates:  # the band cannot be met: A1 and A2 are farther apart than g_hi
            theta = np.linalg.lstsq(M[1:, 1:], r[1:], rcond=None)[0]
            b, c = float(theta[0]), float(theta[1])
            return ParabolaFit(0.0, b, c, float(arc_length(0.0, b, y_b)), "infeasible",
                               float(cost(np.array([0.0]), np.array([b]), np.array([c]))[0]))
        q, a, b, c, g, name = min(candidates)
        return ParabolaFit(a, b, c, g, name, q)
