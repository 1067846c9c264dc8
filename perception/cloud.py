"""Mask + depth -> rope point cloud: deprojection, voxel centroids, world transform, ellipsoid gate.

Deprojection (pinhole, camera frame with OpenCV axes, metres): a mask pixel (u, v) with depth z gives
    p_C = ((u - cx)·z / fx, (v - cy)·z / fy, z).
Only mask pixels are deprojected (cv2.findNonZero), not the whole image.

Voxel grid: integer keys k = floor((p - origin) / voxel); each occupied voxel is replaced by the
centroid of its points (the same as open3d's ``voxel_down_sample``, which tests check against).

Ellipsoid gate (DESIGN.md §5): a point at arc length s along a rope of length L from A1 is within s
of A1 and within L - s of A2, so every rope point satisfies |p - A1| + |p - A2| <= L (+ a margin
for noise). Litter far from the rope fails it.
"""
from __future__ import annotations

import cv2
import numpy as np


def mask_depth(depth: np.ndarray, stride: int, origin: tuple[int, int], shape: tuple[int, int]) -> np.ndarray:
    """The depth image (uint16 units) at a mask's pixels: mask pixel (i, j) of a mask of `shape` computed on
    every `stride`-th pixel from image pixel `origin` (u0, v0) (perception.segment.red_mask) is depth pixel
    (v0 + s·i, u0 + s·j). By OpenCV's nearest-neighbour resize of the region, as `red_mask` picks its
    pixels (a strided numpy copy is ~5x slower)."""
    u0, v0 = origin
    rows, cols = shape
    region = depth[v0:v0 + rows * stride, u0:u0 + cols * stride]
    if stride == 1 or region.size == 0:
        return region
    return cv2.resize(region, (cols, rows), interpolation=cv2.INTER_NEAREST)


def deproject_mask(mask: np.ndarray, depth: np.ndarray, depth_scale: float, K: np.ndarray,
                   z_min: float, z_max: float, stride: int = 1, origin: tuple[int, int] = (0, 0),
                   mask_depth: np.ndarray | None = None) -> np.ndarray:
    """Camera-frame points (N, 3) [m] of the mask pixels with a valid depth in (z_min, z_max).
    `stride`, `origin` (u0, v0): the mask was computed on every stride-th pixel of the region starting
    at image pixel (u0, v0) (perception.segment.red_mask): mask pixel (i, j) is (u0 + s·j, v0 + s·i).
    `mask_depth`: the depth at the mask's pixels (`mask_depth`), when already at hand."""
    nz = cv2.findNonZero(mask) if mask.size else None
    if nz is None:
        return np.empty((0, 3))
    nz = nz.reshape(-1, 2)  # OpenCV 4 returns (N, 1, 2), OpenCV 5 (N, 2)
    jj, ii = nz[:, 0], nz[:, 1]
    if mask_depth is None:
        z = depth[ii * stride + origin[1], jj * stride + origin[0]] * depth_scale
    else:
        z = mask_depth[ii, jj] * depth_scale
    keep = (z > z_min) & (z < z_max)
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    z = z[keep]
    out = np.empty((len(z), 3))
    # u = s·j + u0: (u - cx)·z/fx = (j - (cx - u0)/s)·z·s/fx
    out[:, 0] = (nz[keep, 0] - (cx - origin[0]) / stride) * z * (stride / fx)
    out[:, 1] = (nz[keep, 1] - (cy - origin[1]) / stride) * z * (stride / fy)
    out[:, 2] = z
    return out


_KEY_LIMIT = 1 << 20  # |voxel index| below this per axis: the three pack into one int64 (below)
_KEY_PACK = np.array([1 << 42, 1 << 21, 1], np.int64)


def voxel_centroids(points: np.ndarray, voxel: float, origin: np.ndarray | None = None) -> np.ndarray:
    """Centroids (M, 3) of the points in each occupied cube of side `voxel` [m] of a grid anchored at
    `origin` (default 0). Order: by voxel key (lexicographic in x, y, z).

    The integer keys (kx, ky, kz), |k| < 2^20 (10 km at 1 cm), pack into one int64
    kx·2^42 + ky·2^21 + kz, unique and ordered like the keys; one sort groups the points."""
    if len(points) == 0:
        return np.empty((0, 3))
    rel = points if origin is None else points - origin
    keys = np.floor(rel * (1.0 / voxel)).astype(np.int64)
    lo, hi = int(keys.min()), int(keys.max())
    if not (-_KEY_LIMIT < lo and hi < _KEY_LIMIT):  # a cloud too large for the packing: shift it first
        keys -= keys.min(0)
        span = keys.max(0) + 1
        flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    else:
        flat = keys @ _KEY_PACK
    order = np.argsort(flat)
    sorted_keys = flat[order]
    n = len(sorted_keys)
    first = np.empty(n, bool)  # first point of each voxel in the sorted order
    first[0] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=first[1:])
    starts = np.flatnonzero(first)
    sums = np.add.reduceat(points[order], starts, axis=0)
    counts = np.empty(len(starts))
    counts[:-1] = starts[1:] - starts[:-1]
    counts[-1] = n - starts[-1]
    sums /= counts[:, None]
    return sums


def to_world(points_C: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) to the world frame with T_world_camera (4, 4)."""
    return points_C @ T_world_camera[:3, :3].T + T_world_camera[:3, 3]


def ellipsoid_gate(points_W: np.ndarray, a1: np.ndarray, a2: np.ndarray, rope_length: float,
                   margin: float) -> np.ndarray:
    """Boolean mask of the points with |p - A1| + |p - A2| <= L + margin (all world, m)."""
    if len(points_W) == 0:
        return np.zeros(0, bool)
    d1, d2 = points_W - a1, points_W - a2
    s = np.sqrt(np.einsum("ij,ij->i", d1, d1))
    s += np.sqrt(np.einsum("ij,ij->i", d2, d2))
    return s <= rope_length + margin


def to_axis(points_C: np.ndarray, offset: float) -> np.ndarray:
    """Camera-frame points (N, 3) [m] on the rope's visible surface moved `offset` [m] farther along
    their rays, onto the rope's axis on average: a ray through the rope's image at a fraction x of its
    half-width from the middle meets the surface √(1 - x²)·r before the axis' depth, π/4·r on average
    over the width (r the radius). Without it the fitted catenary runs ~6 mm towards the camera and
    its sag reads ~1.3 % high (the real-time simulation's 320x240 camera, issue 14)."""
    if offset <= 0 or len(points_C) == 0:
        return points_C
    n = np.sqrt(np.einsum("ij,ij->i", points_C, points_C))[:, None]
    return points_C * (1.0 + offset / np.maximum(n, 1e-9))
