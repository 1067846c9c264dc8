"""Floating litter: drift under the robots' downwash, the wind and the current; capture by the hooks.

World frame W (x north, y west, z up), water surface z = 0, SI units.

Downwash (one robot at horizontal position q_i and height h_i above the water)
    The rotors blow a round jet of induced velocity v_h = √(T / (2 ρ A)) (hover: T ≈ weight). The jet
    widens linearly with the distance travelled, radius σ(h) = r_0 + s·h, and its centre-line speed
    falls as U(h) = v_h · r_0 / σ(h) (momentum flux conserved across a widening jet, finite at h = 0).
    At the water it turns into a radial wall jet. The surface air velocity at horizontal distance
    r = |p - q_i| from the point below the robot is modelled as

        u_i(p) = U(h_i) · ρ · exp((1 - ρ²) / 2) · e_r,      ρ = r / σ(h_i),  e_r = (p - q_i) / r

    zero at the stagnation point straight below (r = 0), the full U at r = σ, and decaying like a
    Gaussian beyond: the push falls off with horizontal distance and with height, as required.

Drift (first-order, the litter's own inertia and water drag lumped into one relaxation time τ)
    dv/dt = (v_target - v) / τ,     v_target = c + k_dw Σ_i u_i(p) + k_w w_xy

    with c = c(p, t) the surface current where the item floats (`mission.sim.disturbances.Current`:
    uniform, or a river's profile across the channel, plus eddies), w the wind (its horizontal part)
    and k_dw, k_w the fractions of the air speed that a floating object takes on (a leeway factor of
    a few percent).

Release: an item not yet `released` stays where it is (`simulation.litter.release: start` holds it
until the plan starts, so that the scenario's position is where it floats at t = 0).

On grass (`floating` false) the item does not drift.

Capture
    The hook segment is the middle L_hook of the rope (arc length L/2 ± L_hook/2). Its points at or
    below the contact height h_c are in the water. The litter is caught when its centre comes within
    radius + hook_reach (horizontally) of that wet part of the hook segment. From then on it moves with
    the rope's middle point (it is lifted with the rope).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission.sim.disturbances import Current
from mission.sim.settings import CaptureSettings, CurrentSettings, DownwashSettings, LitterSettings


def downwash_velocity(p: np.ndarray, robot_positions: np.ndarray, s: DownwashSettings) -> np.ndarray:
    """Horizontal surface air velocity [m/s, W] at `p` (use x, y) from robots at `robot_positions` (K,3)."""
    p = np.asarray(p, float)
    out = np.zeros(3)
    for q in np.atleast_2d(np.asarray(robot_positions, float)):
        h = max(float(q[2]), 0.0)
        sigma = s.core_radius + s.spread * h
        u_axis = s.induced_velocity * s.core_radius / sigma
        delta = p[:2] - q[:2]
        r = float(np.hypot(*delta))
        if r < 1e-9:
            continue                                # stagnation point: no horizontal push
        rho = r / sigma
        out[:2] += u_axis * rho * np.exp(0.5 * (1.0 - rho * rho)) * delta / r
    return out


def polyline_at_arclength(points: np.ndarray, s_values: np.ndarray) -> np.ndarray:
    """Points (M,3) at arc lengths `s_values` [m] along the polyline `points` (N,3), linear in between."""
    points = np.asarray(points, float)
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    s_values = np.clip(np.asarray(s_values, float), 0.0, s[-1])
    return np.stack([np.interp(s_values, s, points[:, k]) for k in range(3)], axis=-1)


def hook_segment(rope_points: np.ndarray, hook_length: float, n: int = 16) -> np.ndarray:
    """The middle `hook_length` [m] of the rope polyline (A1 -> A2), resampled at `n` points (n,3)."""
    seg = np.linalg.norm(np.diff(np.asarray(rope_points, float), axis=0), axis=1)
    half = 0.5 * float(np.sum(seg))
    return polyline_at_arclength(rope_points, np.linspace(half - hook_length / 2, half + hook_length / 2, n))


def wet_pieces(polyline: np.ndarray, contact_height: float) -> np.ndarray:
    """The pieces (K,2,3) of a polyline at or below z = `contact_height`, clipped exactly."""
    p, q = polyline[:-1], polyline[1:]
    zp, zq = p[:, 2] - contact_height, q[:, 2] - contact_height
    keep = (zp <= 0) | (zq <= 0)
    p, q, zp, zq = p[keep], q[keep], zp[keep], zq[keep]
    cross = (zp > 0) != (zq > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(cross, zp / (zp - zq), 0.0)[:, None]
    x = p + t * (q - p)                                  # the crossing of z = contact_height
    start = np.where((cross & (zp > 0))[:, None], x, p)
    end = np.where((cross & (zq > 0))[:, None], x, q)
    return np.stack([start, end], axis=1)


def distance_xy_to_pieces(point: np.ndarray, pieces: np.ndarray) -> float:
    """Smallest horizontal distance [m] from `point` to the segments `pieces` (K,2,3); inf when K = 0."""
    pieces = np.asarray(pieces, float).reshape(-1, 2, 3)
    if len(pieces) == 0:
        return float("inf")
    c = np.asarray(point, float)[:2]
    a, b = pieces[:, 0, :2], pieces[:, 1, :2]
    ab = b - a
    denom = np.einsum("ij,ij->i", ab, ab)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(denom > 1e-18, np.einsum("ij,ij->i", c - a, ab) / denom, 0.0)
    t = np.clip(t, 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - c, axis=1)))


@dataclass
class LitterState:
    position: np.ndarray
    velocity: np.ndarray
    captured: bool = False
    captured_at: float | None = None


class Litter:
    """One floating litter item: `step` it with the robots, the wind and the rope shape."""

    def __init__(self, position: np.ndarray, litter: LitterSettings, downwash: DownwashSettings,
                 capture: CaptureSettings, current: Current | CurrentSettings | np.ndarray, hook_length: float,
                 floating: bool = True, released: bool = True):
        p = np.asarray(position, float).copy()
        p[2] = 0.0                                   # floating
        self.state = LitterState(p, np.zeros(3))
        self.litter, self.downwash, self.capture = litter, downwash, capture
        if isinstance(current, CurrentSettings):
            current = Current(current)
        elif not isinstance(current, Current):       # a vector: a uniform current
            current = Current(CurrentSettings(velocity=np.array([current[0], current[1], 0.0], float)))
        self.current = current                       # shared by every item of a world (one water)
        self.released = bool(released)
        self.hook_length = float(hook_length)
        self.floating = bool(floating)               # False: on grass, it does not drift
        self.min_distance = np.inf                   # closest approach of the wet hook [m]

    def target_velocity(self, robot_positions: np.ndarray, wind: np.ndarray) -> np.ndarray:
        w = np.asarray(wind, float)
        v = self.current.velocity(self.state.position) + self.downwash.drift_factor * downwash_velocity(self.state.position, robot_positions, self.downwash)
        v[:2] += self.litter.wind_factor * w[:2]
        return v

    def step(self, t: float, dt: float, robot_positions: np.ndarray, wind: np.ndarray, rope_points: np.ndarray,
             hook: np.ndarray | None = None) -> bool:
        """Advance by `dt` [s] to time `t + dt`; returns True at the step where it is caught.

        `rope_points` (N,3) run from A1 to A2; `hook` is the rope's middle point (default: the middle
        of the polyline by arc length), where a caught item hangs.
        """
        st = self.state
        if st.captured:
            st.position = (np.array(hook, float) if hook is not None
                           else polyline_at_arclength(rope_points, [_half_length(rope_points)])[0])
            st.velocity = np.zeros(3)
            return False
        # Exact update of the first-order drift for a forcing held over the step.
        target = (self.target_velocity(robot_positions, wind) if self.floating and self.released
                  else np.zeros(3))
        alpha = np.exp(-dt / self.litter.relaxation_time)
        v_new = target + (st.velocity - target) * alpha
        # Position: integral of v over the step (exact for the held target).
        st.position = st.position + target * dt + (st.velocity - target) * self.litter.relaxation_time * (1.0 - alpha)
        st.position[2] = 0.0
        st.velocity = v_new
        reach = self.litter.radius + self.capture.hook_reach
        middle = rope_points[len(rope_points) // 2]
        if np.hypot(*(middle[:2] - st.position[:2])) > self.hook_length + reach + 0.5:
            # The hooks are far away: skip the exact test (the closest approach is only tracked nearby).
            return False
        wet = wet_pieces(hook_segment(rope_points, self.hook_length), self.capture.contact_height)
        dist = distance_xy_to_pieces(st.position, wet)
        self.min_distance = min(self.min_distance, dist)
        if dist <= reach:
            st.captured, st.captured_at = True, t + dt
            return True
        return False


def _half_length(points: np.ndarray) -> float:
    return 0.5 * float(np.sum(np.linalg.norm(np.diff(np.asarray(points, float), axis=0), axis=1)))
