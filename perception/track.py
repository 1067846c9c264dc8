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


def segment_region(rgb: np.ndarray, seg: SegmentationSettings, roi: Roi, grow: int, edge: int,
                   rounds: int = 3) -> tuple[np.ndarray, Roi | None]:
    """(mask, region) of the red pixels in `roi`, the region grown by `grow` px on each side whose
    border strip (`edge` px) has red pixels, and segmented again, until none has (red litter next to
    the rope is a blob: one or two rounds cover it); after `rounds` growths, the whole image (region
    None). The mask is the whole image's mask within the returned region."""
    h, w = rgb.shape[:2]
    st = seg.stride
    for _ in range(rounds + 1):
        mask = red_mask(rgb, seg, roi)
        left, top, right, bottom = border_sides(mask, roi, (h, w), st, edge)
        if not (left or top or right or bottom):
            return mask, roi
        u0, v0, u1, v1 = roi
        roi = (max(0, u0 - grow) // st * st if left else u0, max(0, v0 - grow) // st * st if top else v0,
               min(w, u1 + grow) if right else u1, min(h, v1 + grow) if bottom else v1)
        if roi == (0, 0, w, h):
            break
    return red_mask(rgb, seg), None
