"""Robot 2's attachment point A2 from what the camera sees: a catenary through A1 fitted to the rope
points, with the GPS position of A2 as a prior of its own precision.

Why: the camera is rigid on robot 1, so the rope points are known relative to A1 to depth-sensor
precision (σ_d ~ 1 cm), while A2 comes from robot 2's GPS (σ_A2 ~ 2 cm RTK, 0.2-1 m plain GPS,
possibly biased). The part of the rope near A2 is usually out of view (the camera looks 45° down),
so A2 is found from the rope's shape and its known length L, not from its image.

Coordinates: the rope plane's own 2-D frame (origin A1; y along the plane's horizontal trace, from
A2 towards A1, so A2 lies at y < 0; z in the plane, perpendicular to y, upwards). For a vertical
plane these are frame P's (y, z). A uniform rope hanging from A1 is the catenary

    z(y) = c·(cosh((y - y0)/c) - cosh(y0/c)),      θ = (ln c, y0),   c > 0 [m]

(through A1 for every θ). The rope of length L then ends where the arc length from A1 is L:

    s(y) = c·(sinh(-y0/c) - sinh((y - y0)/c)) = L   ⇒   y_B = y0 + c·asinh(sinh(-y0/c) - L/c),  z_B = z(y_B).

Start: a RANSAC parabola through the points alone (`robust_parabola`; its inliers are the first
points used) gives the lowest point y0 = -b/2a and c = 1/2a. Estimate: Levenberg-Marquardt on θ minimising

    Σ_i (d_i/σ_d)² + |A2(θ) - A2_gps|²/σ_A2²,     d_i = (z_i - z(y_i)) / √(1 + z'(y_i)²)

(d_i: the first-order orthogonal distance of point i to the curve), then points farther than
3 robust σ (median absolute distance; at most `trim`) from the curve are dropped and θ refitted. With σ_A2 ≫ σ_d/√N the points decide A2;
with few points or an RTK fix the GPS does. The hook's mass (a kink at the middle) is not modelled.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

LN_C_BOUNDS = (math.log(0.02), math.log(200.0))  # catenary parameter c [m]: from very slack to taut


@dataclass(frozen=True)
class Anchor:
    """A2 estimated in the plane's 2-D frame (m) and the catenary that gave it."""

    y_b: float
    z_b: float
    c: float  # catenary parameter [m]
    y0: float  # y of the catenary's lowest point [m]
    rms: float  # RMS orthogonal distance of the kept points [m]
    n_used: int
    converged: bool
    keep: np.ndarray = field(repr=False)  # bool mask over the input points: those the final catenary was fitted to


def curve(theta: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(z(y), z'(y)) of the catenary through the origin with θ = (ln c, y0)."""
    c, y0 = math.exp(theta[0]), theta[1]
    u = (y - y0) / c
    return c * (np.cosh(u) - math.cosh(y0 / c)), np.sinh(u)


def end_point(theta: np.ndarray, rope_length: float) -> tuple[float, float]:
    """(y_B, z_B): the point at arc length `rope_length` from the origin towards y < 0."""
    c, y0 = math.exp(theta[0]), float(theta[1])
    y_b = y0 + c * math.asinh(math.sinh(-y0 / c) - rope_length / c)
    return y_b, c * (math.cosh((y_b - y0) / c) - math.cosh(y0 / c))


def initial_theta(a: float, b: float) -> np.ndarray:
    """θ of the catenary with the curvature and lowest point of the parabola z = a y² + b y + c (a > 0)."""
    a = max(a, 1e-3)
    return np.array([min(max(math.log(1.0 / (2.0 * a)), LN_C_BOUNDS[0]), LN_C_BOUNDS[1]), -b / (2.0 * a)])


def robust_parabola(y: np.ndarray, z: np.ndarray, tol: float, samples: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """(a, b, c), inlier mask: a RANSAC parabola z = a y² + b y + c through the points alone (3-point
    samples, one from each third of the points ordered by y, most points within `tol` vertically),
    refined by least squares on its inliers. Deterministic (fixed sample pattern). It is the start of
    the catenary fit: near the rope's lowest part a parabola and the catenary agree, and litter that
    would pull a least-squares start does not decide it."""
    n = len(y)
    order = np.argsort(y)
    third = max(n // 3, 1)
    k = np.arange(samples)
    idx = np.stack([order[(k * 7) % third], order[third + (k * 11) % max(n - 2 * third, 1)],
                    order[np.minimum(n - 1, 2 * third + (k * 13) % max(n - 2 * third, 1))]], 1)
    A = np.stack([y[idx] ** 2, y[idx], np.ones_like(y[idx])], -1)  # (S, 3, 3)
    det = np.linalg.det(A)
    ok = np.abs(det) > 1e-9
    if not ok.any():
        return np.array([math.nan] * 3), np.zeros(n, bool)
    theta = np.linalg.solve(A[ok], z[idx[ok]][..., None])[..., 0]  # (S', 3)
    Phi = np.column_stack([y * y, y, np.ones(n)])
    inl = np.abs(Phi @ theta.T - z[:, None]) < tol  # (N, S')
    best = theta[int(np.argmax(inl.sum(0)))]
    for _ in range(2):
        keep = np.abs(Phi @ best - z) < tol
        if keep.sum() < 3:
            break
        best = np.linalg.lstsq(Phi[keep], z[keep], rcond=None)[0]
    return best, np.abs(Phi @ best - z) < tol


def _residuals(theta, y, z, prior, rope_length, sigma_d, sigma_a2, jacobian=False):
    """Scaled residuals (points' orthogonal distances / σ_d, then A2's two / σ_A2) and, if asked, their
    Jacobian in θ: analytic for the points (1 + sinh² = cosh², so d = (z_i - z)/cosh u), forward
    differences for the end point (two scalars)."""
    c, y0 = math.exp(theta[0]), float(theta[1])
    u = (y - y0) / c
    w0 = y0 / c
    ch, sh = np.cosh(u), np.sinh(u)
    chw, shw = math.cosh(w0), math.sinh(w0)
    e = z - c * (ch - chw)
    r = np.empty(len(y) + 2)
    r[:-2] = e / ch / sigma_d
    yb, zb = end_point(theta, rope_length)
    r[-2], r[-1] = (yb - prior[0]) / sigma_a2, (zb - prior[1]) / sigma_a2
    if not jacobian:
        return r
    J = np.empty((len(r), 2))
    th = sh / ch
    J[:-2, 0] = (-c * (ch - chw - u * sh + w0 * shw) + e * th * u) / ch / sigma_d
    J[:-2, 1] = ((sh + shw) + e * th / c) / ch / sigma_d
    for k, step in enumerate((1e-7, 1e-7 * (1.0 + abs(y0)))):
        tp = np.array(theta, float)
        tp[k] += step
        ybp, zbp = end_point(tp, rope_length)
        J[-2, k] = (ybp - yb) / step / sigma_a2
        J[-1, k] = (zbp - zb) / step / sigma_a2
    return r, J


def _solve(theta, y, z, prior, rope_length, sigma_d, sigma_a2, iterations=20):
    """Levenberg-Marquardt on θ (ln c clipped to LN_C_BOUNDS): (θ, cost, converged)."""
    lam = 1e-3
    r, J = _residuals(theta, y, z, prior, rope_length, sigma_d, sigma_a2, True)
    cost = float(r @ r)
    converged = False
    for _ in range(iterations):
        A = J.T @ J
        g = J.T @ r
        while True:
            try:
                delta = -np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), g)
            except np.linalg.LinAlgError:
                return theta, cost, False
            new = theta + delta
            new[0] = min(max(new[0], LN_C_BOUNDS[0]), LN_C_BOUNDS[1])
            rn, Jn = _residuals(new, y, z, prior, rope_length, sigma_d, sigma_a2, True)
            cn = float(rn @ rn)
            if np.isfinite(cn) and cn <= cost:
                lam = max(lam / 10.0, 1e-9)
                break
            lam *= 10.0
            if lam > 1e8:
                return theta, cost, converged
        small = cost - cn <= 1e-9 * (1.0 + cost) or np.max(np.abs(new - theta)) < 1e-8
        theta, r, J, cost = new, rn, Jn, cn
        if small:
            converged = True
            break
    return theta, cost, converged


def fit_anchor(y: np.ndarray, z: np.ndarray, prior: tuple[float, float], rope_length: float,
               sigma_d: float, sigma_a2: float, theta0: np.ndarray, trim: float) -> Anchor:
    """A2 from rope points (y, z) in the plane's 2-D frame [m], the GPS prior (y, z) of A2 [m] and
    their 1-σ uncertainties [m] — see the module docstring. `theta0`: start (`initial_theta`)."""
    theta = np.asarray(theta0, float).copy()
    keep = np.ones(len(y), bool)
    par, inl = robust_parabola(y, z, min(trim, max(2.0 * sigma_d, 0.02)))
    if np.all(np.isfinite(par)) and par[0] > 0 and inl.sum() >= 3:
        theta, keep = initial_theta(par[0], par[1]), inl
    converged = False
    for k in range(5):
        theta, _, converged = _solve(theta, y[keep], z[keep], prior, rope_length, sigma_d, sigma_a2)
        zc, slope = curve(theta, y)
        dist = np.abs(z - zc) / np.sqrt(1.0 + slope * slope)
        # trim beyond 3 robust σ of the kept points (never below 2 σ_d, never above `trim`)
        spread = 1.4826 * float(np.median(dist[keep]))
        new_keep = dist < min(trim, max(3.0 * spread, 2.0 * sigma_d))
        if new_keep.sum() < 3 or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    zc, slope = curve(theta, y[keep])
    rms = float(np.sqrt(np.mean(((z[keep] - zc) / np.sqrt(1.0 + slope * slope)) ** 2))) if keep.any() else math.nan
    y_b, z_b = end_point(theta, rope_length)
    return Anchor(y_b, z_b, math.exp(theta[0]), float(theta[1]), rms, int(keep.sum()), converged, keep)
