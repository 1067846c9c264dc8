"""The exact catenary: a uniform rope of length L [m] and mass m [kg] hanging between two points.

The planner models the rope as a parabola (planner/rope.py); the real rope is a catenary. The
simulation and the synthetic camera use this module, so the model error of the parabola is real
in everything we test.

In the vertical plane through the two ends, with x the horizontal coordinate from end 1 towards
end 2 (0 ≤ x ≤ h, h the horizontal distance) and z up, relative to end 1:

    z(x) = c·(cosh((x - x0)/c) - cosh(x0/c)),     c = H / w   [m]

w = m g / L is the weight per metre [N/m], H the horizontal tension [N] (the same everywhere), x0
the (possibly virtual) lowest point. With v the height of end 2 above end 1, the length condition
√(L² - v²) = 2c·sinh(h / 2c) fixes c: with ξ = h / 2c, sinh(ξ)/ξ = √(L² - v²)/h, solved by Newton.
Then x0 = h/2 - c·atanh(v / L). Arc length from the vertex: s(x) = c·sinh((x - x0)/c).

Force of the rope on each end (world frame, N), along the tangent into the rope:
    F1 = H·(e_h + z'(0)·e_z),   F2 = H·(-e_h - z'(h)·e_z),   z'(x) = sinh((x - x0)/c),
with e_h the horizontal unit vector from end 1 to end 2; F1 + F2 = -m g e_z (the rope's weight).

A rope whose chord reaches its length is taut: the catenary degenerates (H → ∞). We then solve the
catenary of the slightly longer length chord·(1 + TAUT_SLACK), flag `taut`, and report `stretch`
(chord - L ≥ 0) so a caller can add its own elastic model. The hook tool's mass is not modelled.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

G = 9.81  # m/s²
#: relative slack used for a taut rope, so that forces stay finite (H ≈ w L / (sqrt(24 ε)) ≈ 10 w L)
TAUT_SLACK = 1e-3
_MIN_HORIZONTAL = 1e-6  # m: below this the ends are treated as vertically aligned


def _solve_xi(ratio: float) -> float:
    """ξ > 0 with sinh(ξ)/ξ = ratio (ratio > 1), by Newton from a good start."""
    if ratio < 1.0 + 1e-12:
        return 1e-6
    xi = math.sqrt(6.0 * (ratio - 1.0)) if ratio < 3.0 else math.log(2.0 * ratio) + math.log(math.log(2.0 * ratio))
    for _ in range(60):
        f = math.sinh(xi) / xi - ratio
        df = (xi * math.cosh(xi) - math.sinh(xi)) / (xi * xi)
        step = f / df
        xi = max(xi - step, 0.5 * xi)  # never cross zero
        if abs(step) < 1e-14 * max(1.0, xi):
            break
    return xi


@dataclass(frozen=True)
class Catenary:
    """A catenary between `p1` and `p2` (world, m). Build it with `Catenary.between`."""

    p1: np.ndarray
    p2: np.ndarray
    length: float  # L [m], the rope's length
    mass: float  # m [kg]
    c: float  # catenary parameter H / w [m]
    x0: float  # horizontal position of the lowest point from end 1 [m] (may lie outside [0, h])
    h: float  # horizontal distance between the ends [m]
    e_h: np.ndarray  # horizontal unit vector from end 1 to end 2
    taut: bool  # the chord reached the length (see module docstring)
    stretch: float  # chord - L [m] when taut, else 0

    @staticmethod
    def between(p1, p2, length: float, mass: float = 0.25) -> "Catenary":
        p1, p2 = np.asarray(p1, dtype=float).reshape(3), np.asarray(p2, dtype=float).reshape(3)
        if not (length > 0 and mass > 0):
            raise ValueError(f"catenary needs length > 0 and mass > 0, got length={length}, mass={mass}")
        delta = p2 - p1
        h = float(math.hypot(delta[0], delta[1]))
        v = float(delta[2])
        e_h = delta[:2] / h if h > _MIN_HORIZONTAL else np.array([1.0, 0.0])
        h = max(h, _MIN_HORIZONTAL)
        chord = math.hypot(h, v)
        taut = chord >= length * (1.0 - TAUT_SLACK)
        eff_length = chord * (1.0 + TAUT_SLACK) if taut else length
        xi = _solve_xi(math.sqrt(eff_length**2 - v**2) / h)
        c = h / (2.0 * xi)
        x0 = h / 2.0 - c * math.atanh(v / eff_length)
        return Catenary(p1, p2, float(length), float(mass), c, x0, h, np.array([e_h[0], e_h[1], 0.0]),
                        taut, max(chord - length, 0.0))

    # -- geometry ----------------------------------------------------------------------------------
    @property
    def horizontal_tension(self) -> float:
        """H [N], the horizontal component of the tension (the same along the rope)."""
        return self.mass * G / self.length * self.c

    def _s_range(self) -> tuple[float, float]:
        return self.c * math.sinh(-self.x0 / self.c), self.c * math.sinh((self.h - self.x0) / self.c)

    def points_at(self, fraction) -> np.ndarray:
        """World points at arc-length fractions in [0, 1] from end 1 (0) to end 2 (1): shape (..., 3)."""
        f = np.asarray(fraction, dtype=float)
        s0, s1 = self._s_range()
        s = s0 + f * (s1 - s0)
        x = self.x0 + self.c * np.arcsinh(s / self.c)
        z = self.c * (np.cosh((x - self.x0) / self.c) - math.cosh(self.x0 / self.c))
        return self.p1 + x[..., None] * self.e_h + z[..., None] * np.array([0.0, 0.0, 1.0])

    def points(self, n: int = 50) -> np.ndarray:
        """n world points equally spaced in arc length, from end 1 to end 2: shape (n, 3)."""
        return self.points_at(np.linspace(0.0, 1.0, n))

    @property
    def middle(self) -> np.ndarray:
        """The rope's middle point (where the hook tool is), world."""
        return self.points_at(0.5)

    @property
    def lowest_point(self) -> np.ndarray:
        """The lowest point of the rope, world (an end when the vertex is virtual)."""
        x = min(max(self.x0, 0.0), self.h)
        z = self.c * (math.cosh((x - self.x0) / self.c) - math.cosh(self.x0 / self.c))
        return self.p1 + x * self.e_h + np.array([0.0, 0.0, z])

    # -- forces ------------------------------------------------------------------------------------
    def end_forces(self) -> tuple[np.ndarray, np.ndarray]:
        """(F1, F2): the force [N] the rope exerts on end 1 and on end 2, world frame."""
        H = self.horizontal_tension
        slope1 = math.sinh(-self.x0 / self.c)
        slope2 = math.sinh((self.h - self.x0) / self.c)
        e_z = np.array([0.0, 0.0, 1.0])
        return H * (self.e_h + slope1 * e_z), H * (-self.e_h - slope2 * e_z)
