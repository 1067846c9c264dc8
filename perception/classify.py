"""Rope or not rope: the cues that tell the rope from red litter, in the image and in 3-D.

The rope is a thin curve (its diameter, 12-20 mm, is ~10-20 px at 1 m with fx 615) hanging from A1;
litter is a compact blob lying on the water. Three cues, each cheap (perception.pipeline combines them):

1. **Thickness in the image** (`split_blobs`): the distance transform of the red mask gives, for each red
   pixel, the distance δ [px] to the nearest non-red pixel; with the pixel's depth z [m] that is the
   half-width δ·z/f [m] of the red region around it. The rope's half-width is its radius (~1 cm);
   a red region thicker than 2·`blob_half_width` somewhere is a blob. Its core (half-width above
   the bound) grown by the bound's radius in pixels covers the blob (a disc of radius R: the core is
   the disc of radius R - δ_max, grown by δ_max it is the disc again); the rope's pixels, thinner
   everywhere, stay, except where the rope crosses the blob. Scale-free: the bound is in metres.
2. **Height above the water** (`surface_height`): the water (or ground) is what the camera sees where
   it sees no red; its height is the median world z of a sparse grid of those pixels. Litter floats
   on it (a few cm high); the rope hangs above it (DESIGN.md §5: the hook skims the water, the rope's
   lowest point ~8 cm above it). Points within `surface_clearance` of the surface are not rope.
3. **Seeing through the fitted rope** (`rope_support`): a fit is a claim that the rope is there. The
   catenary of length L from A1 is projected into the image; where the camera should see it, it
   must see red (within a few pixels) — or something nearer than the rope (an occluder), or no
   depth (glare, dropouts). Where it sees the water behind the predicted rope instead, or red at
   another depth, the rope is not there. A catenary fitted to litter under the lowest point (the rope hidden, or the fit
   captured) predicts rope flanks across open water: its support is low, whatever the inliers.

What is not rope is kept for later use (a litter detector, issue 15): the pipeline's debug output
holds the blob mask (`Debug.not_rope_mask`) and the 3-D points it removed (`Debug.not_rope_points`).
"""
from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from perception.segment import Roi


def split_blobs(mask: np.ndarray, depth: np.ndarray, depth_scale: float, fx: float, stride: int,
                origin: tuple[int, int], blob_half_width: float, far: float = 4.0, max_grow_px: int = 61) -> np.ndarray:
    """The blob part of a red mask (uint8 0/255, mask pixel (i, j) = image pixel (u0 + s·j, v0 + s·i),
    s = `stride`, (u0, v0) = `origin`): a uint8 mask, 255 where the red region is thicker than the rope
    (module docstring, cue 1); all 0 when there is none (`blob_mask`: None then)."""
    blob = blob_mask(mask, depth, depth_scale, fx, stride, origin, blob_half_width, far, max_grow_px)
    return np.zeros_like(mask) if blob is None else blob


def blob_mask(mask: np.ndarray, depth: np.ndarray, depth_scale: float, fx: float, stride: int,
              origin: tuple[int, int], blob_half_width: float, far: float = 4.0, max_grow_px: int = 61,
              mask_depth: np.ndarray | None = None) -> np.ndarray | None:
    """`split_blobs`, None when there is no blob (the usual frame: no mask to allocate and test).
    `blob_half_width` [m]; `fx` [px]
    the focal length; `far` [m]: blobs farther than this are not looked for (they are outside the
    rope's gate anyway). `mask_depth`: the depth at the mask's pixels (`perception.cloud.mask_depth`;
    computed from `depth` when not given).

    Whole-array OpenCV operations only (no per-pixel Python or index arrays): the half-width test
    δ·s·z·scale/f > b is δ·z > b·f/(s·scale) on the product of the distance and depth images."""
    if not mask.size:
        return None
    dt = cv2.distanceTransform(mask, cv2.DIST_L2, 3)  # [mask px]
    # a core pixel is deeper inside the red than the bound at the farthest depth that matters
    # (`far`: litter near the rope is within ~L of the camera)
    if not cv2.minMaxLoc(dt)[1] > blob_half_width * fx / (far * stride):
        return None  # nothing thick enough even at the farthest depth (no red, or the rope alone far off)
    if mask_depth is None:
        from perception.cloud import mask_depth as _mask_depth

        mask_depth = _mask_depth(depth, stride, origin, mask.shape)
    # δ·z [mask px · depth units] above the bound (no depth: z = 0, never a core)
    core = cv2.compare(cv2.multiply(dt, mask_depth, dtype=cv2.CV_32F),
                       blob_half_width * fx / (stride * depth_scale), cv2.CMP_GT)
    x, y, w, h = cv2.boundingRect(core)
    if w == 0:
        return None
    # grow by the bound in mask pixels at the core's nearest depth (the largest radius), within the
    # core's bounding box grown as much (dilating the whole mask with a large kernel costs ~1 ms)
    z_min = cv2.minMaxLoc(mask_depth, mask=core)[0] * depth_scale
    grow = min(int(math.ceil(blob_half_width * fx / (max(z_min, 1e-3) * stride))) + 1, max_grow_px)
    rows, cols = mask.shape
    i0, i1 = max(y - grow, 0), min(y + h + grow, rows)
    j0, j1 = max(x - grow, 0), min(x + w + grow, cols)
    # the core grown by `grow`: within that distance of it (a distance transform is cheaper than a
    # dilation by a large disc)
    outside = cv2.bitwise_not(core[i0:i1, j0:j1])
    near = cv2.compare(cv2.distanceTransform(outside, cv2.DIST_L2, 3), float(grow), cv2.CMP_LE)
    blob = np.zeros_like(mask)
    blob[i0:i1, j0:j1] = cv2.bitwise_and(near, mask[i0:i1, j0:j1])
    return blob


def surface_height(depth: np.ndarray, depth_scale: float, K: np.ndarray, T_world_camera: np.ndarray,
                   red: np.ndarray | None = None, step: int = 16, min_samples: int = 40,
                   max_spread: float = 0.05) -> float:
    """Height [m, world z] of the water (or ground) the camera sees: the median z of the points of a
    sparse grid of pixels (every `step`-th) with a depth, not red (`red`: a predicate on those pixels'
    (v, u) indices, or None). NaN when fewer than `min_samples` pixels have a depth or the points do
    not lie on one level (median absolute deviation > `max_spread` [m]: not a flat surface)."""
    h, w = depth.shape
    vs = np.arange(step // 2, h, step)
    us = np.arange(step // 2, w, step)
    if red is None:  # the grid by OpenCV's nearest-neighbour resize (pixel (v0 + step·i, u0 + step·j))
        grid = depth[step // 2:step // 2 + len(vs) * step, step // 2:step // 2 + len(us) * step]
        z = cv2.resize(grid, (len(us), len(vs)), interpolation=cv2.INTER_NEAREST).astype(np.float64)
        ok = z > 0
    else:
        vv, uu = np.meshgrid(vs, us, indexing="ij")
        z = depth[vv, uu].astype(np.float64)
        ok = (z > 0) & ~red(vv, uu)
    if np.count_nonzero(ok) < min_samples:
        return math.nan
    iv, iu = np.nonzero(ok)
    z = z[ok] * depth_scale
    # world z of the pixels' points: row 2 of T_world_camera applied to p_C = ((u - cx) z/fx, (v - cy) z/fy, z)
    r = np.asarray(T_world_camera, float)[2]
    zw = z * (r[0] * (us[iu] - K[0, 2]) / K[0, 0] + r[1] * (vs[iv] - K[1, 2]) / K[1, 1] + r[2]) + r[3]
    med = _median(zw)
    if _median(np.abs(zw - med)) > max_spread:
        return math.nan
    return med


def _median(x: np.ndarray) -> float:
    """np.median of a non-empty 1-D array by one partition (np.median's overhead is several times it)."""
    n = len(x)
    k = n // 2
    part = np.partition(x, (k - 1, k) if n % 2 == 0 and n > 1 else k)
    return float(part[k]) if n % 2 else float(0.5 * (part[k - 1] + part[k]))


def rope_support(points_world: np.ndarray, rgb: np.ndarray, depth: np.ndarray, depth_scale: float, K: np.ndarray,
                 T_world_camera: np.ndarray, is_red, depth_min: float, radius_px: int = 2,
                 occluder_margin: float = 0.05, depth_tol: float = 0.05) -> tuple[int, int]:
    """(seen, contradicted): of the predicted rope points (N, 3) [m, world] that project into the image
    in front of the camera, how many show red within `radius_px` pixels at the point's depth (within
    `depth_tol` [m], or with no depth) (seen), and how many show,
    within that neighbourhood, no red, and over most of it a depth beyond the rope's (less
    `occluder_margin` [m]): the background behind where the rope should be (contradicted). The others
    are hidden by something nearer or have no depth (glare): they say nothing.
    `is_red(rgb_pixels (N, 3) uint8) -> bool (N,)` is the segmentation's colour test."""
    if len(points_world) == 0:
        return 0, 0
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    # pixel coordinates by K: (u·z, v·z, z) = K p_C, p_C = Rᵀ (p_W - t)
    uvz = (points_world - t) @ (np.asarray(K, float) @ R.T).T
    zc = uvz[:, 2]
    h, w = depth.shape
    r = radius_px
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.rint(uvz[:, 0] / zc)
        v = np.rint(uvz[:, 1] / zc)
    # inside the image by r pixels: |u - (w-1)/2| <= (w-1)/2 - r (NaN compares False)
    inside = (zc > max(depth_min, 1e-3)) & (np.abs(u - 0.5 * (w - 1)) <= 0.5 * (w - 1) - r) & (
        np.abs(v - 0.5 * (h - 1)) <= 0.5 * (h - 1) - r)
    if not inside.any():
        return 0, 0
    zc = zc[inside]
    # a sparse neighbourhood: every second pixel out to ±r (the rope is ≥ 3 px wide where it matters),
    # as offsets into the flattened image
    idx = (v[inside] * w + u[inside]).astype(np.int64)[:, None] + _offsets(r, w)
    red_px = is_red(rgb.reshape(-1, 3)[idx.ravel()]).reshape(idx.shape)
    d = depth.ravel()[idx] * depth_scale
    # seen: red at the rope's depth (or red without a depth). Looking along the rope, a rope shifted
    # along its own image (e.g. lower, nearer) still lands on red pixels: the depth tells them apart
    zcol = zc[:, None]
    none = d <= 0
    red = (red_px & (none | (np.abs(d - zcol) < depth_tol))).any(1)
    # hidden (something nearer: an occluder) or unknown (no depth: glare, dropouts) over most of the
    # neighbourhood; a few dropped pixels (2 % of all) do not excuse a missing rope
    nearer_or_none = np.count_nonzero(none | (d < zcol - occluder_margin), axis=1) > 0.5 * idx.shape[1]
    seen = int(np.count_nonzero(red))
    contradicted = int(np.count_nonzero(~(red | nearer_or_none)))
    return seen, contradicted


@functools.lru_cache(maxsize=16)
def _offsets(r: int, width: int) -> np.ndarray:
    """Flattened-image offsets of `rope_support`'s neighbourhood: every second pixel within ±r."""
    offs = np.arange(-r, r + 1, 2) if r >= 2 else np.arange(-r, r + 1)
    dv, du = np.meshgrid(offs, offs, indexing="ij")
    out = (dv * width + du).ravel()
    out.setflags(write=False)
    return out


def roi_origin(roi: Roi | None) -> tuple[int, int]:
    return (0, 0) if roi is None else (roi[0], roi[1])


__all__ = ["split_blobs", "blob_mask", "surface_height", "rope_support", "roi_origin"]
