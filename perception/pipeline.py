"""The rope-shape estimator: one RGB-D frame -> parabola parameters (a, b, c, ψ, roll) in frame P.

Stages (paper, Methods "Parabola shape estimation", with the fixes of DESIGN.md §5):

1. segment   HSV red mask (perception.segment) of the region of interest the last frame's rope leaves
             (perception.track), or, on a cold frame, of the region the red of the whole image lies in,
             found on a coarse grid (perception.track.coarse_region); red regions thicker than the rope
             are set aside (perception.classify.blob_mask: litter)
2. cloud     mask pixels with a valid depth -> camera points (perception.cloud) -> voxel-grid centroids,
             moved from the rope's visible surface onto its axis (perception.cloud.to_axis,
             `rope_diameter`); then to the world frame with T_world_camera
3. gate      ellipsoid |p - A1| + |p - A2| ≤ L + margin (rejects litter away from the rope), and not on
             the water (perception.classify.surface_height)
4. plane     planes through A1 and pairs of points, most inliers, least-squares refit (perception.plane);
             from the last frame's plane when its inliers still hold
5. anchor    A2 located on the catenary through A1 fitted to the rope points, robot 2's GPS A2 as a
             prior of its own precision (perception.anchor); the plane refitted to that catenary's
             points -> ψ, roll. The pipeline keeps the last located catenary (perception.track): the next
             frame's fit starts from it when ≥ WARM_SHARE of the points it fitted still fit it and
             ≤ WARM_MAX_GAP has passed (frames come as a sequence); a bad frame, an unlocated A2 or a gap
             starts the next frame cold (whole image, plane candidates, RANSAC start)
6. fit       points to frame P (planner.frames.world_to_parabola at the estimated ψ), weighted
             parabola fit with A1 (w_m), depth points (w_d), A2 (w_p) and the length band, exact
             (perception.fit); depth points with |residual| > fit_tol are dropped and the fit repeated
             (flying pixels and litter in the rope plane right under the rope).
7. quality   the fitted rope must be seen in the image (perception.classify.rope_support), and its
             support, inliers, residual, span and jump from the last frame give `Quality` and
             `low_quality`
8. track     what the next frame starts from (perception.track.Track)

Each stage is a method of RopePipeline on the frame's `_Work`; their times are `debug.stage_ms`.

Frame P has the axes of the tool frame at the estimated yaw (z up, no roll): the fit uses the points'
(y, z) in P, i.e. the rope projected horizontally onto P's y-z plane, as the servo's reference is
defined; a swung rope (roll ≠ 0) thus shows a smaller vertical sag, and its roll is reported apart.

With fewer than `gate.min_points` rope points the estimate comes from the endpoints and the rope
length alone (`endpoints_only`). A frame that cannot be processed (wrong shapes or dtypes, NaN
poses, attachments on a vertical line) gives ``ok=False`` with a `reason`; `process` never raises
for bad frame content.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from perception.classify import blob_mask, rope_support, surface_height
from perception.cloud import deproject_mask, ellipsoid_gate, mask_depth, to_axis, to_world, voxel_centroids
from perception.fit import ParabolaFit, ParabolaFitter, _g_scalar
from perception.kalman import ShapeKalman
from perception.anchor import curve, fit_anchor, initial_theta, model_shape, theta_through_vertex
from perception.plane import PlaneError, fit_plane_at_a1, plane_axes, refit_plane
from perception.segment import Roi, is_red, red_mask
from perception.settings import PerceptionSettings
from perception.sources import Frame, FrameError, check_frame
from perception.track import Track, coarse_region, next_roi, segment_region

STAGES = ("segment", "cloud", "gate", "plane", "anchor", "fit", "quality", "track")
WARM_MAX_GAP = 0.5  # [s] the anchor fit starts from the previous frame's catenary only within this gap
# ... and only when its curve still fits this share of the points it fitted on its own frame: the share
# depends on the cloud (stride, mixed pixels: 75-95 %); a jump or a new scene loses most of it
WARM_SHARE = 0.9
# a region-of-interest frame is followed by a whole-image one at least this often [s]: whatever the ROI
# missed (the rope reappearing elsewhere after an occlusion) is found again within this time
ROI_REFRESH = 1.0
JUMP_MAX_GAP = 0.2  # [s] an estimate is compared with the previous frame's only within this gap
SURFACE_REFRESH = 0.5  # [s] the water's height is measured again at least this often
N_SUPPORT = 32  # points of the fitted rope projected into the image to check that the camera sees it there


@dataclass(frozen=True)
class Quality:
    """How far an estimate can be trusted (perception.classify; thresholds: settings.QualitySettings).

    support: share of the fitted rope's visible length where the camera sees red (NaN: too little of
    it in view to tell); inlier_share: share of the gated points the final fit kept; rms [m]: their RMS
    distance to the fitted curve; a2_offset [m]: the located A2's distance from robot 2's GPS A2
    (NaN: not located); jump_deg [°], jump_a2 [m]: change from the previous frame (NaN: none within
    JUMP_MAX_GAP) of the estimate's offset from what the robots' positions imply (ψ from the A1 -> A2
    direction; the located A2 from robot 2's GPS A2); surface_z [m]: the water's measured
    height (NaN: not measured); span [m]: the rope's length between the outermost kept points, along the fitted curve."""

    support: float = math.nan
    inlier_share: float = math.nan
    rms: float = math.nan
    a2_offset: float = math.nan
    jump_deg: float = math.nan
    jump_a2: float = math.nan
    surface_z: float = math.nan
    span: float = math.nan

    def to_json(self) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else round(float(v), 4) if isinstance(v, float)
                    else v) for k, v in dataclasses.asdict(self).items()}


@dataclass
class RopeEstimate:
    """Parabola z = a y² + b y + c in frame P (origin A1, yaw ψ), plane roll; radians, metres."""

    t: float
    a: float = math.nan
    b: float = math.nan
    c: float = math.nan
    psi: float = math.nan
    roll: float = math.nan
    n_points: int = 0  # rope points used in the fit (voxel centroids)
    ok: bool = False
    endpoints_only: bool = False  # no rope pixels used: from A1, A2 and the rope length only
    ms: float = 0.0  # processing time
    reason: str | None = None  # why not ok, or what was degraded
    length: float = math.nan  # arc length of the fitted parabola [m]
    low_quality: bool = False  # a fit the estimator does not trust (Quality): the servo freezes on it
    quality: Quality | None = None

    def to_json(self) -> dict:
        """The DESIGN.md §8 record (NaN -> null)."""
        def num(v):
            return None if v is None or not math.isfinite(v) else float(v)

        return {"t": num(self.t), "a": num(self.a), "b": num(self.b), "c": num(self.c), "psi": num(self.psi),
                "roll": num(self.roll), "n_points": int(self.n_points), "ok": bool(self.ok),
                "ms": round(float(self.ms), 3), "endpoints_only": bool(self.endpoints_only), "reason": self.reason,
                "low_quality": bool(self.low_quality), "quality": None if self.quality is None else self.quality.to_json()}

    @property
    def good(self) -> bool:
        """An estimate to act on: ok, fitted to rope points, not flagged low quality."""
        return bool(self.ok) and not self.endpoints_only and not self.low_quality


@dataclass
class Debug:
    """Intermediate results of the last frame (for overlays and tests)."""

    mask: np.ndarray | None = None  # the red mask (perception.segment.red_mask), rope and litter alike
    # what is red but not rope (perception.classify; for a litter detector, issue 15): the mask's pixels
    # in regions thicker than the rope (same layout as `mask`; None: none), and the 3-D points [m, world]
    # removed as not rope: those of these blobs, those lying on the water (within
    # quality.surface_clearance of its measured height) and those a fit was rejected for (its rope
    # not seen in the image)
    not_rope_mask: np.ndarray | None = None
    surface_z: float = math.nan  # the water's height the camera measured [m, world], NaN: not measured
    # parts of `not_rope_points`: arrays (N, 3), or functions giving them (computed when asked for)
    not_rope_parts: list = field(default_factory=list)

    @property
    def not_rope_points(self) -> np.ndarray:
        """The 3-D points [m, world] classified as not rope (see `not_rope_mask`), voxel centroids."""
        parts = [p() if callable(p) else p for p in self.not_rope_parts]
        self.not_rope_parts = [p for p in parts if len(p)]
        return np.vstack(self.not_rope_parts) if self.not_rope_parts else np.empty((0, 3))
    points_world: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))  # all voxel centroids
    gated: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # passed the ellipsoid gate
    rope_points: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))  # used in the final fit
    a2_located: np.ndarray | None = None  # A2 located from the rope (world), None: the GPS A2 was used
    roi: Roi | None = None  # the image region segmented (u0, v0, u1, v1) [px]; None: the whole image
    mask_stride: int = 1  # mask pixel (i, j) is image pixel (u0 + s·j, v0 + s·i) (perception.segment)
    retried_whole: bool = False  # a region of interest lost the rope: the frame was processed again whole
    # the whole image was searched (coarsely: perception.track.coarse_region) for the region segmented:
    # a cold frame, or the region of interest's refresh (ROI_REFRESH)
    searched_whole: bool = False
    anchor: object = None  # the perception.anchor.Anchor of the last frame, if any
    plane: object = None  # the perception.plane.Plane of the last frame (before the refit), if any
    stage_ms: dict = field(default_factory=dict)


@dataclass
class _Work:
    """One frame on its way through the stages (RopePipeline._process): its inputs as float arrays and
    what each stage leaves the next."""

    frame: Frame
    t: float
    track: Track | None  # the last frame's results (None: cold)
    a1: np.ndarray
    a2: np.ndarray
    T: np.ndarray
    K: np.ndarray
    scale: float
    dbg: Debug
    roi: Roi | None = None  # the region segmented (None: the whole image)
    origin: tuple[int, int] = (0, 0)
    whole_t: float = math.nan  # when the whole image was last searched (perception.track.Track.whole_t)
    grown: bool = False  # the tracked region grew this frame (red reached its border)
    rope_mask: np.ndarray | None = None  # the red mask less its blobs
    mask_depth: np.ndarray | None = None  # the depth at the mask's pixels
    n_pixels: int = 0  # rope-mask pixels with a valid depth
    pts_w: np.ndarray | None = None  # voxel centroids, world
    pts: np.ndarray | None = None  # those that passed the gate and are not on the water
    plane: object = None
    rope: np.ndarray | None = None  # the plane's inliers
    psi: float = math.nan
    a2_used: np.ndarray | None = None
    located: object = None  # the Anchor, when A2 was located from the rope
    anchor_keep: np.ndarray | None = None
    notes: list = field(default_factory=list)  # what was degraded (the estimate's reason)
    y_b: float = math.nan
    z_b: float = math.nan
    fit: ParabolaFit | None = None
    used: np.ndarray | None = None  # the rope points of the final fit
    endpoints_only: bool = False
    ok: bool = True
    low_quality: bool = False
    quality: Quality | None = None


class RopePipeline:
    """Build once (all solvers are prebuilt or closed-form); `process(frame)` per frame.

    `_process` runs the stages of the module docstring as named methods, each on the frame's `_Work`:
    `_segment`, `_cloud` (deproject + voxel), `_gate`, `_plane`, `_anchor`, `_fit`, `_judge` (quality)
    and `_follow` (what the next frame starts from); their times [ms] are in ``debug.stage_ms``."""

    def __init__(self, settings: PerceptionSettings | None = None):
        self.settings = settings or PerceptionSettings()
        s = self.settings
        self.fitter = ParabolaFitter(s.rope_length, s.length_band)
        self.debug = Debug()
        self._track: Track | None = None  # what the last good frame leaves the next (perception.track)
        # (t, ψ offset [rad], A2 offset (3,) [m]) of the previous frame's fit from the robots' positions
        self._last: tuple | None = None
        self._offset: tuple | None = None
        self._surface: tuple[float, float] | None = None  # (t, height [m]) of the water, last measured
        seg = s.segmentation
        self._is_red = lambda px: is_red(px, seg)

    def reset(self) -> None:
        """Forget the previous frame (the next one starts cold); e.g. after a camera restart."""
        self._track = None
        self._last = None
        self._surface = None

    def with_rope_length(self, rope_length: float) -> "RopePipeline":
        return RopePipeline(self.settings.replace(rope_length=float(rope_length)))

    def process(self, frame: Frame) -> RopeEstimate:
        t_start = time.perf_counter()
        t = float(getattr(frame, "t", math.nan)) if _is_number(getattr(frame, "t", None)) else math.nan
        track, self._track = self._track, None  # set again by _process when this frame locates the rope
        self._offset = None
        if track is not None and not (math.isfinite(t) and 0.0 <= t - track.t <= WARM_MAX_GAP):
            track = None  # a gap (or time going backwards): the rope may have moved anywhere
        stage: dict[str, float] = {}
        try:
            est = self._process(frame, t, track, stage)
            if self.debug.roi is not None and not self.debug.searched_whole and self._track is None:
                # the region of interest lost the rope (it jumped, or a new scene): the whole image, now
                est = self._process(frame, t, dataclasses.replace(track, roi=None), stage)
                self.debug.retried_whole = True
        except FrameError as exc:
            est = RopeEstimate(t=t, ok=False, reason=f"bad frame: {exc}")
        except PlaneError as exc:
            est = RopeEstimate(t=t, ok=False, reason=f"rope plane: {exc}")
        if not est.ok or est.endpoints_only or est.low_quality:
            # a bad frame: the next one starts cold, on the whole image (a fit to litter cannot lock the
            # warm start or the region of interest onto it)
            self._track = None
        # the jump check compares the next frame with this one's offset (also when this one is flagged:
        # a real change of the rope is flagged on one frame only)
        self._last = self._offset if est.ok and not est.endpoints_only else None
        est.ms = (time.perf_counter() - t_start) * 1e3
        return est

    def _process(self, frame: Frame, t: float, track: Track | None, stage: dict[str, float]) -> RopeEstimate:
        """One pass over `frame` starting from `track` (the last frame's results, None: cold); sets
        `self._track` when it locates the rope, and adds its stage times [ms] to `stage`."""
        clock = time.perf_counter
        check_frame(frame)
        if frame.rgb.size == 0:
            raise FrameError("rgb: empty image")
        self.debug = dbg = Debug(stage_ms=stage)
        w = _Work(frame, t, track, np.asarray(frame.a1, float), np.asarray(frame.a2, float),
                  np.asarray(frame.T_world_camera, float), np.asarray(frame.K, float), float(frame.depth_scale), dbg)
        c0 = clock()
        for name, run in (("segment", self._segment), ("cloud", self._cloud), ("gate", self._gate),
                          ("plane", self._plane), ("anchor", self._anchor), ("fit", self._fit),
                          ("quality", self._judge), ("track", self._follow)):
            run(w)
            c1 = clock()
            stage[name] = stage.get(name, 0.0) + (c1 - c0) * 1e3
            c0 = c1
        fit = w.fit
        return RopeEstimate(t=t, a=fit.a, b=fit.b, c=fit.c, psi=w.psi, roll=w.plane.roll, n_points=len(w.used),
                            ok=w.ok, endpoints_only=w.endpoints_only, reason="; ".join(w.notes) or None,
                            length=fit.length, low_quality=w.low_quality, quality=w.quality)

    # -- 1. segment: the red mask of the region of interest, less the blobs (litter) ---------------------
    def _segment(self, w: _Work) -> None:
        s, dbg, track, rgb = self.settings, w.dbg, w.track, w.frame.rgb
        seg = s.segmentation
        roi = None
        if track is not None and track.roi is not None and w.t - track.whole_t < ROI_REFRESH:
            roi = _clip_roi(track.roi, rgb.shape)
            w.whole_t = track.whole_t
        if seg.roi_margin_px <= 0:
            mask, w.whole_t = red_mask(rgb, seg), w.t  # regions off: always the whole image
        elif roi is None:
            # the whole image, coarsely (every COARSE_PX-th pixel): the region its red lies in, with the
            # tracked region when there is one (a refresh: the rope may have reappeared elsewhere)
            dbg.searched_whole, w.whole_t = True, w.t
            found = coarse_region(rgb, seg, COARSE_PX, seg.roi_margin_px)
            if track is not None and track.roi is not None:
                found = _union(found, _clip_roi(track.roi, rgb.shape))
            if found is None:  # no red anywhere: an empty mask of the whole image, nothing more to look at
                mask = np.zeros((rgb.shape[0] // seg.stride, rgb.shape[1] // seg.stride), np.uint8)
                dbg.mask, dbg.mask_stride, w.rope_mask = mask, seg.stride, mask
                return
            else:
                mask, roi = segment_region(rgb, seg, found, seg.roi_margin_px, max(seg.roi_margin_px // 4, 2 * seg.stride))
        else:  # grown where red pixels reach its border (the rope may go on outside): perception.track
            start = roi
            mask, roi = segment_region(rgb, seg, roi, seg.roi_margin_px, max(seg.roi_margin_px // 4, 2 * seg.stride))
            w.grown = roi != start
        w.roi = dbg.roi = roi
        w.origin = (0, 0) if roi is None else roi[:2]
        dbg.mask, dbg.mask_stride = mask, seg.stride
        w.mask_depth = mask_depth(w.frame.depth, seg.stride, w.origin, mask.shape)
        w.rope_mask = mask
        q = s.quality
        if q.blob_half_width > 0:  # red regions thicker than the rope are litter (perception.classify)
            blob = blob_mask(mask, w.frame.depth, w.scale, float(w.K[0, 0]), seg.stride, w.origin,
                               q.blob_half_width, mask_depth=w.mask_depth)
            if blob is not None:
                dbg.not_rope_mask = blob
                w.rope_mask = cv2.subtract(mask, blob)

    # -- 2. cloud: the rope mask's pixels -> voxel centroids on the rope's axis, world ---------------------
    def _cloud(self, w: _Work) -> None:
        s, dbg = self.settings, w.dbg
        stride = s.segmentation.stride
        if w.mask_depth is None:  # no red at all (perception.track.coarse_region)
            w.pts_w = np.empty((0, 3))
            return
        pts_c = deproject_mask(w.rope_mask, w.frame.depth, w.scale, w.K, s.depth_min, s.depth_max, stride, w.origin,
                               mask_depth=w.mask_depth)
        w.n_pixels = len(pts_c)
        vox = to_axis(voxel_centroids(pts_c, s.voxel_size), 0.25 * math.pi * 0.5 * s.rope_diameter)
        w.pts_w = to_world(vox, w.T)
        if dbg.not_rope_mask is not None:  # the blob's points, computed only when asked for (issue 15)
            blob, md, depth, scale, K, T, origin = dbg.not_rope_mask, w.mask_depth, w.frame.depth, w.scale, w.K, w.T, w.origin
            dbg.not_rope_parts.append(lambda: to_world(voxel_centroids(deproject_mask(
                blob, depth, scale, K, s.depth_min, s.depth_max, stride, origin, mask_depth=md), s.voxel_size), T))

    # -- 3. gate: inside the ellipsoid of the rope's reach, and not on the water ---------------------------
    def _gate(self, w: _Work) -> None:
        s, dbg = self.settings, w.dbg
        g, q = s.gate, s.quality
        pts_w = w.pts_w
        # A2 is robot 2's GPS position: widen the gate by its uncertainty, so a biased A2 keeps the rope in
        gate = ellipsoid_gate(pts_w, w.a1, w.a2, s.rope_length, g.ellipsoid_margin + g.a2_sigmas * s.weights.a2_sigma)
        if q.surface_clearance > 0 and len(gate) and gate.any():
            # the water's height (the median of a sparse grid of depth pixels: red ones are too few to
            # move it); rope hangs above it, litter floats. Measured again every SURFACE_REFRESH s
            if self._surface is None or not 0.0 <= w.t - self._surface[0] <= SURFACE_REFRESH:
                self._surface = (w.t, surface_height(w.frame.depth, w.scale, w.K, w.T, step=24))
            dbg.surface_z = self._surface[1]
            if math.isfinite(dbg.surface_z):
                low = gate & (pts_w[:, 2] < dbg.surface_z + q.surface_clearance)
                if low.any():
                    dbg.not_rope_parts.append(pts_w[low])
                    gate &= ~low
        w.pts = pts_w[gate]
        dbg.points_world, dbg.gated = pts_w, gate

    # -- 4. plane: the rope's plane through A1 ----------------------------------------------------------
    def _plane(self, w: _Work) -> None:
        g, track = self.settings.gate, w.track
        plane = fit_plane_at_a1(w.pts, w.a1, w.a2, g.plane_tol, g.plane_candidates, math.radians(g.max_roll_deg),
                                warm_normal=None if track is None else track.normal,
                                warm_fraction=1.0 if track is None else WARM_SHARE * track.plane_fraction)
        w.plane = w.dbg.plane = plane
        w.rope = w.pts[plane.inliers] if len(w.pts) else w.pts
        w.psi = plane.psi
        w.a2_used = w.a2

    # -- 5. anchor: A2 located on the catenary through A1 fitted to the rope points ----------------------
    def _anchor(self, w: _Work) -> None:
        s, dbg = self.settings, w.dbg
        g, wt, L = s.gate, s.weights, s.rope_length
        plane, rope, a1, a2 = w.plane, w.rope, w.a1, w.a2
        if len(rope) < g.min_points or plane.vertical_fallback:
            return
        # locate A2 from the rope (camera, relative to A1) with the GPS as a prior (perception.anchor)
        h, v = plane_axes(plane)
        rel = rope - a1
        d2 = a2 - a1
        prior = (float(d2 @ h), float(d2 @ v))
        if prior[0] >= -1e-3:
            return

        def fallback_start(prior=prior):
            """The lowest point of a V-shaped rope of length L between A1 and the GPS A2 (the warm
            start or the RANSAC parabola normally gives the start)."""
            vertex = theta_through_vertex(0.5 * prior[0], 0.5 * (prior[1] - math.sqrt(max(L * L - prior[0] ** 2, 1e-6))))
            return initial_theta(1.0, 0.0) if vertex is None else vertex

        track = w.track
        try:
            anchor = fit_anchor(rel @ h, rel @ v, prior, L, wt.depth_sigma, wt.a2_sigma, fallback_start, g.fit_tol,
                                warm=None if track is None else track.theta,
                                warm_fraction=1.0 if track is None else WARM_SHARE * track.fit_fraction)
        except (ArithmeticError, ValueError, np.linalg.LinAlgError):
            anchor = None  # (fit_anchor guards its own overflows: a last line of defence)
        dbg.anchor = anchor
        # plausibility: the located A2 within the GPS's uncertainty region (as wide as the gate's)
        limit = g.ellipsoid_margin + max(g.a2_sigmas, 1.0) * wt.a2_sigma * math.sqrt(3.0)
        if (anchor is not None and math.isfinite(anchor.y_b) and math.isfinite(anchor.z_b)
                and anchor.y_b < -1e-3 and math.hypot(anchor.y_b - prior[0], anchor.z_b - prior[1]) <= limit):
            w.a2_used = dbg.a2_located = a1 + anchor.y_b * h + anchor.z_b * v
            w.located, w.anchor_keep = anchor, anchor.keep
            # the plane again, through A1 and the points on that catenary only (litter right under
            # the hook is near the plane and would tilt it)
            w.plane = refit_plane(plane, rope, a1, a2, anchor.keep)
            w.psi = w.plane.psi
        else:
            w.notes.append("A2 not located from the rope: GPS A2 used")

    # -- 6. fit: the shape in frame P -------------------------------------------------------------------
    def _fit(self, w: _Work) -> None:
        s = self.settings
        g, L = s.gate, s.rope_length
        rope, plane, located = w.rope, w.plane, w.located
        cp, sp = math.cos(w.psi), math.sin(w.psi)
        d = w.a2_used - w.a1
        # frame P (planner.frames.world_to_parabola): y = -x_W sin ψ + y_W cos ψ, z = z_W, from A1
        y_b, z_b = -float(d[0]) * sp + float(d[1]) * cp, float(d[2])
        if y_b > -1e-3:
            raise PlaneError("A2 is not beside A1 along the rope plane (attachments too close horizontally)")
        w.y_b, w.z_b = y_b, z_b
        anchor_note = w.notes[:]
        w.notes.clear()
        if len(rope) < g.min_points:
            w.fit = self.fitter.endpoints_only(y_b, z_b)
            w.used = rope[:0]
            w.endpoints_only = True
            reason = "no rope pixels" if w.n_pixels == 0 else f"only {len(rope)} rope points (< {g.min_points})"
            if w.n_pixels == 0 and _saturated(w.frame.rgb):
                reason = "saturated image"
            w.notes.append(reason)
        elif located is not None:
            # the shape's definition (the servo's model) applied to the located A2 (perception.anchor.model_shape):
            # no parabola-vs-catenary bias from which part of the rope happens to be in view
            a_s, b_s = model_shape(located.y_b, located.z_b, L, float(plane_axes(plane)[1][2]))
            w.fit = ParabolaFit(a_s, b_s, 0.0, _g_scalar(b_s + a_s * y_b, -a_s * y_b, -y_b), "catenary", 0.0)
            w.used = rope[located.keep]
        else:
            w.fit, keep = self._parabola(rope, w.a1, cp, sp, y_b, z_b, w.anchor_keep)
            w.used = rope[keep]
        fit = w.fit
        if fit.active == "infeasible":
            w.ok = False
            w.notes = [f"attachments {-y_b:.2f} m apart exceed the rope length band (g_hi = {self.fitter.g_hi:.2f} m)"]
        elif fit.active not in ("none", "endpoints", "catenary"):
            w.notes.append(f"constraint active: {fit.active}")
        if not w.endpoints_only:
            w.notes += anchor_note
            if plane.vertical_fallback:
                w.notes.append("plane unobservable: vertical plane through A1-A2")
        w.dbg.rope_points = w.used

    def _parabola(self, rope, a1, cp: float, sp: float, y_b: float, z_b: float, anchor_keep) -> tuple[ParabolaFit, np.ndarray]:
        """The weighted, length-banded parabola fit (perception.fit) of the rope points in frame P, trimmed
        by residual: (fit, the points kept)."""
        s = self.settings
        g = s.gate
        rel = rope - a1
        yp = rel[:, 1] * cp - rel[:, 0] * sp
        zp = rel[:, 2]
        # start from the parabola of length L through A1 and A2 (a few cm from the catenary):
        # points far from it (flying pixels, litter) do not get a say in the first fit
        # (or, when A2 was located from the rope, from the points that catenary kept: it is robust)
        if anchor_keep is not None and anchor_keep.sum() >= g.min_points:
            keep = anchor_keep.copy()
        else:
            ref = self.fitter.endpoints_only(y_b, z_b)
            keep = np.abs(zp - (ref.a * yp * yp + ref.b * yp)) < 3.0 * g.fit_tol
        if keep.sum() < g.min_points:
            keep = np.ones(len(rope), bool)
        # normal equations: the endpoints' share is fixed, the depth points' share is re-summed
        # over the points kept in each round (residual-based trimming)
        Phi = np.column_stack([yp * yp, yp, np.ones_like(yp)])
        phi_b = np.array([y_b * y_b, y_b, 1.0])
        w_m, w_p, w_d = s.weights.w_m, s.weights.w_p, s.weights.w_d
        M0 = w_p * np.outer(phi_b, phi_b)
        M0[2, 2] += w_m  # A1 at (0, 0): φ = (0, 0, 1), z = 0
        r0 = w_p * z_b * phi_b
        zz0 = w_p * z_b * z_b
        fit = None
        for _ in range(3):  # converges in 2-3 rounds: the start already excludes gross outliers
            Pk, zk = Phi[keep], zp[keep]
            fit = self.fitter.fit_normal(M0 + w_d * (Pk.T @ Pk), r0 + w_d * (Pk.T @ zk), zz0 + w_d * float(zk @ zk), y_b)
            new_keep = np.abs(zp - Phi @ np.array([fit.a, fit.b, fit.c])) < g.fit_tol
            if np.count_nonzero(new_keep != keep) <= 2 or new_keep.sum() < g.min_points:
                break
            keep = new_keep
        return fit, keep

    # -- 7. judge: the fit's quality; a fit whose rope the camera does not see is no fit ------------------
    def _judge(self, w: _Work) -> None:
        if not w.ok or w.endpoints_only:
            return
        q = self.settings.quality
        w.quality, problems = self._quality(w)
        if w.quality.support < q.min_support:
            # the camera does not see the fitted rope where it would be: these points are not the rope
            w.dbg.not_rope_parts.append(w.used)
            w.fit = self.fitter.endpoints_only(w.y_b, w.z_b)
            w.endpoints_only, w.used, w.located = True, w.rope[:0], None
            w.dbg.rope_points = w.used
            w.notes = [f"no rope: the fitted rope is seen on {100 * w.quality.support:.0f} % of its visible length"]
        elif problems:
            w.low_quality = True
            w.notes.append("low quality: " + ", ".join(problems))

    # -- 8. follow: what the next frame starts from -------------------------------------------------------
    def _follow(self, w: _Work) -> None:
        located = w.located
        if not (w.ok and located is not None and not w.low_quality and math.isfinite(located.fit_fraction)):
            return
        s = self.settings
        g, seg = s.gate, s.segmentation
        pts, plane = w.pts, w.plane
        # the next frame starts from this one: its catenary, its plane and the image region of its rope
        plane_fraction = float(np.count_nonzero(np.abs((pts - w.a1) @ plane.normal) < g.plane_tol)) / len(pts)
        roi = next_roi(w.used, w.T, w.K, w.frame.rgb.shape[:2], seg.stride, seg.roi_margin_px)
        if w.grown and roi is not None and w.roi is not None:
            # this frame's region had to grow (red at its border: litter against the rope): the next one
            # starts from the grown region, not from the rope's again (it would grow the same way)
            roi = _union(roi, w.roi)
        self._track = Track(w.t, located.theta, located.fit_fraction, plane.normal, plane_fraction, roi,
                            w.whole_t if math.isfinite(w.whole_t) else w.t)

    def _quality(self, w: _Work) -> tuple[Quality, list[str]]:
        """The fit's Quality and the thresholds it fails (settings.QualitySettings), as words."""
        s = self.settings
        q = s.quality
        a1, a2, a2_used, psi, plane, located, fit, used, y_b = (w.a1, w.a2, w.a2_used, w.psi, w.plane, w.located,
                                                                 w.fit, w.used, w.y_b)
        h, v = plane_axes(plane)
        # the fitted rope, A1 to A2, in the world: the located catenary, or the fitted parabola in frame P
        ys = _UNIT[N_SUPPORT] * y_b
        if located is not None:
            zs = curve(located.theta, ys)[0]
            pred = a1 + ys[:, None] * h + zs[:, None] * v
            rms = located.rms
        else:
            cp, sp = math.cos(psi), math.sin(psi)
            yt = np.array([-sp, cp, 0.0])  # y_T (planner.frames.tool_y_axis)
            pred = a1 + ys[:, None] * yt
            pred[:, 2] += fit.a * ys * ys + fit.b * ys + fit.c
            if len(used):
                rel = used - a1
                yu = rel[:, 1] * cp - rel[:, 0] * sp
                rms = float(np.sqrt(np.mean((rel[:, 2] - (fit.a * yu * yu + fit.b * yu + fit.c)) ** 2)))
            else:
                rms = math.nan
        frame = w.frame
        radius = max(2, int(round(3.0 * float(w.K[0, 0]) / 615.0)))
        seen, contra = rope_support(pred, frame.rgb, frame.depth, w.scale, w.K, w.T, self._is_red, s.depth_min, radius)
        support = seen / (seen + contra) if seen + contra >= 6 else math.nan
        # time: the estimate's offset from what the robots' positions imply (ψ of A1 -> A2 from the GPS;
        # the located A2 from robot 2's GPS) changes slowly (a GPS bias, the wind's swing); a jump of
        # it between frames is a fit that changed what it explains (litter), not a rope that moved (the
        # robots' own motion is taken out)
        d = a1 - a2
        offset = (_wrap(psi - math.atan2(-float(d[0]), float(d[1]))), a2_used - a2)
        jump_deg = jump_a2 = math.nan
        last, t = self._last, w.t
        if last is not None and math.isfinite(t) and 0.0 <= t - last[0] <= JUMP_MAX_GAP:
            jump_deg = math.degrees(abs(_wrap(offset[0] - last[1])))
            jump_a2 = _norm3(offset[1] - last[2])
        self._offset = (t, *offset)
        # the rope's length the kept points span (arc length along the fitted curve between the
        # outermost ones): a short piece, e.g. the rope mostly out of view, does not fix its shape
        if len(used):
            step = pred[1:] - pred[:-1]
            arc = np.empty(len(pred))
            arc[0] = 0.0
            np.cumsum(np.sqrt(np.einsum("ij,ij->i", step, step)), out=arc[1:])
            yu = (used - a1) @ h
            span = float(np.interp(-float(yu.min()), -ys, arc) - np.interp(-float(yu.max()), -ys, arc))
        else:
            span = 0.0
        quality = Quality(support=support, inlier_share=len(used) / max(len(w.pts), 1), rms=rms, span=span,
                          a2_offset=_norm3(a2_used - a2) if located is not None else math.nan,
                          jump_deg=jump_deg, jump_a2=jump_a2, surface_z=w.dbg.surface_z)
        problems = []
        if quality.inlier_share < q.min_inlier_share:
            problems.append(f"{100 * quality.inlier_share:.0f} % of the gated points on the rope")
        if span < q.min_span:
            problems.append(f"the rope seen over {100 * span:.0f} cm only")
        if not quality.rms <= q.max_rms:
            problems.append(f"residual {100 * quality.rms:.1f} cm")
        if jump_deg > q.max_jump_deg or jump_a2 > q.max_jump_a2:
            problems.append(f"jump from the previous frame (ψ {jump_deg:.1f}°, A2 {100 * jump_a2:.0f} cm)")
        return quality, problems


_UNIT = {N_SUPPORT: np.linspace(0.0, 1.0, N_SUPPORT)}  # the support's samples along the rope, 0 (A1) to 1 (A2)
COARSE_PX = 8  # a cold frame looks at the whole image on every COARSE_PX-th pixel first (of a 640 px wide one)


def _wrap(angle: float) -> float:
    """planner.frames.wrap_angle for a Python float: [-π, π)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _norm3(v: np.ndarray) -> float:
    x, y, z = v.tolist()
    return math.sqrt(x * x + y * y + z * z)


def _union(a: Roi | None, b: Roi | None) -> Roi | None:
    if a is None or b is None:
        return a if b is None else b
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


def _clip_roi(roi: Roi, shape) -> Roi | None:
    """`roi` within an image of `shape` (a camera may change resolution); None if nothing is left."""
    u0, v0, u1, v1 = roi
    u1, v1 = min(u1, shape[1]), min(v1, shape[0])
    return (u0, v0, u1, v1) if u1 > u0 and v1 > v0 else None


def _is_number(v) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def _saturated(rgb: np.ndarray) -> bool:
    """More than half of the image (sampled) at full brightness on every channel."""
    h, w = rgb.shape[0] // 8, rgb.shape[1] // 8
    if h == 0 or w == 0:
        return False
    sample = cv2.resize(rgb[:8 * h, :8 * w], (w, h), interpolation=cv2.INTER_NEAREST)  # pixel (8i, 8j)
    return cv2.countNonZero(cv2.inRange(sample, (250, 250, 250), (255, 255, 255))) > 0.5 * h * w


class FilteredPipeline:
    """A RopePipeline followed by a ShapeKalman: `process` returns (raw, filtered)."""

    def __init__(self, settings: PerceptionSettings | None = None):
        self.pipeline = RopePipeline(settings)
        self.kalman = ShapeKalman(self.pipeline.settings.kalman)

    def process(self, frame: Frame) -> tuple[RopeEstimate, RopeEstimate]:
        raw = self.pipeline.process(frame)
        return raw, self.kalman.update(raw)
