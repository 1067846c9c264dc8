"""The servo's rope model: the parabola of length L through both attachment points, and its
interaction matrix J = ∂s/∂r. This module is the single source of the general (asymmetric)
parabola arc length; planner/rope.py holds the symmetric special case used by the planner.

Frames (planner/frames.py): frame P has its origin at robot 1's attachment A1 and the axes of the
tool frame T at yaw ψ (x_T horizontal, y_T from A2 towards A1, z up). With r = A2 - A1 (world, m),

    D  = |r_h|  > 0        horizontal distance [m];  A2 is at y = -D in P
    z2 = r_z               height of A2 above A1 [m]
    ψ  = psi_from_attachments(A1, A2)                 [rad]

The rope is modelled as z = a·y² + b·y (c = 0: it passes through A1) through (y, z) = (-D, z2):

    b = a·D - z2/D = w - k,      with  w = a·D  [-],  k = z2/D  [-]

so the slope z' = 2ay + b runs from b at A1 to c_2 = b - 2aD = -w - k at A2; the slopes over the
span are the interval [-k - w, -k + w], centred on the chord slope m = -k. The arc length is

    S(a, b, D) = ∫_{-D}^{0} √(1 + (2ay + b)²) dy = D · M(b, c_2),

M(p, q) the mean of f(u) = √(1+u²) over u ∈ [q, p]. With the antiderivative
F(u) = (u·f(u) + asinh u)/2, M = (F(p) - F(q))/(p - q); it is evaluated here in a rearranged form
without cancellation (also for p → q: the taut, straight rope). For the symmetric shape (z2 = 0)
this is the planner's g(a, d) = (u√(1+u²) + asinh u)/(2a), u = a·d.

The shape s(r) = (a, b, ψ): the length condition D·M(w; k) = L has exactly one root w ≥ 0 when the
chord √(D² + z2²) < L (M grows strictly and convexly in w ≥ 0, from √(1+k²) at w = 0); when the
chord reaches L the rope is taut and the model returns the straight line a = 0, b = -k.

Interaction matrix (implicit function theorem on D·M(w, k) = L):

    dw = -[(M - k·M_k) dD + M_k dz2] / (D·M_w)
    M_k = -(f(p) - f(q))/(p - q) = 2k / (f(p) + f(q)),    M_w = (½(f(p) + f(q)) - M) / w
    da = dw/D - (w/D²) dD,     db = dw - (dz2 - k dD)/D,     dψ = (x_T · dr) / D

with dD = -y_T·dr and dz2 = z_W·dr. As the rope goes taut M_w → 0 (M_w ≈ w·f''(m)/3): J grows
without bound (a millimetre of separation changes the sag a lot). J is never rank-deficient while the
rope has sag: the inverse map s -> r (`relative_from_shape`) is explicit and smooth, so J⁻¹ = ∂r/∂s
exists and is bounded. Units of J's rows: a [1/m²], b [1/m], ψ [rad/m].
"""
from __future__ import annotations

import math

import numpy as np

from planner.frames import R_world_tool, psi_from_attachments, tool_y_axis

#: below this horizontal attachment distance [m] the parabola in a vertical plane is undefined
MIN_HORIZONTAL = 1e-3
#: below this half-width w = a·D of the slope interval, M_w uses its Taylor series (no cancellation)
_W_SERIES = 2e-3
#: smallest w used for the taut rope's interaction matrix, so that J stays finite (J ~ 1/w)
_W_TAUT = 1e-6


def _f(u: float) -> float:
    return math.sqrt(1.0 + u * u)


def _asinhc(x: float) -> float:
    """asinh(x)/x, 1 at x = 0."""
    return 1.0 - x * x / 6.0 if abs(x) < 1e-8 else math.asinh(x) / x


def mean_slope_density(p: float, q: float) -> float:
    """M(p, q): the mean of √(1+u²) over u between q and p (either order). Dimensionless, ≥ 1.

    (F(p) - F(q))/(p - q) with F(u) = (u√(1+u²) + asinh u)/2, rearranged so that nothing cancels:
    for p, q of opposite sign both differences are sums of same-sign terms; for the same sign,
    p f(p) - q f(q) = (p-q)(p+q)(1+p²+q²)/(p f(p) + q f(q)) and asinh p - asinh q = asinh(p f(q) - q f(p))
    with p f(q) - q f(p) = (p-q)(p+q)/(p f(q) + q f(p)).
    """
    h = p - q
    if h == 0.0:
        return _f(p)
    fp, fq = _f(p), _f(q)
    if p * q > 0.0:
        t1 = (p + q) * (1.0 + p * p + q * q) / (p * fp + q * fq)
        ratio = (p + q) / (p * fq + q * fp)
        t2 = ratio * _asinhc(h * ratio)
    else:
        t1 = (p * fp - q * fq) / h
        t2 = (math.asinh(p) - math.asinh(q)) / h
    return 0.5 * (t1 + t2)


def arc_length(a: float, b: float, y2: float) -> float:
    """Length [m] of z = a y² + b y (frame P, a [1/m], b [-]) between y = y2 [m] and y = 0."""
    return abs(y2) * mean_slope_density(b, 2.0 * a * y2 + b)


def _mean_and_derivatives(w: float, k: float) -> tuple[float, float, float]:
    """M, ∂M/∂w, ∂M/∂k for the slope interval [-k - w, -k + w] (w ≥ 0)."""
    p, q = w - k, -w - k
    mean = mean_slope_density(p, q)
    fp, fq = _f(p), _f(q)
    m_k = 2.0 * k / (fp + fq)
    if w < _W_SERIES:
        # ½(f(m+w)+f(m-w)) - M = f''(m) w²/3 + f''''(m) w⁴/30 + O(w⁶); f = √(1+u²), m = -k
        s = 1.0 + k * k
        f2 = s ** -1.5
        f4 = (12.0 * k * k - 3.0) * s ** -3.5
        m_w = w * f2 / 3.0 + w ** 3 * f4 / 30.0
    else:
        m_w = (0.5 * (fp + fq) - mean) / w
    return mean, m_w, m_k


def _solve_w(D: float, k: float, L: float) -> float:
    """The root w ≥ 0 of D·M(w; k) = L; 0 when the chord D√(1+k²) ≥ L (taut)."""
    target = L / D
    excess = target - _f(k)  # M(0; k) = √(1+k²): the straight chord
    if excess <= 0.0:
        return 0.0
    # M ≈ √(1+k²) + f''(m) w²/6 near taut; M ≈ w/2 + O(log w) for large w: start from the larger
    w = max(math.sqrt(6.0 * excess * (1.0 + k * k) ** 1.5), 2.0 * excess)
    for _ in range(100):
        mean, m_w, _ = _mean_and_derivatives(w, k)
        g = mean - target
        if m_w <= 0.0:
            w *= 2.0
            continue
        # M is increasing and convex in w: Newton converges monotonically from the right of the
        # root; halving guards the first step from the left against crossing zero.
        w_new = max(w - g / m_w, 0.5 * w)
        if abs(w_new - w) <= 1e-13 * w or abs(g) <= 4e-16 * target:
            return w_new
        w = w_new
    raise ArithmeticError(f"rope length condition did not converge (D={D}, k={k}, L={L})")


def _check_inputs(D: float, L: float) -> None:
    if not (L > 0.0 and math.isfinite(L)):
        raise ValueError(f"rope length must be positive and finite, got {L!r}")
    if not (D >= MIN_HORIZONTAL and math.isfinite(D)):
        raise ValueError(
            f"attachment points {D:.4g} m apart horizontally: the rope's plane is undefined "
            f"(need at least {MIN_HORIZONTAL} m)"
        )


def shape_in_plane(D: float, z2: float, L: float) -> tuple[float, float]:
    """(a [1/m], b [-]) of the rope of length L [m] from A1 to A2 = (y=-D, z=z2) in frame P.

    A taut rope (chord ≥ L) gives the straight line a = 0, b = -z2/D.
    """
    _check_inputs(D, L)
    k = z2 / D
    w = _solve_w(D, k, L)
    return w / D, w - k


def shape_from_attachments(a1: np.ndarray, a2: np.ndarray, L: float) -> tuple[float, float, float]:
    """The exact model s(r) = (a [1/m], b [-], ψ [rad]) from the attachment points (world, m)."""
    r = np.asarray(a2, float) - np.asarray(a1, float)
    D = math.hypot(r[0], r[1])
    a, b = shape_in_plane(D, float(r[2]), L)
    return a, b, float(psi_from_attachments(a1, a2))


def relative_from_shape(a: float, b: float, psi: float, L: float) -> np.ndarray:
    """The inverse model: r = A2 - A1 (world, m) for the shape (a ≥ 0, b, ψ) of a rope of length L.

    A2 sits at y = -D in frame P where the arc from A1 reaches L; S(D) = ∫_{-D}^0 √(1+(2ay+b)²) dy
    grows with slope √(1+c_2²) ≥ 1, so D ∈ (0, L] is found by safeguarded Newton. Then z2 = aD² - bD.
    """
    if not (a >= 0.0 and math.isfinite(a) and math.isfinite(b) and math.isfinite(psi)):
        raise ValueError(f"shape must be finite with a >= 0, got a={a!r}, b={b!r}, psi={psi!r}")
    if not (L > 0.0 and math.isfinite(L)):
        raise ValueError(f"rope length must be positive and finite, got {L!r}")
    lo, hi = 0.0, L  # S(D) ≥ D, so S(L) ≥ L
    D = L / _f(b)  # the answer for a = 0
    for _ in range(100):
        g = arc_length(a, b, -D) - L
        if abs(g) <= 4e-16 * L:
            break
        if g > 0.0:
            hi = D
        else:
            lo = D
        D_new = D - g / _f(b - 2.0 * a * D)
        if not lo <= D_new <= hi:
            D_new = 0.5 * (lo + hi)  # Newton left the bracket: bisect
        if abs(D_new - D) <= 1e-15 * L:
            D = D_new
            break
        D = D_new
    else:
        raise ArithmeticError(f"inverse rope model did not converge (a={a}, b={b}, L={L})")
    z2 = a * D * D - b * D
    return -D * tool_y_axis(psi) + np.array([0.0, 0.0, z2])


def _jacobian_tool(D: float, z2: float, L: float) -> np.ndarray:
    """∂(a, b, ψ)/∂(ξ, η, ζ): r in tool axes (x_T, y_T, z), at r_T = (0, -D, z2)."""
    _check_inputs(D, L)
    k = z2 / D
    w = max(_solve_w(D, k, L), _W_TAUT)
    mean, m_w, m_k = _mean_and_derivatives(w, k)
    w_D = -(mean - k * m_k) / (D * m_w)
    w_z = -m_k / (D * m_w)
    a_D = w_D / D - w / (D * D)
    a_z = w_z / D
    b_D = w_D + k / D
    b_z = w_z - 1.0 / D
    # dD = -dη (A2 lies at -D along y_T); dψ = dξ / D
    return np.array([
        [0.0, -a_D, a_z],
        [0.0, -b_D, b_z],
        [1.0 / D, 0.0, 0.0],
    ])


def interaction_matrix(a1: np.ndarray, a2: np.ndarray, L: float) -> np.ndarray:
    """J = ∂(a, b, ψ)/∂r (3×3), r = A2 - A1 in world coordinates (m); rows in 1/m², 1/m, rad/m.

    For a taut rope J is evaluated at the minimum sag w = a·D = 1e-6, so it is large but finite.
    """
    r = np.asarray(a2, float) - np.asarray(a1, float)
    D = math.hypot(r[0], r[1])
    psi = float(psi_from_attachments(a1, a2))
    return _jacobian_tool(D, float(r[2]), L) @ R_world_tool(psi).T


def interaction_matrix_at_shape(a: float, b: float, psi: float, L: float) -> np.ndarray:
    """J at the configuration that has shape (a, b, ψ) (via `relative_from_shape`)."""
    r = relative_from_shape(a, b, psi, L)
    return interaction_matrix(np.zeros(3), r, L)
