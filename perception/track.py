"""Frame to frame: what the last good frame tells the next one (frames come as a sequence at camera rate).

A rope seen at 30 Hz moves little between frames, so the last frame's result is a good start for the
next one (perception.pipeline):

- the catenary that located A2 starts the next anchor fit (perception.anchor, ``warm``);
- the rope plane's normal is the next plane's start (perception.plane, ``warm_normal``) when its
  share of inliers holds;
- the image region the rope was seen in, grown by a margin, is the only part of the next image that
  is segmented (the region of interest, ROI). The camera is rigid on robot 1 and looks along the rope,
  so the rope keeps to a narrow band of columns.

A ROI never hides the rope: where a frame's red pixels come within a few pixels of a ROI border that
is not the image's (the rope may go on outside it), the ROI grows on that side and is segmented again
(`segment_region`), at once, up to the whole image; a ROI frame that does not find the rope is
processed again whole (perception.pipeline); and the whole image is segmented at least every
`pipeline.ROI_REFRESH` seconds (the rope reappearing elsewhere after an occlusion), after a gap and
after a bad frame.

Projection (pinhole, OpenCV camera axes): a world point p_W is p_C = R_world_cameraᵀ (p_W - t) in the
camera, and the pixel (u, v) = (fx·x/z + cx, fy·y/z + cy).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from perception.segment import Roi, red_mask
from perception.settings import SegmentationSettings


@dataclass(frozen=True)
class Track:
    """The last good frame's results that start the next frame (all world frame, metres, radians)."""

    t: float  # the frame's timestamp [s]
    theta: np.ndarray  # the located catenary θ = (ln c, y0) (perception.anchor.Anchor.theta)
    fit_fraction: float  # share of the rope points within the anchor fit's tolerance of that catenary
    normal: np.ndarray  # unit normal of the rope plane
    plane_fraction: float  # share of the gated points within plane_tol of that plane
    roi: Roi | None  # the region the next frame segments; None: the whole image
    whole_t: float  # timestamp of the last frame segmented whole [s]


def project(points_W: np.ndarray, T_world_camera: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v, z): pixel coordinates [px] and camera depth [m] of world points (N, 3)."""
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    p = (points_W - t) @ R  # rows p_Cᵀ = (p_W - t)ᵀ R
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return K[0, 0] * p[:, 0] / z + K[0, 2], K[1, 1] * p[:, 1] / z + K[1, 2], z


def next_roi(points_W: np.ndarray, T_world_camera: np.ndarray, K: np.ndarray, image_shape: tuple[int, int],
             stride: int, margin: int) -> Roi | None:
    """The region (u0, v0, u1, v1) [px] the next frame segments: the bounding box of the rope points'
    pixels grown by `margin` px, clipped to the image (H, W), u0 and v0 on the `stride` grid (so the
    region's pixels are the whole image's). None (the whole image) when there are no points or one
    is behind the camera."""
    if len(points_W) == 0 or margin <= 0:
        return None
    u, v, z = project(points_W, T_world_camera, K)
    if not float(z.min()) > 1e-3:
        return None  # a point behind the camera (or NaN): no region
    h, w = image_shape
    u0 = max(0, int(math.floor(float(u.min()))) - margin) // stride * stride
    v0 = max(0, int(math.floor(float(v.min()))) - margin) // stride * stride
    u1 = min(w, int(math.ceil(float(u.max()))) + 1 + margin)
    v1 = min(h, int(math.ceil(float(v.max()))) + 1 + margin)
    if u1 - u0 < stride or v1 - v0 < stride or (u0 == 0 and v0 == 0 and u1 == w and v1 == h):
        return None  # nothing left, or the whole image anyway
    return (u0, v0, u1, v1)


def border_sides(mask: np.ndarray, roi: Roi, image_shape: tuple[int, int], stride: int, edge: int) -> tuple[bool, bool, bool, bool]:
    """(left, top, right, bottom): whether the region's mask (perception.segment.red_mask with `roi`) has
    red pixels within `edge` px of that border of the region, for the borders that are not the image's:
    the rope may go on outside there. (The rope is one red curve: if it leaves the region, it crosses
    that strip.)"""
    u0, v0, u1, v1 = roi
    h, w = image_shape
    e = max(1, -(-edge // stride))  # in mask pixels
    return (bool(u0 > 0 and mask[:, :e].any()), bool(v0 > 0 and mask[:e].any()),
            bool(u1 < w and mask[:, -e:].any()), bool(v1 < h and mask[-e:].any()))


def snap_roi(roi: Roi, image_shape: tuple[int, int], stride: int) -> Roi:
    """`roi` on the mask's grid: u0, v0 multiples of `stride` (rounded down), its width and height
    multiples of it (rounded up), within the part of the image (H, W) the stride covers."""
    h, w = (image_shape[0] // stride) * stride, (image_shape[1] // stride) * stride
    u0, v0 = max(0, roi[0]) // stride * stride, max(0, roi[1]) // stride * stride
    u1 = min(w, u0 + -(-(roi[2] - u0) // stride) * stride)
    v1 = min(h, v0 + -(-(roi[3] - v0) // stride) * stride)
    return (u0, v0, u1, v1)


def coarse_region(rgb: np.ndarray, seg: SegmentationSettings, coarse_px: int, margin: int) -> Roi | None:
    """The region the red pixels of the whole image lie in, found on a coarse grid (every `coarse_px`-th
    pixel of a 640 px wide image, scaled to this one's width; at least the stride), its bounding box
    grown by `margin` px; None when the coarse grid has no red pixel. A coarse pixel stands for the
    pixels to its right and below, which the box includes. The rope's thin far end may fall between
    the coarse pixels: `segment_region` grows the box where red reaches its border. The grid must be
    finer than the rope where it is nearest (8 px: a 12 mm rope is 8 px wide at 0.9 m)."""
    cs = max(seg.stride, int(round(coarse_px * rgb.shape[1] / 640.0)))
    mask = red_mask(rgb, seg, stride=cs)
    x, y, w, h = cv2.boundingRect(mask)
    if w == 0:
        return None
    return snap_roi((x * cs - margin, y * cs - margin, (x + w) * cs + margin, (y + h) * cs + margin),
                    rgb.shape[:2], seg.stride)


def segment_region(rgb: np.ndarray, seg: SegmentationSettings, roi: Roi, grow: int, edge: int,
                   rounds: int = 3) -> tuple[np.ndarray, Roi | None]:
    """(mask, region) of the red pixels in `roi`, the region grown by `grow` px on each side whose
    border strip (`edge` px) has red pixels, until none has (red litter next to the rope is a blob:
    one or two rounds cover it); after `rounds` growths, the whole image (region None). A growth
    segments the added strips only (with ``seg.open_px`` > 0 the mask may differ by open_px/2 mask
    pixels along a strip's border). The mask is the whole image's mask within the returned region."""
    h, w = rgb.shape[:2]
    st = seg.stride
    whole = (0, 0, (w // st) * st, (h // st) * st)
    roi = snap_roi(roi, (h, w), st)
    mask = red_mask(rgb, seg, roi)
    for k in range(rounds + 1):
        if roi == whole:
            return mask, None
        left, top, right, bottom = border_sides(mask, roi, (h, w), st, edge)
        if not (left or top or right or bottom):
            return mask, roi
        u0, v0, u1, v1 = roi
        new = whole if k == rounds else snap_roi(
            (u0 - grow if left else u0, v0 - grow if top else v0, u1 + grow if right else u1,
             v1 + grow if bottom else v1), (h, w), st)
        mask, roi = _grown(rgb, seg, mask, roi, new), new
    return mask, (None if roi == whole else roi)


def _grown(rgb: np.ndarray, seg: SegmentationSettings, mask: np.ndarray, roi: Roi, new: Roi) -> np.ndarray:
    """The mask of region `new` ⊇ `roi` (both on the grid) from `roi`'s mask and the strips added around it."""
    st = seg.stride
    u0, v0, u1, v1 = roi
    nu0, nv0, nu1, nv1 = new
    out = np.empty(((nv1 - nv0) // st, (nu1 - nu0) // st), np.uint8)
    oi, oj = (v0 - nv0) // st, (u0 - nu0) // st
    out[oi:oi + mask.shape[0], oj:oj + mask.shape[1]] = mask
    # the rows above and below (the new region's full width), the columns left and right (the old rows)
    for su0, sv0, su1, sv1 in ((nu0, nv0, nu1, v0), (nu0, v1, nu1, nv1), (nu0, v0, u0, v1), (u1, v0, nu1, v1)):
        if su1 > su0 and sv1 > sv0:
            i, j = (sv0 - nv0) // st, (su0 - nu0) // st
            out[i:i + (sv1 - sv0) // st, j:j + (su1 - su0) // st] = red_mask(rgb, seg, (su0, sv0, su1, sv1))
    return out
