"""HSV red segmentation against Python's colorsys, hue wrap-around at 0/180, and the pixel stride."""
import colorsys

import numpy as np

from perception.segment import red_mask
from perception.settings import SegmentationSettings

SEG = SegmentationSettings(hue_low_max=10, hue_high_min=170, sat_min=120, val_min=60, stride=1)


def _reference(rgb: np.ndarray, seg: SegmentationSettings):
    """Per-pixel colorsys HSV scaled to OpenCV's 8-bit units (H 0..180, S, V 0..255); also a mask of
    pixels within rounding distance of a threshold, where the two may legitimately differ."""
    out = np.zeros(rgb.shape[:2], bool)
    edge = np.zeros(rgb.shape[:2], bool)
    for (i, j), _ in np.ndenumerate(out):
        h, s, v = colorsys.rgb_to_hsv(*(rgb[i, j] / 255.0))
        H, S, V = h * 180.0, s * 255.0, v * 255.0
        H = H if H < 179.5 else H - 180.0  # 179.6 rounds to 180 = 0 in OpenCV
        red = H <= seg.hue_low_max + 0.5 or H >= seg.hue_high_min - 0.5
        out[i, j] = red and S >= seg.sat_min - 0.5 and V >= seg.val_min
        edge[i, j] = (min(abs(H - seg.hue_low_max), abs(H - seg.hue_high_min)) < 1.0
                      or abs(S - seg.sat_min) < 1.5)
    return out, edge


def test_mask_matches_colorsys_on_random_colours():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    rgb[::3, ::2] = [200, 20, 30]  # make sure there are reds of both hue ends
    rgb[1::3, ::2] = [200, 20, 5]
    mask = red_mask(rgb, SEG) > 0
    ref, edge = _reference(rgb, SEG)
    assert ref.sum() > 300
    assert np.array_equal(mask[~edge], ref[~edge])


def test_red_wraps_around_hue_zero():
    rgb = np.array([[[220, 30, 60], [220, 60, 30], [30, 220, 60], [220, 190, 190], [40, 6, 8]]], np.uint8)
    # hue ~174 (magenta side), hue ~8 (orange side), green, pale pink (low saturation), dark red (low value)
    assert (red_mask(rgb, SEG)[0] > 0).tolist() == [True, True, False, False, False]


def test_stride_subsamples_the_full_mask():
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (61, 83, 3), dtype=np.uint8)
    full = red_mask(rgb, SEG)
    for stride in (2, 3):
        seg = SegmentationSettings(stride=stride)
        small = red_mask(rgb, seg)
        h, w = (61 // stride), (83 // stride)
        assert small.shape == (h, w)
        assert np.array_equal(small, full[: h * stride : stride, : w * stride : stride])
