"""Colour segmentation of the red rope (OpenCV HSV).

OpenCV's 8-bit HSV has hue in [0, 180): red wraps around 0, so a red pixel satisfies
    (H <= hue_low_max  or  H >= hue_high_min)  and  S >= sat_min  and  V >= val_min.
Saturation rejects glints and grey water, value rejects dark shadows and the dark hook tool.
Red litter passes this test on purpose: the physical gates (perception.cloud, perception.plane) reject it.
"""
from __future__ import annotations

import cv2
import numpy as np

from perception.settings import SegmentationSettings


def red_mask(rgb: np.ndarray, seg: SegmentationSettings) -> np.ndarray:
    """Binary mask uint8 (255 = rope colour) of an RGB (not BGR) uint8 image (H, W, 3).

    With ``seg.stride`` = s > 1 the mask is computed on every s-th pixel of every s-th row: shape
    (H // s, W // s); mask pixel (i, j) is image pixel (s·i, s·j)."""
    if seg.stride > 1:
        # nearest-neighbour resize picks exactly pixels (s·i, s·j), far faster than a strided numpy copy
        # (exact for an integer ratio: the image is cropped to a multiple of the stride first)
        st = seg.stride
        h, w = (rgb.shape[0] // st) * st, (rgb.shape[1] // st) * st
        rgb = cv2.resize(rgb[:h, :w], (w // st, h // st), interpolation=cv2.INTER_NEAREST)
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    low = cv2.inRange(hsv, (0, seg.sat_min, seg.val_min), (seg.hue_low_max, 255, 255))
    high = cv2.inRange(hsv, (seg.hue_high_min, seg.sat_min, seg.val_min), (180, 255, 255))
    mask = cv2.bitwise_or(low, high)
    if seg.open_px > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (seg.open_px, seg.open_px))
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
    return mask
