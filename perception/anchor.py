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
points used) gives the lowest point (y0, z0); the start is the catenary through A1 with that lowest point.
Frame to frame (camera rate), the previous frame's θ is the start instead when most points still lie
near its curve (`fit_anchor(warm=...)`): no RANSAC, and two or three fewer iterations. Estimate: Levenberg-Marquardt on θ minimising

    Σ_i (d_i/σ_d)² + |A2(θ) - A2_gps|²/σ_A2²,     d_i = (z_i - z(y_i)) / √(1 + z'(y_i)²)

(d_i: the first-order orthogonal distance of point i to the curve), then points farther than
3 robust σ (median absolute distance; at most `trim`) from the curve are dropped and θ refitted. With σ_A2 ≫ σ_d/√N the points decide A2;
with few points or an RTK fix the GPS does. The hook's mass (a kink at the middle) is not modelled.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

LN_C_BOUNDS = (math.log(0.02), math.log(200.0))  # catenary parameter c [m]: from very slack to taut
# a warm start (the previous frame's catenary) is taken when this share of the points still fits it
# (the pipeline asks for a share relative to the previous frame's own, `Anchor.fit_fraction`)
WARM_FRACTION = 0.8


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
    start: str = "ransac"  # where the fit started: "warm" (the previous frame's θ), "ransac", "fallback" (theta0)
    fit_fraction: float = math.nan  # share of all the points within the RANSAC tolerance of the final curve

    @property
    def theta(self) -> np.ndarray:
        """θ = (ln c, y0) of the located catenary (the next frame's warm start)."""
        return np.array([math.log(self.c), self.y0])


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


def theta_through_vertex(y_v: float, z_v: float) -> np.ndarray | None:
    """θ of the catenary through A1 (the origin) whose lowest point is (y_v, z_v), z_v < 0: solves
    c·(cosh(y_v/c) - 1) = -z_v for c (Newton in ln c; the left side grows as c falls). None if the
    vertex is not below A1 or the solve fails."""
    H, Y = -float(z_v), abs(float(y_v))
    if not (H > 1e-3 and Y > 1e-3):
        return None
    lc = math.log(max(Y * Y / (2.0 * H), 1e-3))  # the parabola's c: a start on the right side
    for _ in range(30):
        c = math.exp(lc)
        x = Y / c
        if x > 700:
            return None
        f = c * (math.cosh(x) - 1.0) - H
        df = c * (math.cosh(x) - 1.0) - Y * math.sinh(x)  # d f / d ln c
        if df == 0:
            return None
        step = f / df
        lc -= max(min(step, 1.0), -1.0)
        if abs(step) < 1e-10:
            break
    lc = min(max(lc, LN_C_BOUNDS[0]), LN_C_BOUNDS[1])
    return np.array([lc, float(y_v)])


@functools.lru_cache(maxsize=64)
def _sample_ranks(n: int, samples: int) -> np.ndarray:
    """(samples, 3) ranks (positions in the y order) of `robust_parabola`'s fixed sample pattern for n
    points: one from each third. Cached: the pattern depends on n only, and frames repeat n values."""
    third = max(n // 3, 1)
    k = np.arange(samples)
    ranks = np.stack([(k * 7) % third, third + (k * 11) % max(n - 2 * third, 1),
                      np.minimum(n - 1, 2 * third + (k * 13) % max(n - 2 * third, 1))], 1)
    ranks.setflags(write=False)
    return ranks


def robust_parabola(y: np.ndarray, z: np.ndarray, tol: float, samples: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """(a, b, c), inlier mask: a RANSAC parabola z = a y² + b y + c through the points alone (3-point
    samples, one from each third of the points ordered by y; score: points within `tol` vertically
    minus twice those more than 2·tol above it),
    refined by least squares on its inliers. Deterministic (fixed sample pattern). It is the start of
    the catenary fit: near the rope's lowest part a parabola and the catenary agree, and litter that
    would pull a least-squares start does not decide it."""
    n = len(y)
    idx = np.argsort(y)[_sample_ranks(n, samples)]
    # the parabola through each sample's three points by divided differences (no linear algebra)
    y1, y2, y3 = y[idx[:, 0]], y[idx[:, 1]], y[idx[:, 2]]
    z1, z2, z3 = z[idx[:, 0]], z[idx[:, 1]], z[idx[:, 2]]
    ok = (np.abs(y2 - y1) > 1e-3) & (np.abs(y3 - y2) > 1e-3) & (np.abs(y3 - y1) > 1e-3)
    if not ok.any():
        return np.array([math.nan] * 3), np.zeros(n, bool)
    y1, y2, y3, z1, z2, z3 = y1[ok], y2[ok], y3[ok], z1[ok], z2[ok], z3[ok]
    s12, s13 = (z2 - z1) / (y2 - y1), (z3 - z1) / (y3 - y1)
    a = (s13 - s12) / (y3 - y2)
    b = s12 - a * (y1 + y2)
    theta = np.column_stack([a, b, z1 - a * y1 * y1 - b * y1])  # (S', 3)
    Phi = np.column_stack([y * y, y, np.ones(n)])
    res = z[:, None] - Phi @ theta.T  # (N, S'), > 0: the point is above the candidate
    # score: inliers, minus twice the points well above the candidate. The rope hangs above the water
    # and litter floats on it, so red points above a candidate rope are evidence against it (a curve
    # through the rope's flank and litter under its lowest part has the rope's other flank above it)
    score = (np.abs(res) < tol).sum(0) - 2 * (res > 2.0 * tol).sum(0)
    best = theta[int(np.argmax(score))]
    keep = np.abs(Phi @ best - z) < tol
    if keep.sum() >= 3:  # least squares on the inliers (normal equations: 3x3)
        Pk = Phi[keep]
        try:
            best = _solve3(Pk.T @ Pk, Pk.T @ z[keep])
        except np.linalg.LinAlgError:
            pass
        keep = np.abs(Phi @ best - z) < tol
    return best, keep


def _end_and_jacobian(theta, rope_length: float):
    """(y_B, z_B) and their derivatives in θ = (ln c, y0), analytic. With w0 = y0/c and
    S = sinh(-w0) - L/c: y_B = y0 + c·asinh S, z_B = c·(√(1+S²) - cosh w0)."""
    c, y0 = math.exp(theta[0]), float(theta[1])
    w0 = y0 / c
    chw, shw = math.cosh(w0), math.sinh(w0)
    S = -shw - rope_length / c
    R = math.sqrt(1.0 + S * S)
    dS_dc = chw * y0 / (c * c) + rope_length / (c * c)
    dS_dy0 = -chw / c
    y_b = y0 + c * math.asinh(S)
    z_b = c * (R - chw)
    dyb_dc = math.asinh(S) + c / R * dS_dc
    dyb_dy0 = 1.0 + c / R * dS_dy0
    dzb_dc = (R - chw) + c * (S / R * dS_dc + shw * y0 / (c * c))
    dzb_dy0 = c * (S / R * dS_dy0 - shw / c)
    return y_b, z_b, (c * dyb_dc, dyb_dy0), (c * dzb_dc, dzb_dy0)


def _normal_equations(theta, y, z, prior, rope_length, sigma_d, sigma_a2):
    """`_normal_equations_raw`, with cost = inf where the hyperbolic functions overflow (a far-off θ).
    numpy's overflow warnings are silenced by the caller (`fit_anchor`: one np.errstate for the fit)."""
    try:
        out = _normal_equations_raw(theta, y, z, prior, rope_length, sigma_d, sigma_a2)
    except (OverflowError, ValueError, ZeroDivisionError):
        return math.inf, (0.0, 0.0, 0.0), (0.0, 0.0)
    cost, A, g = out
    if not math.isfinite(cost + A[0] + A[1] + A[2] + g[0] + g[1]):
        return math.inf, A, g
    return out


def _normal_equations_raw(theta, y, z, prior, rope_length, sigma_d, sigma_a2):
    """(cost, A = JᵀJ as (A00, A01, A11), g = Jᵀr as (g0, g1)) of the scaled residuals: the points'
    orthogonal distances / σ_d (1 + sinh² = cosh², so d = (z_i - z(y_i))/cosh u) and A2's two / σ_A2;
    analytic Jacobian. Plain floats out: the 2x2 step is solved by hand (numpy's scalar overhead
    would dominate)."""
    c, y0 = math.exp(theta[0]), float(theta[1])
    ic = 1.0 / c
    u = (y - y0) * ic
    w0 = y0 * ic
    chw, shw = math.cosh(w0), math.sinh(w0)
    ch, sh = np.cosh(u), np.sinh(u)
    dch = ch - chw
    e = z - c * dch
    eth = e * sh / ch
    # rows: the Jacobian's two columns (d r / d ln c, d r / d y0) and the residuals r, each / (σ_d cosh u);
    # one product gives all six sums (d r/d ln c = eth·u - c·(dch - u·sh) - y0·shw, with c·w0 = y0)
    M = np.array([u * (eth + c * sh) - c * dch - y0 * shw, sh + (eth * ic + shw), e])
    M *= (1.0 / sigma_d) / ch
    G = (M @ M.T).tolist()
    yb, zb, dyb, dzb = _end_and_jacobian(theta, rope_length)
    ry, rz = (yb - prior[0]) / sigma_a2, (zb - prior[1]) / sigma_a2
    k = 1.0 / sigma_a2
    A = (G[0][0] + k * k * (dyb[0] ** 2 + dzb[0] ** 2), G[0][1] + k * k * (dyb[0] * dyb[1] + dzb[0] * dzb[1]),
         G[1][1] + k * k * (dyb[1] ** 2 + dzb[1] ** 2))
    g = (G[0][2] + k * (dyb[0] * ry + dzb[0] * rz), G[1][2] + k * (dyb[1] * ry + dzb[1] * rz))
    return G[2][2] + ry * ry + rz * rz, A, g


def _solve(theta, y, z, prior, rope_length, sigma_d, sigma_a2, iterations=20):
    """Levenberg-Marquardt on θ (ln c clipped to LN_C_BOUNDS): (θ, cost, converged). A trial step is
    judged by the normal equations at the trial point (which carry its cost), so an accepted step
    costs one evaluation."""
    lam = 1e-4
    args = (y, z, prior, rope_length, sigma_d, sigma_a2)
    cost, A, g = _normal_equations(theta, *args)
    if not math.isfinite(cost):
        return theta, cost, False
    t0, t1 = float(theta[0]), float(theta[1])
    for _ in range(iterations):
        (A00, A01, A11), (g0, g1) = A, g
        # stationary: the Gauss-Newton decrease gᵀA⁻¹g is at round-off level (a step would be rejected)
        det0 = A00 * A11 - A01 * A01
        if det0 > 0 and (A11 * g0 * g0 - 2 * A01 * g0 * g1 + A00 * g1 * g1) / det0 <= 1e-9 * (1.0 + cost):
            return np.array([t0, t1]), cost, True
        while True:
            a00, a11 = A00 * (1 + lam) + 1e-12, A11 * (1 + lam) + 1e-12
            det = a00 * a11 - A01 * A01
            if not det > 0:
                return np.array([t0, t1]), cost, False
            n0 = min(max(t0 - (a11 * g0 - A01 * g1) / det, LN_C_BOUNDS[0]), LN_C_BOUNDS[1])
            n1 = t1 - (a00 * g1 - A01 * g0) / det
            cn, An, gn = _normal_equations((n0, n1), *args)
            if math.isfinite(cn) and cn <= cost:
                lam = max(lam / 10.0, 1e-9)
                break
            lam *= 10.0
            if lam > 1e8:
                return np.array([t0, t1]), cost, False
        small = cost - cn <= 1e-8 * (1.0 + cost) or max(abs(n0 - t0), abs(n1 - t1)) < 1e-7
        t0, t1, cost, A, g = n0, n1, cn, An, gn
        if small:
            return np.array([t0, t1]), cost, True
    return np.array([t0, t1]), cost, False


def fit_anchor(y: np.ndarray, z: np.ndarray, prior: tuple[float, float], rope_length: float,
               sigma_d: float, sigma_a2: float, theta0: np.ndarray | Callable[[], np.ndarray], trim: float,
               max_points: int = 120,
               warm: np.ndarray | None = None, warm_fraction: float = WARM_FRACTION) -> Anchor:
    """A2 from rope points (y, z) in the plane's 2-D frame [m], the GPS prior (y, z) of A2 [m] and
    their 1-σ uncertainties [m] — see the module docstring. `theta0`: start when the RANSAC parabola
    fails (`initial_theta`), or a function giving it (called only then). At most `max_points` evenly strided points are fitted (1 cm voxels give a
    few hundred; a third of them locate A2 as well, at a third of the cost); `keep` covers all points.

    `warm`: θ of the previous frame's catenary. When at least `warm_fraction` of the (strided) points
    lie within the RANSAC tolerance of it, it is the start and those points the first ones used — the
    RANSAC parabola is skipped and Levenberg-Marquardt starts next to its minimum (a rope seen at
    camera rate moves little between frames). Otherwise (a jump, a new scene) the fit starts cold."""
    # a far-off θ overflows cosh: inf and NaN compare False (those points are out), the cost is inf
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _fit_anchor(y, z, prior, rope_length, sigma_d, sigma_a2, theta0, trim, max_points, warm, warm_fraction)


def _distance(theta, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """First-order orthogonal distance |z - z(y)| / √(1 + z'(y)²) = |z - z(y)| / cosh u of the points to
    the catenary θ (NaN where it overflows)."""
    c, y0 = math.exp(theta[0]), float(theta[1])
    ch = np.cosh((y - y0) * (1.0 / c))
    return np.abs(z - c * (ch - math.cosh(y0 / c))) / ch


def _fit_anchor(y, z, prior, rope_length, sigma_d, sigma_a2, theta0, trim, max_points, warm, warm_fraction) -> Anchor:
    n = len(y)
    step = max(1, -(-n // max_points))
    ys, zs = y[::step], z[::step]
    theta = None
    keep = None
    tol = min(trim, max(2.0 * sigma_d, 0.02))
    how = "fallback"
    if warm is not None and len(ys) >= 3:
        warm = np.asarray(warm, float)
        if math.isfinite(float(warm[0]) + float(warm[1])):
            inl = _distance(warm, ys, zs) < tol  # orthogonal distance < tol (NaN: out)
            if np.count_nonzero(inl) >= max(3.0, warm_fraction * len(ys)):
                theta, keep, how = warm.copy(), inl, "warm"
    if how != "warm":
        par, inl = robust_parabola(ys, zs, tol)
        if math.isfinite(float(par.sum())) and par[0] > 0 and np.count_nonzero(inl) >= 3:
            y_v = -par[1] / (2.0 * par[0])
            start = theta_through_vertex(y_v, par[2] - par[1] ** 2 / (4.0 * par[0]))
            theta, keep, how = (initial_theta(par[0], par[1]) if start is None else start), inl, "ransac"
    if theta is None:
        theta = np.array(theta0() if callable(theta0) else theta0, float)
    if keep is None:
        keep = np.ones(len(ys), bool)
    converged = False
    threshold = trim
    dist = None
    for _ in range(3):
        theta, _, converged = _solve(theta, ys[keep], zs[keep], prior, rope_length, sigma_d, sigma_a2)
        dist = _distance(theta, y, z)  # all the points (the last round's is the answer's)
        ds = dist[::step]
        # trim beyond 3 robust σ of the kept points (never below 2 σ_d, never above `trim`), so litter
        # and mixed pixels near the rope lose their say
        threshold = min(trim, max(3.0 * 1.4826 * _median(ds[keep]), 2.0 * sigma_d))
        new_keep = ds < threshold
        if np.count_nonzero(new_keep) < 3 or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    keep_all = dist < threshold
    n_keep = int(np.count_nonzero(keep_all))
    fit_fraction = float(np.count_nonzero(dist < tol)) / max(n, 1)
    if n_keep:
        dk = dist[keep_all]
        rms = math.sqrt(float(dk @ dk) / n_keep)
    else:
        rms = math.nan
    try:
        y_b, z_b = end_point(theta, rope_length)
    except (OverflowError, ValueError):
        y_b = z_b = math.nan
    return Anchor(y_b, z_b, math.exp(theta[0]), float(theta[1]), rms, n_keep, converged, keep_all, how, fit_fraction)


def _median(x: np.ndarray) -> float:
    """np.median of a non-empty 1-D array by one sort (np.median's overhead is ~10x a sort of ~100 values)."""
    s = np.sort(x)
    n = len(s)
    return float(0.5 * (s[(n - 1) // 2] + s[n // 2]))


def _solve3(M: np.ndarray, r: np.ndarray) -> np.ndarray:
    """M⁻¹ r for a symmetric 3x3 M by Cramer's rule (np.linalg.solve's call overhead dominates at this
    size); raises np.linalg.LinAlgError when M is singular to round-off."""
    (a, b, c), (_, d, e), (_, _, f) = M.tolist()
    r0, r1, r2 = r.tolist()
    A0, A1, A2 = d * f - e * e, c * e - b * f, b * e - c * d  # cofactors of the first row (M symmetric)
    det = a * A0 + b * A1 + c * A2
    if not abs(det) > 1e-12 * (abs(a) * abs(d) * abs(f) + 1e-300):
        raise np.linalg.LinAlgError("singular 3x3 normal matrix")
    B1, B2, C2 = a * f - c * c, b * c - a * e, a * d - b * b
    return np.array([A0 * r0 + A1 * r1 + A2 * r2, A1 * r0 + B1 * r1 + B2 * r2, A2 * r0 + B2 * r1 + C2 * r2]) / det


def model_shape(y_b: float, z_b: float, rope_length: float, vertical_scale: float = 1.0) -> tuple[float, float]:
    """(a, b) of the shape the servo and the planner use (mission.servo_model: the parabola of length L
    from A1 through A2) for A2 at (y_b < 0, z_b) in the rope plane's 2-D frame [m]; `vertical_scale`
    maps the plane's z to frame P's (v·e_z: 1 for a vertical plane, cos roll for a swung one; the
    parabola z = a y² + b y in the plane is z_P = v_z·(a y² + b y) in P).

    Why not the catenary's own best parabola: the plan's reference shape is this model's, so the
    servo compares like with like; the catenary's least-squares parabola through both ends sags
    differently from the parabola of the same length (4-5 % in a at d ~ 0.9 m, L = 2.8 m), which the
    servo turned into a 6 % error of the true rope (issue 14)."""
    from mission.servo_model import shape_in_plane

    a, b = shape_in_plane(-float(y_b), float(z_b), float(rope_length))
    return a * vertical_scale, b * vertical_scale
