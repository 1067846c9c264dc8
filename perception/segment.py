"""Colour segmentation of the red rope (OpenCV HSV), on the whole image or a region of interest.

OpenCV's 8-bit HSV has hue in [0, 180): red wraps around 0, so a red pixel satisfies
    (H <= hue_low_max  or  H >= hue_high_min)  and  S >= sat_min  and  V >= val_min.
Saturation rejects glints and grey water, value rejects dark shadows and the dark hook tool.
Red litter passes this test on purpose: the physical gates (perception.cloud, perception.plane) reject it.

One range instead of two: converting the RGB image as if it were BGR swaps red and blue, which maps
every hue h [°] to 240° - h, i.e. H' = (120 - H) mod 180 in OpenCV units. The two red ranges around 0
become the single range 120 - hue_low_max <= H' <= 300 - hue_high_min around blue, tested by one
`cv2.inRange` (S and V do not change under the swap). The swapped hue is rounded from the swapped
colour, so the two forms can differ by one hue unit right at a threshold (tests/test_segment.py
compares with Python's colorsys away from the thresholds).
"""
from __future__ import annotations

import cv2
import numpy as np

from perception.settings import SegmentationSettings

#: a region of interest (u0, v0, u1, v1) [px]: columns u0 <= u < u1, rows v0 <= v < v1 of the image
Roi = tuple[int, int, int, int]


def red_mask(rgb: np.ndarray, seg: SegmentationSettings, roi: Roi | None = None, stride: int | None = None) -> np.ndarray:
    """Binary mask uint8 (255 = rope colour) of an RGB (not BGR) uint8 image (H, W, 3).

    With ``seg.stride`` = s > 1 the mask is computed on every s-th pixel of every s-th row: shape
    (H // s, W // s); mask pixel (i, j) is image pixel (s·i, s·j). With `roi` = (u0, v0, u1, v1)
    (u0, v0 multiples of s) only that part of the image is segmented: mask pixel (i, j) is image pixel
    (u0 + s·j, v0 + s·i) — the same pixels, and the same values, as the whole image's mask there
    (with ``seg.open_px`` > 0, up to open_px/2 mask pixels from the region's border may differ: the
    opening sees the region's border as background). `stride`: another stride than ``seg.stride``
    (a coarse look at the whole image, perception.track.coarse_region)."""
    st = seg.stride if stride is None else int(stride)
    if roi is not None:
        u0, v0, u1, v1 = roi
        rgb = rgb[v0:v1, u0:u1]  # a view: OpenCV reads the rows in place
    if st > 1:
        # nearest-neighbour resize picks exactly pixels (s·i, s·j), far faster than a strided numpy copy
        # (exact for an integer ratio: the image is cropped to a multiple of the stride first)
        h, w = (rgb.shape[0] // st) * st, (rgb.shape[1] // st) * st
        if h == 0 or w == 0:
            return np.zeros((h // st, w // st), np.uint8)
        rgb = cv2.resize(rgb[:h, :w], (w // st, h // st), interpolation=cv2.INTER_NEAREST)
    elif rgb.size == 0:
        return np.zeros(rgb.shape[:2], np.uint8)
    lo, hi = 120 - seg.hue_low_max, 300 - seg.hue_high_min
    if 0 <= lo <= hi <= 179:  # the usual red ranges: one range around blue after the swap
        hsv = cv2.cvtColor(rgb, cv2.COLOR_BGR2HSV)  # RGB read as BGR: red and blue swapped
        mask = cv2.inRange(hsv, (lo, seg.sat_min, seg.val_min), (hi, 255, 255))
    else:  # ranges so wide that the swapped one wraps too: test the two ranges as they are
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        low = cv2.inRange(hsv, (0, seg.sat_min, seg.val_min), (seg.hue_low_max, 255, 255))
        high = cv2.inRange(hsv, (seg.hue_high_min, seg.sat_min, seg.val_min), (180, 255, 255))
        mask = cv2.bitwise_or(low, high)
    if seg.open_px > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (seg.open_px, seg.open_px))
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
    return mask


def is_red(pixels: np.ndarray, seg: SegmentationSettings) -> np.ndarray:
    """`red_mask`'s colour test on a few RGB pixels (N, 3) uint8: bool (N,) (no stride, no opening)."""
    if len(pixels) == 0:
        return np.zeros(0, bool)
    img = np.ascontiguousarray(pixels, np.uint8).reshape(1, -1, 3)
    lo, hi = 120 - seg.hue_low_max, 300 - seg.hue_high_min
    if 0 <= lo <= hi <= 179:
        hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
        return cv2.inRange(hsv, (lo, seg.sat_min, seg.val_min), (hi, 255, 255)).ravel() > 0
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    low = cv2.inRange(hsv, (0, seg.sat_min, seg.val_min), (seg.hue_low_max, 255, 255))
    high = cv2.inRange(hsv, (seg.hue_high_min, seg.sat_min, seg.val_min), (180, 255, 255))
    return cv2.bitwise_or(low, high).ravel() > 0
