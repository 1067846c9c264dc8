"""Where RGB-D frames come from: the `Frame` every source yields, and its checks.

Sources: `perception.sources.synthetic` (the renderer of tests and simulation),
`perception.sources.recorded` (.npz files, DESIGN.md §8) and `perception.sources.realsense`
(an Intel RealSense D415/D435 through the optional `pyrealsense2`).

Frames (DESIGN.md §2): ``T_world_camera`` maps camera coordinates (OpenCV axes: x right, y down,
z forward; metres) to the world frame W (x north, y west, z up). ``a1``, ``a2`` are the rope's
attachment points on robot 1 and robot 2 in W. Depth ``depth[v, u]·depth_scale`` is the camera z
[m] of pixel (u, v) (0 = no measurement), aligned to the colour image.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class Frame:
    """One aligned RGB-D frame with the poses it was taken at."""

    rgb: np.ndarray  # (H, W, 3) uint8, RGB channel order
    depth: np.ndarray  # (H, W) uint16, depth units (0 = none)
    depth_scale: float  # metres per depth unit
    K: np.ndarray  # (3, 3) pinhole intrinsics [px]
    T_world_camera: np.ndarray  # (4, 4) camera -> world
    a1: np.ndarray  # (3,) attachment point of robot 1, world [m]
    a2: np.ndarray  # (3,) attachment point of robot 2, world [m]
    t: float = 0.0  # timestamp [s]


_EYE3 = np.eye(3)


class FrameError(ValueError):
    """A frame that cannot be processed; the message names the field and the cause."""


def check_frame(frame: Frame) -> None:
    """Raise `FrameError` naming the first field with a wrong type, shape, dtype or non-finite value."""
    if not isinstance(frame, Frame):
        raise FrameError(f"frame: expected a perception.sources.Frame, got {type(frame).__name__}")
    rgb, depth = frame.rgb, frame.depth
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise FrameError(f"rgb: must be an (H, W, 3) array, got shape {getattr(rgb, 'shape', None)}")
    if rgb.dtype != np.uint8:
        raise FrameError(f"rgb: must be uint8, got {rgb.dtype}")
    if not isinstance(depth, np.ndarray) or depth.ndim != 2:
        raise FrameError(f"depth: must be an (H, W) array, got shape {getattr(depth, 'shape', None)}")
    if depth.dtype != np.uint16:
        raise FrameError(f"depth: must be uint16, got {depth.dtype}")
    if depth.shape != rgb.shape[:2]:
        raise FrameError(f"depth: shape {depth.shape} does not match rgb {rgb.shape[:2]} (align depth to colour)")
    try:
        scale = float(frame.depth_scale)
    except (TypeError, ValueError):
        raise FrameError(f"depth_scale: must be a number, got {frame.depth_scale!r}") from None
    if not (math.isfinite(scale) and scale > 0):
        raise FrameError(f"depth_scale: must be > 0 and finite, got {frame.depth_scale!r}")
    arrays = []
    for name, shape in (("K", (3, 3)), ("T_world_camera", (4, 4)), ("a1", (3,)), ("a2", (3,))):
        value = getattr(frame, name)
        try:
            arr = np.asarray(value, dtype=float) if value is not None else None
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.shape != shape:
            raise FrameError(f"{name}: must be a numeric array of shape {shape}, got {getattr(np.asarray(value), 'shape', None)}")
        arrays.append(arr)
    K, T, a1, a2 = arrays
    # one finiteness test for all four (the sum of finite values is finite, ~1e300 apart)
    if not math.isfinite(float(K.sum() + T.sum() + a1.sum() + a2.sum())):
        for name, arr in zip(("K", "T_world_camera", "a1", "a2"), arrays):
            if not np.all(np.isfinite(arr)):
                raise FrameError(f"{name}: contains NaN or infinite values")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise FrameError("K: focal lengths must be > 0")
    R = T[:3, :3]
    # |R Rᵀ - I| ≤ 1e-3 elementwise (np.allclose(atol=1e-3) less its call overhead)
    if not float(np.abs(R @ R.T - _EYE3).max()) <= 1e-3:
        raise FrameError("T_world_camera: rotation part is not orthonormal")
    if not math.isfinite(float(frame.t)):
        raise FrameError(f"t: must be finite, got {frame.t!r}")


def T_world_body(position, yaw: float) -> np.ndarray:
    """Robot body -> world (4,4) for a body at `position` (W, m) with yaw ψ (rad, from north, CCW);
    body axes x forward, y left, z up; roll and pitch neglected (small)."""
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = np.asarray(position, dtype=float)
    return T


def camera_pose(position, yaw: float, T_body_camera: np.ndarray) -> np.ndarray:
    """T_world_camera of robot 1's camera: body pose (position W [m], yaw [rad]) ∘ T_body_camera."""
    return T_world_body(position, yaw) @ np.asarray(T_body_camera, dtype=float)
