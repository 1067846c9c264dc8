"""The rope couples the two vehicles: the force it exerts on each attachment point, quasi-statically.

The rope (length L [m], mass m [kg]) is assumed to settle instantly into the catenary through the
two attachment points A1, A2 (world frame W, z up): its dynamics (swing, ~1 Hz) are much faster than
the slow sweeps flown here and are not modelled. `planner.catenary` gives the shape and the end
forces F1, F2 [N, W] (tangent to the rope, pulling each vehicle towards it; F1 + F2 = -m g e_z).

Taut rope: once the chord |A1 - A2| reaches L the catenary degenerates (H → ∞). The catenary module
then solves a 0.1 %-slack catenary (finite, continuous with the slack case) and reports the stretch
δ = |A1 - A2| - L ≥ 0. Here a stiff elastic term pulls the ends together along the chord,

    F1 += k δ e_12,   F2 -= k δ e_12,     e_12 = (A2 - A1) / |A2 - A1|

and each end force is bounded in magnitude by F_max (a real rope or its attachment would break or
slip; the simulation must not blow up). Attachment points: A_i = p_i - z_att·z_B,i with z_B the body
up axis (DESIGN.md §2).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission.sim.settings import RopeSimSettings
from planner.catenary import Catenary


@dataclass(frozen=True)
class RopeState:
    """The rope at one instant (world frame)."""
    f1: np.ndarray        # force on robot 1's attachment [N]
    f2: np.ndarray        # force on robot 2's attachment [N]
    points: np.ndarray    # (n,3) points equally spaced in arc length from A1 to A2 [m]
    taut: bool
    stretch: float        # chord - L when taut [m], else 0
    bounded: bool         # an end force hit F_max
    middle: np.ndarray    # the rope's middle point (half its length from either end: the hook) [m]

    @property
    def tension(self) -> tuple[float, float]:
        """|F1|, |F2| [N]: the tension at each end."""
        return float(np.linalg.norm(self.f1)), float(np.linalg.norm(self.f2))



def attachment_point(position: np.ndarray, body_up: np.ndarray, z_att: float) -> np.ndarray:
    """A = p - z_att·z_B [m, W]: the rope's attachment below the vehicle's centre of mass."""
    up = np.asarray(body_up, float)
    return np.asarray(position, float) - z_att * up / np.linalg.norm(up)


def _bound(f: np.ndarray, f_max: float) -> tuple[np.ndarray, bool]:
    n = float(np.linalg.norm(f))
    return (f * (f_max / n), True) if n > f_max else (f, False)


def rope_state(a1: np.ndarray, a2: np.ndarray, length: float, mass: float, settings: RopeSimSettings) -> RopeState:
    """Shape and end forces of the rope hanging between attachment points `a1`, `a2` [m, W]."""
    cat = Catenary.between(a1, a2, length, mass)
    f1, f2 = cat.end_forces()
    if cat.stretch > 0.0:
        chord = np.asarray(a2, float) - np.asarray(a1, float)
        e12 = chord / np.linalg.norm(chord)
        pull = settings.taut_stiffness * cat.stretch * e12
        f1, f2 = f1 + pull, f2 - pull
    f1, b1 = _bound(f1, settings.max_force)
    f2, b2 = _bound(f2, settings.max_force)
    return RopeState(f1, f2, cat.points(settings.segments), cat.taut, cat.stretch, b1 or b2, cat.middle)
