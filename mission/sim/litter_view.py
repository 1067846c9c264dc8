"""What robot 1's camera would report of the floating litter, without rendering (the fast simulation).

The field's detector (perception/litter.py) finds the red blobs that are not rope in robot 1's RGB-D
frames and puts each on the water (its depth, or the camera ray meeting z = 0). This model gives the
litter tracker (mission/litter_tracker.py) the same kind of `LitterObservation`s straight from the
truth, at a fraction of the cost of rendering 320x240 frames:

Seen
    A piece (its centre on the water, world W) is seen by robot 1's camera at T_world_camera (the
    configured mount `perception.camera`, the robot's TRUE pose: what the camera really looks at) when
      - it is in front of the camera, 0 < z_c, and within `max_range` [m] of it;
      - its projection u = K x_c / z_c falls inside the image (pinhole K of the simulated camera, the
        field's field of view at the scenario's image size: mission.sim.camera_feed);
      - it is not hidden under the rope: the ray from the camera to it passes no closer than the
        piece's radius to the rope (the catenary's points) in front of it;
      - it is not on the hooks (a caught piece hangs with the rope, the detector classifies it as rope);
      - the detector does not miss it: probability `detect_prob` per frame.

Where
    The located position is the truth plus Gaussian noise of 1-σ  σ(r) = sigma_base + sigma_per_m · r
    per horizontal axis (r the camera's distance to it): the camera ray meeting the water plane
    spreads with the range (attitude and pixel errors), and the robot's position error moves it as a
    whole, so the GPS error of robot 1 is added too (the estimate uses the pose robot 1 believes).
    The reported covariance is σ(r)² I + the GPS error's stated variance.

Pure except for the random generator it is given (no clock, no I/O).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from planner.declare import setting


@dataclass(frozen=True)
class LitterViewSettings:
    """The fast simulation's litter detector (`simulation.litter_view`)."""

    rate_hz: float = setting(10.0, "detections per second (a stride of robot 1's frames)", unit="Hz", min=0.1,
                             max=120.0)
    max_range: float = setting(6.0, "farthest a piece is detected from the camera", unit="m", min=0.1, max=100.0)
    detect_prob: float = setting(0.9, "probability that a visible piece is detected in one frame", min=0.0, max=1.0)
    sigma_base: float = setting(0.03, "1-σ of a located piece at the camera, per horizontal axis", unit="m",
                                min=0.0, min_exclusive=True, max=10.0)
    sigma_per_m: float = setting(0.02, "growth of that 1-σ per metre of range", min=0.0, max=10.0)


@dataclass(frozen=True)
class Sighting:
    """One piece seen (index into the pieces given), its located xy (2,) [m, W] and covariance (2,2) [m²]."""

    piece: int
    xy: np.ndarray
    cov: np.ndarray
    range_m: float


def _hidden_by_rope(cam: np.ndarray, target: np.ndarray, rope: np.ndarray, radius: float) -> bool:
    """True when the segment camera -> target passes within `radius` [m] of a rope point before the target."""
    d = target - cam
    length2 = float(d @ d)
    if length2 <= 0.0:
        return False
    s = (rope - cam) @ d / length2                    # where each rope point projects on the ray (0..1)
    front = (s > 0.0) & (s < 1.0)
    if not np.any(front):
        return False
    closest = cam + s[front, None] * d
    return bool(np.min(np.linalg.norm(rope[front] - closest, axis=1)) < radius)


class LitterView:
    """Robot 1's camera as a litter detector: `sightings(...)` per frame (see the module doc).

    `T_body_camera` (4,4): the camera mount; `K` (3,3) [px], `width`, `height` [px]: the image;
    `radius` [m]: the pieces' radius (the simulated litter's)."""

    def __init__(self, settings: LitterViewSettings, T_body_camera: np.ndarray, K: np.ndarray, width: int,
                 height: int, radius: float):
        self.settings = settings
        self.T_body_camera = np.asarray(T_body_camera, float)
        self.K = np.asarray(K, float)
        self.width, self.height = int(width), int(height)
        self.radius = float(radius)

    def camera_pose(self, position: np.ndarray, yaw: float) -> np.ndarray:
        """T_world_camera from robot 1's position [m, W] and yaw [rad] (the body level, as in perception)."""
        c, s = math.cos(yaw), math.sin(yaw)
        T = np.eye(4)
        T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        T[:3, 3] = np.asarray(position, float)
        return T @ self.T_body_camera

    def visible(self, T_world_camera: np.ndarray, p: np.ndarray, rope: np.ndarray) -> tuple[bool, float]:
        """(seen, range [m]) of a piece at `p` [m, W] from the camera at T_world_camera, the rope (N,3) in the way."""
        R, cam = T_world_camera[:3, :3], T_world_camera[:3, 3]
        x_c = R.T @ (np.asarray(p, float) - cam)
        rng = float(np.linalg.norm(x_c))
        if x_c[2] <= 1e-6 or rng > self.settings.max_range:
            return False, rng
        u = self.K @ (x_c / x_c[2])
        if not (0.0 <= u[0] < self.width and 0.0 <= u[1] < self.height):
            return False, rng
        if _hidden_by_rope(cam, np.asarray(p, float), np.asarray(rope, float), self.radius):
            return False, rng
        return True, rng

    def sightings(self, T_world_camera: np.ndarray, pieces: Sequence[np.ndarray], caught: Sequence[bool],
                  rope: np.ndarray, position_error: np.ndarray, position_sigma: float,
                  rng: np.random.Generator) -> list[Sighting]:
        """The pieces robot 1's detector reports in one frame. `position_error` (3,) [m]: robot 1's GPS
        error (the located piece moves with it); `position_sigma` [m]: that error's stated 1-σ."""
        s = self.settings
        out = []
        for i, (p, on_hook) in enumerate(zip(pieces, caught)):
            if on_hook:
                continue
            seen, r = self.visible(T_world_camera, p, rope)
            if not seen or rng.uniform() >= s.detect_prob:
                continue
            sigma = s.sigma_base + s.sigma_per_m * r
            xy = np.asarray(p, float)[:2] + np.asarray(position_error, float)[:2] + sigma * rng.standard_normal(2)
            cov = (sigma * sigma + position_sigma * position_sigma) * np.eye(2)
            out.append(Sighting(i, xy, cov, r))
        return out


__all__ = ["LitterView", "LitterViewSettings", "Sighting"]
