"""Floating litter in robot 1's RGB-D frames: each piece located on the water in the world frame, with
its uncertainty.

    detector = ColourLitterDetector(settings.litter)          # or any LitterDetector (a learned one)
    est = pipeline.process(frame)                             # the rope estimator classifies the pixels
    detections = detector.detect(frame, pipeline.debug)       # list[LitterDetection], world frame

A `LitterDetector` is anything with ``detect(frame, debug) -> list[LitterDetection]``: the colour
detector below uses the rope estimator's rope / not-rope classification (`perception.classify`,
`perception.pipeline.Debug`); a learned trash detector gives its boxes or masks to `locate` and
replaces it without touching the tracker, the link or the runner.

Frames (perception.sources): camera OpenCV axes (x right, y down, z forward), world W (x north,
y west, z up), the water the plane z = h_w (the height the pipeline measures from the depth image,
`Debug.surface_z`; `water_z` when it has not). SI units, pixels [px].

The colour detector
    The red regions thicker than the rope (`Debug.not_rope_mask`, cue 1 of perception.classify) are
    split into connected components; each one of at least `min_pixels` image pixels is a piece.
    Cheap: a connected-components pass over the (strided) blob mask, which is empty on most frames.
    When the estimator segmented only its rope's region of interest (perception.track), the rest of
    the image is searched too, coarsely (every `outside_roi_stride`-th pixel: the same red test and
    thickness cue, `perception.classify.split_blobs`) on every `outside_roi_every`-th frame, so a piece
    away from the rope is seen at 10 Hz, not only on the estimator's whole-image frames (1 Hz).

Location (`locate`, one piece: its pixels)
    1. with depth: the median camera z of the piece's pixels with a depth, z_m, and its pixel centroid
       (ū, v̄) give the point p_c = z_c · ((ū - c_x)/f_x, (v̄ - c_y)/f_y, 1) with z_c = z_m + k·r,
       r = the piece's half-width [m] in the image (the camera sees the near surface; the centre lies
       about half a radius behind it, `centre_depth_factor` k); p_W = T_world_camera · p_c;
    2. without (less than `min_depth_share` of its pixels with a depth: a transparent bottle, a
       specular bag; or depth off): the ray through
       (ū, v̄) meets the horizontal plane z = h_w + `height` (the height of what the camera sees of a
       floating piece above the water): o + s·d with s = (h_w + height - o_z) / d_z; a ray that does not
       come down to the water in front of the camera within `max_range` locates nothing.
    A piece located (from its depth) more than `max_height` above the water does not float: it is not
    litter (the rope's far end seen end-on, a leg of robot 2), and is dropped; so is a component
    thinner on average (area / length, in metres at its range) than `blob_half_width` (a sliver of the
    rope that the blob's growth took where the rope crosses near a piece).

Covariance (first order, numerically: the location's Jacobian J with respect to its inputs
x = (ū, v̄, z or the plane's height, the camera's roll, pitch and yaw), Σ_xy = J diag(σ²) Jᵀ + σ_pose² I):
σ_u = σ_v = the piece's pixel radius / 3 (where on it the centroid falls, partly hidden under the
rope), σ_z = sqrt((depth_noise·z²)² + (r/2)²) or σ_h = `height_sigma`, σ_att = `attitude_sigma_deg` for
each angle, σ_pose = `pose_sigma` (robot 1's GPS). The ray's Σ grows with range as the ray grazes
the water: that is the price of no depth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from planner.declare import setting


@dataclass(frozen=True)
class LitterDetectorSettings:
    """Litter from the camera (perception.litter): the colour detector and the location on the water."""

    enabled: bool = setting(True, "detect litter in robot 1's frames (the red regions that are not rope)")
    min_pixels: int = setting(20, "smallest piece, in image pixels", unit="px", min=1, max=10_000_000)
    min_depth_share: float = setting(0.25, "a smaller share of the piece's pixels with a depth (a transparent or "
                                     "specular piece): located by the camera ray meeting the water", min=0.0, max=1.0)
    use_depth: bool = setting(True, "locate with the depth; false: always by the ray meeting the water")
    water_z: float = setting(0.0, "the water's height when the camera has not measured it", unit="m",
                             min=-1000.0, max=10000.0)
    height: float = setting(0.03, "height above the water of what the camera sees of a floating piece",
                            unit="m", min=0.0, max=1.0)
    height_sigma: float = setting(0.03, "1-σ of that height (the piece's size, the water's measured height)",
                                  unit="m", min=0.0, min_exclusive=True, max=1.0)
    centre_depth_factor: float = setting(0.5, "the piece's centre lies this many half-widths behind its seen "
                                         "surface", min=0.0, max=2.0)
    attitude_sigma_deg: float = setting(1.0, "1-σ of the camera's roll, pitch and yaw in the world", unit="deg",
                                        min=0.0, max=45.0)
    pose_sigma: float = setting(0.02, "1-σ of robot 1's horizontal position (its GPS)", unit="m", min=0.0,
                                max=100.0)
    depth_noise: float = setting(0.0025, "depth noise σ_z = depth_noise · z² of the sensor", unit="1/m",
                                 min=0.0, max=1.0)
    outside_roi_stride: int = setting(4, "when the rope estimator segments only its rope's region, the rest of "
                                      "the image is searched for litter at this stride (of a 640 px wide image: "
                                      "scaled with the width); 0: not searched", unit="px", min=0, max=32)
    outside_roi_every: int = setting(3, "... on every this-many-th frame (3: 10 Hz at 30 Hz)", min=1, max=1000)
    max_height: float = setting(0.12, "a piece located higher than this above the water is not floating litter "
                                "(the rope near its lowest point, a robot); mind litter taller than twice this",
                                unit="m", min=0.0, min_exclusive=True, max=100.0)
    max_range: float = setting(15.0, "farthest piece located (a ray grazing the water locates nothing)",
                               unit="m", min=0.1, max=1000.0)


@dataclass(frozen=True)
class LitterDetection:
    """One piece seen in one frame: where it floats, `xy` (2,) [m, world], with `cov` (2, 2) [m²], the
    3-D point located `p` (3,) [m, world], at time `t` [s]; its image centroid `uv` (2,) [px] and box
    `box` (u0, v0, u1, v1) [px], `pixels` its area [image px]; `method` "depth" or "ray"; `score` in
    [0, 1] (the colour detector: 1; a learned one: its confidence)."""

    t: float
    xy: np.ndarray
    cov: np.ndarray
    p: np.ndarray
    uv: tuple[float, float]
    box: tuple[int, int, int, int]
    pixels: int
    method: str
    score: float = 1.0

    @property
    def sigma(self) -> float:
        """1-σ radius [m]: sqrt of the largest eigenvalue of `cov`."""
        return math.sqrt(max(float(np.linalg.eigvalsh(self.cov)[-1]), 0.0))

    def to_json(self) -> dict:
        """The `mission estimate` / flight-log record (mm, px)."""
        iu = np.triu_indices(2)
        return {"t": round(float(self.t), 6), "xy": [round(float(v), 4) for v in self.xy],
                "cov": [float(f"{c:.4g}") for c in self.cov[iu]], "z": round(float(self.p[2]), 4),
                "uv": [round(float(v), 1) for v in self.uv], "box": [int(v) for v in self.box],
                "pixels": int(self.pixels), "method": self.method, "score": round(float(self.score), 3)}


@runtime_checkable
class LitterDetector(Protocol):
    """What finds litter in a frame: ``detect(frame, debug) -> list[LitterDetection]``. `debug` is the
    rope estimator's `perception.pipeline.Debug` of this frame (its classification), or None."""

    def detect(self, frame: Any, debug: Any = None) -> list[LitterDetection]:
        ...


@dataclass
class ColourLitterDetector:
    """The red regions the rope estimator classified as not rope (module docstring). `segmentation`
    and `blob_half_width` [m] are the estimator's (perception.settings: its red and its rope/blob
    bound), for the search outside its region of interest; None: the defaults."""

    settings: LitterDetectorSettings = field(default_factory=LitterDetectorSettings)
    segmentation: Any = None
    blob_half_width: float = 0.02
    _frames: int = field(default=0, repr=False)

    def detect(self, frame: Any, debug: Any = None) -> list[LitterDetection]:
        s = self.settings
        if not s.enabled or debug is None:
            return []
        surface_z = getattr(debug, "surface_z", math.nan)
        out = []
        roi = debug.roi
        if debug.not_rope_mask is not None:
            origin = (0, 0) if roi is None else (int(roi[0]), int(roi[1]))
            out += self._components(frame, debug.not_rope_mask, int(debug.mask_stride), origin, surface_z)
        self._frames += 1
        if roi is not None and s.outside_roi_stride > 0 and self._frames % s.outside_roi_every == 0:
            # the estimator segmented its rope's region only: the rest of the image, coarsely (litter
            # away from the rope; a piece reaching into the region is the region's)
            out += self._outside(frame, roi, surface_z)
        return out

    def _outside(self, frame: Any, roi, surface_z: float) -> list[LitterDetection]:
        import dataclasses


        from perception.classify import split_blobs
        from perception.segment import red_mask

        if self.segmentation is None:
            from perception.settings import SegmentationSettings

            self.segmentation = SegmentationSettings()
        # the stride is of a 640 px wide image: the same footprint on the water at any resolution (a
        # coarser one makes the rope's one-pixel width look thicker than the blob bound)
        st = max(1, int(round(self.settings.outside_roi_stride * frame.rgb.shape[1] / 640.0)))
        mask = red_mask(frame.rgb, dataclasses.replace(self.segmentation, stride=st))
        blob = split_blobs(mask, frame.depth, float(frame.depth_scale), float(frame.K[0, 0]), st, (0, 0),
                           self.blob_half_width)
        if not blob.any():
            return []
        u0, v0, u1, v1 = roi
        found = self._components(frame, blob, st, (0, 0), surface_z, keep=lambda box: not (
            box[0] < u1 and box[2] > u0 and box[1] < v1 and box[3] > v0))
        return found

    def _components(self, frame: Any, blob: np.ndarray, stride: int, origin, surface_z: float,
                    keep=None) -> list[LitterDetection]:
        """Each connected component of a blob mask (mask pixel (i, j) = image pixel origin + stride·(j, i))
        of at least `min_pixels` image pixels, located (`locate`); `keep(box)`: which to locate."""
        import cv2

        s = self.settings
        bx, by, bw, bh = cv2.boundingRect(blob)           # the components of the blobs' box only
        n, labels, stats, _ = cv2.connectedComponentsWithStats(blob[by:by + bh, bx:bx + bw], connectivity=8)
        u0, v0 = origin[0] + stride * bx, origin[1] + stride * by
        out = []
        min_area = max(1, int(math.ceil(s.min_pixels / (stride * stride))))
        for k in range(1, n):
            if stats[k, cv2.CC_STAT_AREA] < min_area:
                continue
            x, y, w, h = (int(stats[k, i]) for i in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH,
                                                         cv2.CC_STAT_HEIGHT))
            if keep is not None and not keep((u0 + stride * x, v0 + stride * y, u0 + stride * (x + w),
                                              v0 + stride * (y + h))):
                continue
            ii, jj = np.nonzero(labels[y:y + h, x:x + w] == k)
            us = u0 + stride * (jj + x)
            vs = v0 + stride * (ii + y)
            det = locate(frame, us, vs, s, surface_z=surface_z, pixel_area=stride * stride)
            if det is None:
                continue
            # its mean width (area / length) in metres at its range: a sliver of the rope that the blob's
            # growth took along where the rope crosses near a piece is thinner than the rope's bound
            width_px = stats[k, cv2.CC_STAT_AREA] * stride / max(w, h)
            rng = float(np.linalg.norm(det.p - np.asarray(frame.T_world_camera, float)[:3, 3]))
            if width_px * rng / float(frame.K[0, 0]) < self.blob_half_width:
                continue
            out.append(det)
        return out


def detector_for(settings: Any) -> ColourLitterDetector:
    """The colour detector of a `perception.settings.PerceptionSettings` (its `litter` keys, its red and
    its rope/blob bound)."""
    return ColourLitterDetector(settings.litter, settings.segmentation, settings.quality.blob_half_width)


def locate(frame: Any, us: np.ndarray, vs: np.ndarray, s: LitterDetectorSettings, surface_z: float = math.nan,
           pixel_area: int = 1, score: float = 1.0) -> LitterDetection | None:
    """A piece of litter from its pixels (us, vs) [px, image] (module docstring, Location): its
    LitterDetection, or None when it cannot be put on the water (a ray that misses it)."""
    K = np.asarray(frame.K, float)
    T = np.asarray(frame.T_world_camera, float)
    us = np.asarray(us)
    vs = np.asarray(vs)
    fx = float(K[0, 0])
    u_bar, v_bar = float(us.mean()), float(vs.mean())
    pixels = int(len(us)) * int(pixel_area)
    radius_px = math.sqrt(pixels / math.pi)              # of a disc of that area
    sigma_px = max(radius_px / 3.0, 1.0)
    h_w = float(surface_z) if math.isfinite(surface_z) else s.water_z
    # the depth of at most ~256 of its pixels (a regular subsample: the median does not need more)
    step = max(1, len(us) // 256)
    z = frame.depth[vs[::step], us[::step]]
    n_sampled = len(z)
    z = z[z > 0].astype(np.float64) * float(frame.depth_scale)
    att = math.radians(s.attitude_sigma_deg)
    box = (int(us.min()), int(vs.min()), int(us.max()) + 1, int(vs.max()) + 1)
    R, o = T[:3, :3], T[:3, 3]
    ray_c = np.array([(u_bar - K[0, 2]) / K[0, 0], (v_bar - K[1, 2]) / K[1, 1], 1.0])
    d = R @ ray_c                                          # world direction, camera z component 1
    # J: d p / d (u, v, z or h, θx, θy, θz) [m per px, m per m, m per rad]; small world-frame rotations
    # θ of the camera turn a world vector w by θ × w
    J = np.empty((3, 6))
    if s.use_depth and len(z) >= max(s.min_depth_share * n_sampled, 3):
        z_m = float(np.median(z))
        r = radius_px * z_m / fx                           # the piece's half-width [m]
        z_c = z_m + s.centre_depth_factor * r
        sig_z = math.hypot(s.depth_noise * z_m * z_m, 0.5 * r)
        w = z_c * d                                        # camera -> point, world
        p = o + w
        J[:, 0] = R[:, 0] * z_c / K[0, 0]
        J[:, 1] = R[:, 1] * z_c / K[1, 1]
        J[:, 2] = d
        J[:, 3:] = _cross_columns(w)
        sig = np.array([sigma_px, sigma_px, sig_z, att, att, att])
        method = "depth"
    else:
        h = h_w + s.height
        if d[2] > -1e-6 or (h - o[2]) / d[2] <= 0:
            return None                                    # at or above the horizon, or the camera below the water
        k = (h - o[2]) / d[2]                              # ray length (in units of d)
        p = o + k * d
        # a change dd of the direction moves the point by k (dd - d·dd_z/d_z) (it stays on the plane)
        proj = np.eye(3) - np.outer(d, [0.0, 0.0, 1.0 / d[2]])
        J[:, 0] = k * proj @ (R[:, 0] / K[0, 0])
        J[:, 1] = k * proj @ (R[:, 1] / K[1, 1])
        J[:, 2] = d / d[2]
        J[:, 3:] = k * proj @ _cross_columns(d)
        sig = np.array([sigma_px, sigma_px, s.height_sigma, att, att, att])
        method = "ray"
    if not np.all(np.isfinite(p)) or math.hypot(*(p[:2] - o[:2])) > s.max_range:
        return None
    if p[2] > h_w + s.max_height:
        return None                                        # not on the water: the rope, a robot's leg
    Jxy = J[:2] * sig
    cov = Jxy @ Jxy.T + (s.pose_sigma ** 2 + 1e-8) * np.eye(2)
    return LitterDetection(float(frame.t), p[:2].copy(), 0.5 * (cov + cov.T), p, (u_bar, v_bar), box, pixels, method,
                           score)


def _cross_columns(w: np.ndarray) -> np.ndarray:
    """(3, 3): column i is e_i × w (the derivative of θ × w with respect to θ_i)."""
    x, y, z = w
    return np.array([[0.0, z, -y], [-z, 0.0, x], [y, -x, 0.0]])


__all__ = ["LitterDetection", "LitterDetector", "ColourLitterDetector", "LitterDetectorSettings", "locate",
           "detector_for"]
