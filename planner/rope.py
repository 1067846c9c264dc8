"""The parabola model of the rope (DESIGN.md §3): geometry, forces and the separation limits.

The rope of length L [m] and mass m [kg] hangs in the vertical plane y_T z_T of the tool frame T
(origin at the hook, the rope's middle) as the parabola z = a y² on y ∈ [-d/2, d/2]; d [m] is the
horizontal separation of the two attachment points, a [1/m] the curvature. Everything is a
function of one number, the end slope **u = a·d** (dimensionless), because the length condition
fixes the other one:

    F(u)  = u √(1+u²) + asinh u                      (F' = 2√(1+u²), F(u) ≈ 2u for small u)
    g(a, d) = F(a d) / (2a)                           arc length [m]   (the paper omits the 1/(2a))
    d(u)  = 2 u L / F(u)          a(u) = F(u) / (2L)  separation [m] and curvature [1/m] at length L
    sag   = a d² / 4 = u d / 4                        height of the ends above the hook [m]
    t(u)  = m g √(1+u²) / (2u)                        tension at each end [N]
    H(u)  = m g / (2u)                                its horizontal share [N]; the vertical share is m g / 2

u → 0 is the taut rope (d → L, t → ∞), u → ∞ the rope hanging double (d → 0, sag → L/2).
d, sag and t are monotone in u (d and t decrease, a and sag increase), which is what makes the
planner's problem one-dimensional and its bounds simple.

Hook width: the middle piece of arc length L_hook (where the hooks hang) spans d_hook with
2 a L_hook = F(a d_hook), i.e. v = a d_hook = F⁻¹(F(u) L_hook / L); the unused width is
f_gr = L_hook - d_hook ≥ 0.

Separation limits (per time step, from the operator's limits):
    d_max^h: the robots' CoM is sag + z_att above the hook at height z_hook, so
             z_hook + sag(d) + z_att ≥ h_min  ⇔  d ≤ d_max^h   (sag decreases with d)
    d_max^t: a robot of mass M holds the rope's horizontal pull by rolling:
             tan φ = H / ((M + m/2) g) ≤ tan φ_max  ⇔  u ≥ m / (2 (M + m/2) tan φ_max)  ⇔  d ≤ d(u_min)

All functions are vectorised over numpy arrays (typically one value per time step) and pure.
"""
from __future__ import annotations

import numpy as np

from planner.catenary import G

ArrayLike = np.ndarray | float

#: u below this is treated as the taut limit (d = L); keeps 1/u finite.
U_TAUT = 1e-9
_SMALL_U = 1e-4  # series expansions below this u avoid cancellation


# --------------------------------------------------------------------------------------------------
# The length function F and its inverse
# --------------------------------------------------------------------------------------------------
def arc_function(u: ArrayLike) -> np.ndarray:
    """F(u) = u √(1+u²) + asinh u (dimensionless); the arc length of z = a y² over [-d/2, d/2] is F(a d)/(2a)."""
    u = np.asarray(u, dtype=float)
    return u * np.sqrt(1.0 + u * u) + np.arcsinh(u)


def arc_function_inverse(c: ArrayLike) -> np.ndarray:
    """v ≥ 0 with F(v) = c (c ≥ 0), by Newton's method.

    F is increasing and convex on v ≥ 0 and F(v) ≥ max(2v, v²), so v0 = min(c/2, √c) lies at or
    above the root and Newton's iterates then decrease monotonically to it (quadratic convergence).
    """
    c = np.maximum(np.asarray(c, dtype=float), 0.0)
    v = np.minimum(0.5 * c, np.sqrt(c))
    for _ in range(60):
        s = np.sqrt(1.0 + v * v)
        step = (v * s + np.arcsinh(v) - c) / (2.0 * s)
        v = v - step
        if np.all(np.abs(step) <= 1e-15 * np.maximum(v, 1.0)):
            break
    return np.maximum(v, 0.0)


# --------------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------------
def arc_length(a: ArrayLike, d: ArrayLike) -> np.ndarray:
    """Arc length g(a, d) [m] of z = a y² over y ∈ [-d/2, d/2] (a [1/m] ≥ 0, d [m] ≥ 0)."""
    a = np.asarray(a, dtype=float)
    d = np.asarray(d, dtype=float)
    u = a * d
    safe_a = np.where(a * d > _SMALL_U, a, 1.0)
    # small u: F(u)/(2a) = d·F(u)/(2u) ≈ d (1 + u²/6)
    return np.where(u > _SMALL_U, arc_function(u) / (2.0 * safe_a), d * (1.0 + u * u / 6.0))


def _f_over_u(u: np.ndarray) -> np.ndarray:
    """F(u)/u, with its series 2 + u²/3 near 0."""
    safe = np.where(u > _SMALL_U, u, 1.0)
    return np.where(u > _SMALL_U, arc_function(safe) / safe, 2.0 + u * u / 3.0)


def separation_from_u(u: ArrayLike, length: float) -> np.ndarray:
    """Separation d(u) = 2uL/F(u) [m] of a rope of length L [m] with end slope u (→ L as u → 0)."""
    return 2.0 * length / _f_over_u(np.asarray(u, dtype=float))


def separation_from_u_derivative(u: ArrayLike, length: float) -> np.ndarray:
    """dd/du [m] = 2L (F - u F') / F²  (negative: a steeper rope spans less)."""
    u = np.asarray(u, dtype=float)
    f = arc_function(u)
    fp = 2.0 * np.sqrt(1.0 + u * u)
    # F - u F' = asinh u - u √(1+u²) ≈ -2u³/3 for small u: use the series there
    num = np.where(u > 1e-3, f - u * fp, -2.0 * u ** 3 / 3.0)
    safe_f = np.where(u > 1e-3, f, 1.0)
    return np.where(u > 1e-3, 2.0 * length * num / (safe_f * safe_f), -length * u / 3.0)


def curvature_from_u(u: ArrayLike, length: float) -> np.ndarray:
    """Curvature a(u) = F(u)/(2L) [1/m] of a rope of length L with end slope u."""
    return arc_function(u) / (2.0 * length)


def curvature_from_u_derivative(u: ArrayLike, length: float) -> np.ndarray:
    """da/du = √(1+u²)/L [1/m]."""
    u = np.asarray(u, dtype=float)
    return np.sqrt(1.0 + u * u) / length


def u_from_separation(d: ArrayLike, length: float) -> np.ndarray:
    """End slope u ≥ 0 of the rope of length L [m] spanning d [m] (0 < d ≤ L); inverse of `separation_from_u`.

    Solves F(u)/u = 2L/d. F(u)/u increases from 2 (u = 0) to ∞; bisection on log u bracketed by
    [0, 2L/d] (F(u)/u ≥ u) followed by Newton steps, vectorised. d ≥ L gives 0 (taut).
    """
    d = np.asarray(d, dtype=float)
    if np.any(d <= 0):
        raise ValueError("separation must be positive")
    target = 2.0 * length / np.minimum(d, length)
    lo = np.zeros_like(target)
    hi = np.maximum(target, 1.0)
    for _ in range(40):  # bisection to a few 1e-12 relative, then Newton finishes
        mid = 0.5 * (lo + hi)
        above = _f_over_u(mid) > target
        hi = np.where(above, mid, hi)
        lo = np.where(above, lo, mid)
    u = 0.5 * (lo + hi)
    for _ in range(3):
        # d/du (F/u) = (u F' - F)/u²
        safe = np.where(u > 1e-3, u, 1.0)
        deriv = np.where(u > 1e-3, (safe * 2.0 * np.sqrt(1 + safe * safe) - arc_function(safe)) / safe ** 2, 2.0 * u / 3.0)
        step = np.where(deriv > 0, (_f_over_u(u) - target) / np.where(deriv > 0, deriv, 1.0), 0.0)
        u = np.clip(u - step, lo, hi)
    return np.where(d >= length, 0.0, u)


def sag(a: ArrayLike, d: ArrayLike) -> np.ndarray:
    """Height of the ends above the lowest point, a d²/4 [m]."""
    return np.asarray(a, dtype=float) * np.asarray(d, dtype=float) ** 2 / 4.0


def sag_from_u(u: ArrayLike, length: float) -> np.ndarray:
    """Sag u·d(u)/4 [m] of a rope of length L with end slope u (0 at u = 0, → L/2 as u → ∞)."""
    u = np.asarray(u, dtype=float)
    return u * separation_from_u(u, length) / 4.0


# --------------------------------------------------------------------------------------------------
# Forces
# --------------------------------------------------------------------------------------------------
def tension(u: ArrayLike, rope_mass: float, g: float = G) -> np.ndarray:
    """Tension at each end t = m g √(1+u²)/(2u) [N] (u = a·d > 0; rope mass m [kg])."""
    u = np.maximum(np.asarray(u, dtype=float), U_TAUT)
    return rope_mass * g * np.sqrt(1.0 + u * u) / (2.0 * u)


def tension_derivative(u: ArrayLike, rope_mass: float, g: float = G) -> np.ndarray:
    """dt/du = -m g / (2 u² √(1+u²)) [N]."""
    u = np.maximum(np.asarray(u, dtype=float), U_TAUT)
    return -rope_mass * g / (2.0 * u * u * np.sqrt(1.0 + u * u))


def horizontal_tension(u: ArrayLike, rope_mass: float, g: float = G) -> np.ndarray:
    """Horizontal pull H = m g / (2u) [N] of the rope on each robot."""
    u = np.maximum(np.asarray(u, dtype=float), U_TAUT)
    return rope_mass * g / (2.0 * u)


def required_roll(u: ArrayLike, rope_mass: float, robot_mass: float, g: float = G) -> np.ndarray:
    """Roll φ [rad] a robot of mass M [kg] needs to hold the pull: tan φ = H / ((M + m/2) g)."""
    return np.arctan(horizontal_tension(u, rope_mass, g) / ((robot_mass + 0.5 * rope_mass) * g))


# --------------------------------------------------------------------------------------------------
# Hook width
# --------------------------------------------------------------------------------------------------
def hook_width(a: ArrayLike, hook_length: float) -> np.ndarray:
    """Horizontal width d_hook [m] spanned by the middle piece of arc length L_hook [m] of z = a y².

    Solves 2 a L_hook = F(a d_hook); a → 0 gives d_hook → L_hook.
    """
    a = np.asarray(a, dtype=float)
    safe = np.where(a > 1e-12, a, 1.0)
    v = arc_function_inverse(2.0 * safe * hook_length)
    return np.where(a > 1e-12, v / safe, hook_length)


def unused_width(a: ArrayLike, hook_length: float) -> np.ndarray:
    """f_gr = L_hook - d_hook [m]: the hooks' length that does not cover width on the water."""
    return hook_length - hook_width(a, hook_length)


def hook_width_from_u(u: ArrayLike, length: float, hook_length: float) -> tuple[np.ndarray, np.ndarray]:
    """(d_hook, dd_hook/du) [m] for the rope of length L with end slope u.

    With v = F⁻¹(F(u) L_hook/L): d_hook = v/a = 2 L v / F(u), and v' = F'(u) L_hook / (L F'(v)).
    """
    u = np.maximum(np.asarray(u, dtype=float), U_TAUT)
    f = arc_function(u)
    ratio = hook_length / length
    v = arc_function_inverse(f * ratio)
    dv = np.sqrt(1.0 + u * u) / np.sqrt(1.0 + v * v) * ratio
    fp = 2.0 * np.sqrt(1.0 + u * u)
    dh = 2.0 * length * v / f
    ddh = 2.0 * length * (dv * f - v * fp) / (f * f)
    return dh, ddh


# --------------------------------------------------------------------------------------------------
# Separation limits
# --------------------------------------------------------------------------------------------------
def u_from_sag(s: ArrayLike, length: float) -> np.ndarray:
    """End slope u with sag(u) = s [m], 0 < s < L/2 (bisection on log u; sag is increasing in u)."""
    s = np.asarray(s, dtype=float)
    lo = np.full_like(s, -30.0)  # log u
    hi = np.full_like(s, 30.0)
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        above = sag_from_u(np.exp(mid), length) > s
        hi = np.where(above, mid, hi)
        lo = np.where(above, lo, mid)
    return np.exp(0.5 * (lo + hi))


def d_max_height(z_hook: ArrayLike, min_height: float, attach_offset: float, length: float) -> np.ndarray:
    """Largest separation d_max^h [m] keeping the robots' CoM at or above `min_height` [m].

    The CoM is at z_hook + sag(d) + z_att; sag decreases with d, so the limit is the d whose sag is
    s_req = h_min - z_hook - z_att. s_req ≤ 0: no limit (L); s_req ≥ L/2: no separation works (0).
    """
    z_hook = np.asarray(z_hook, dtype=float)
    s_req = min_height - z_hook - attach_offset
    free = s_req <= 0.0
    impossible = s_req >= 0.5 * length
    s = np.clip(s_req, 1e-9 * length, 0.5 * length * (1 - 1e-12))
    d = separation_from_u(u_from_sag(s, length), length)
    return np.where(free, length, np.where(impossible, 0.0, d))


def u_min_roll(max_roll: float, rope_mass: float, robot_mass: float) -> float:
    """Smallest end slope u for which the required roll stays ≤ φ_max [rad]: m / (2 (M + m/2) tan φ_max)."""
    return rope_mass / (2.0 * (robot_mass + 0.5 * rope_mass) * np.tan(max_roll))


def d_max_roll(max_roll: float, rope_mass: float, robot_mass: float, length: float) -> float:
    """Largest separation d_max^t [m] whose horizontal pull the robots hold within roll φ_max [rad]."""
    return float(separation_from_u(u_min_roll(max_roll, rope_mass, robot_mass), length))
