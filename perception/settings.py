"""Perception settings: every threshold, gate, weight and noise of the rope estimator in one place.

The robot config embeds them under a ``perception:`` key; every key is optional (defaults below)
and read through `planner.validate.Section`, so a typo or an out-of-range value is an error naming
the file and the dotted key, e.g. ``robot1.yaml: perception.weights.w_d: must be > 0, got -1``.

    perception:
      rope_length: 2.8                  # L [m]; the .npz file's rope_length overrides it
      segmentation: {hue_low_max: 10, hue_high_min: 170, sat_min: 120, val_min: 60, open_px: 0, stride: 2,
                     roi_margin_px: 64}  # segment the last frame's rope region grown by this; 0: whole image
      depth: {min: 0.2, max: 6.0}       # valid depth range [m]
      voxel_size: 0.01                  # [m], voxel grid in the camera frame
      gate: {ellipsoid_margin: 0.05, plane_tol: 0.03, fit_tol: 0.05, min_points: 8, plane_candidates: 48,
             max_roll_deg: 30.0, a2_sigmas: 2.0}   # margin widened by a2_sigmas·a2_sigma
      weights: {w_m: 100.0, w_d: 1.0, w_p: 100.0,      # parabola fit: A1, depth points, located A2
                depth_sigma: 0.01, a2_sigma: 0.2}      # [m] 1-σ: rope point (camera), A2 (robot 2's GPS)
      length_band: [0.9, 1.1]           # 0.9 L <= g <= 1.1 L
      quality: {blob_half_width: 0.02, surface_clearance: 0.03, min_support: 0.7, min_inlier_share: 0.25,
                max_rms: 0.025, max_jump_deg: 10.0, max_jump_a2: 0.15, min_span: 0.2}   # rope or not rope
      camera:                           # robot-1 body (x forward, y left, z up) -> camera (OpenCV axes)
        translation: [0.05, -0.05, -0.05]
        pan_deg: -90.0                  # -90: looking to the robot's right, towards robot 2
        tilt_deg: 45.0                  # down
        # matrix: [[...4x4...]]         # a hand-eye calibration result overrides the three above
      kalman: {q_a: 0.5, q_b: 0.5, q_psi: 0.05, r_a: 0.01, r_b: 0.01, r_psi: 2.5e-5, endpoints_only_scale: 100.0}
      realsense: {width: 640, height: 480, fps: 30, serial: null}
      synthetic: {width: 640, height: 480, fx: 615.0, fy: 615.0, cx: 320.0, cy: 240.0,
                  rope_diameter: 0.016, depth_noise: 0.0025, dropout: 0.02, mixed_pixels: 0.5,
                  glints: 60, hook_length: 0.10}

Frames: the body frame of robot 1 has x forward (the direction of travel, yaw ψ), y left, z up, like
the world frame W (DESIGN.md §2). The camera frame has OpenCV axes (x right, y down, z forward).
``T_body_camera`` maps camera coordinates to body coordinates.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.validate import InputError, Section, check_array


@dataclass(frozen=True)
class SegmentationSettings:
    """HSV thresholds in OpenCV units (hue 0..180, saturation and value 0..255). Red wraps at 0/180:
    a pixel is red when hue <= hue_low_max or hue >= hue_high_min (and S, V above their minima)."""

    hue_low_max: int = 10
    hue_high_min: int = 170
    sat_min: int = 120
    val_min: int = 60
    open_px: int = 0  # morphological opening kernel [px]; 0 = off (the gate does the cleaning)
    stride: int = 2  # segment every stride-th pixel and row (2: 4x fewer pixels; the rope stays >= 3 px wide to ~2.5 m)
    # after a frame that located the rope, the next one segments only the image region of its rope
    # grown by this many pixels (perception.track; ~0.1 m at 1 m with fx 615): the rope moves a few
    # pixels per frame at 30 Hz. 0: the whole image every frame
    roi_margin_px: int = 64


@dataclass(frozen=True)
class GateSettings:
    """Physical gates (DESIGN.md §5) and robust-fit tolerances, metres."""

    ellipsoid_margin: float = 0.05  # rope points satisfy |p-A1| + |p-A2| <= L + margin
    plane_tol: float = 0.03  # inlier distance to the rope plane
    fit_tol: float = 0.05  # residual beyond which a depth point is dropped from the parabola fit
    min_points: int = 8  # fewer rope points than this: endpoints-only estimate
    plane_candidates: int = 48  # candidate planes through A1 tried by the constrained RANSAC
    max_roll_deg: float = 30.0  # candidate rope planes tilted more than this from vertical are discarded
    a2_sigmas: float = 2.0  # the ellipsoid's margin is widened by a2_sigmas·weights.a2_sigma (GPS error of A2)


@dataclass(frozen=True)
class Weights:
    """How much each source is trusted.

    depth_sigma and a2_sigma [m] are the 1-σ errors of a rope point measured by robot 1's camera
    (relative to A1) and of A2 from robot 2's GPS (~0.02 RTK, 0.2-1 plain GPS). They weight the
    catenary fit that locates A2 (perception.anchor): the GPS position of A2 is a prior of weight
    1/a2_sigma² against 1/depth_sigma² per rope point, so with enough rope in view the points decide.
    w_m, w_d, w_p weight the final parabola fit through A1, the depth points and that located A2
    (the endpoints are pinned, as in the shape's definition: DESIGN.md §5, docs/decisions.md)."""

    w_m: float = 100.0
    w_d: float = 1.0
    w_p: float = 100.0
    depth_sigma: float = 0.01
    a2_sigma: float = 0.2


@dataclass(frozen=True)
class QualitySettings:
    """Rope or not rope (perception.classify) and when an estimate is not to be trusted (perception.pipeline).

    blob_half_width [m]: a red region wider than twice this somewhere is litter, not rope (the rope's
    radius is ~1 cm); 0 turns the image cue off. surface_clearance [m]: points this close to the water
    (its height measured from the depth image) are not rope; 0: off. min_support: a fit whose rope,
    projected into the image, is seen on less than this share of its visible length (the camera sees
    the water behind it instead) is not the rope: the estimate is endpoints-only. min_inlier_share:
    fewer of the gated points on the fitted rope, max_rms [m]: a larger RMS distance of its points,
    max_jump_deg / max_jump_a2: a change [°] of the yaw's offset from A1 -> A2, or [m] of the located
    A2's offset from robot 2's GPS, from the previous frame (≤ 0.2 s before) beyond these, min_span [m]: the kept points spanning less of the rope's length
    (the rope mostly out of view or hidden): the estimate is flagged low quality (the servo freezes)."""

    blob_half_width: float = 0.02
    surface_clearance: float = 0.03
    min_support: float = 0.7
    min_inlier_share: float = 0.25
    max_rms: float = 0.025
    max_jump_deg: float = 10.0
    max_jump_a2: float = 0.15
    min_span: float = 0.2


@dataclass(frozen=True)
class KalmanSettings:
    """Constant-velocity Kalman filter on (a, b, ψ): q_* are white-acceleration spectral densities
    [unit²/s³], r_* measurement variances [unit²]; endpoints-only estimates get r·endpoints_only_scale."""

    q_a: float = 0.5
    q_b: float = 0.5
    q_psi: float = 0.05
    r_a: float = 0.01
    r_b: float = 0.01
    r_psi: float = 2.5e-5
    endpoints_only_scale: float = 100.0


@dataclass(frozen=True)
class RealSenseSettings:
    width: int = 640
    height: int = 480
    fps: int = 30
    serial: str | None = None


@dataclass(frozen=True)
class SyntheticSettings:
    """The synthetic RGB-D camera (tests, simulation): pinhole intrinsics [px] and the sensor's defects."""

    width: int = 640
    height: int = 480
    fx: float = 615.0
    fy: float = 615.0
    cx: float = 320.0
    cy: float = 240.0
    rope_diameter: float = 0.016  # m
    depth_noise: float = 0.0025  # σ_z = depth_noise · z² [m], z in m (RealSense-like)
    dropout: float = 0.02  # probability of a missing depth pixel
    mixed_pixels: float = 0.5  # probability that an edge pixel of the rope gets a mixed depth
    glints: int = 60  # specular glints on water per frame
    hook_length: float = 0.10  # m, the hook tool hanging from the rope's middle
    depth_scale: float = 0.001  # m per depth unit

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def camera_transform(translation=(0.05, -0.05, -0.05), pan: float = -math.pi / 2, tilt: float = math.pi / 4) -> np.ndarray:
    """T_body_camera (4,4) for a camera at `translation` (body, m), panned by `pan` about body z
    (rad, +left; -π/2 looks to the robot's right) and tilted down by `tilt` (rad).

    The camera's optical axis (OpenCV z) is f = cos(tilt)·h - sin(tilt)·e_z with h = (cos pan, sin pan, 0);
    its x axis (image right) is horizontal and to the right of the view direction, x = h × e_z;
    its y axis (image down) completes the right-handed triad, y = z × x.
    """
    h = np.array([math.cos(pan), math.sin(pan), 0.0])
    e_z = np.array([0.0, 0.0, 1.0])
    z_c = math.cos(tilt) * h - math.sin(tilt) * e_z
    x_c = np.cross(h, e_z)  # right of the view direction, horizontal
    y_c = np.cross(z_c, x_c)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x_c, y_c, z_c])
    T[:3, 3] = np.asarray(translation, dtype=float)
    return T


@dataclass(frozen=True)
class PerceptionSettings:
    rope_length: float = 2.8
    segmentation: SegmentationSettings = field(default_factory=SegmentationSettings)
    depth_min: float = 0.2
    depth_max: float = 6.0
    voxel_size: float = 0.01
    gate: GateSettings = field(default_factory=GateSettings)
    weights: Weights = field(default_factory=Weights)
    length_band: tuple[float, float] = (0.9, 1.1)
    T_body_camera: np.ndarray = field(default_factory=camera_transform)
    kalman: KalmanSettings = field(default_factory=KalmanSettings)
    realsense: RealSenseSettings = field(default_factory=RealSenseSettings)
    synthetic: SyntheticSettings = field(default_factory=SyntheticSettings)
    quality: QualitySettings = field(default_factory=QualitySettings)

    def replace(self, **changes) -> "PerceptionSettings":
        import dataclasses

        return dataclasses.replace(self, **changes)

    @classmethod
    def from_section(cls, s: Section) -> "PerceptionSettings":
        """Read and validate a ``perception:`` mapping; calls ``s.done()`` (unknown keys are errors)."""
        d = cls()
        rope_length = s.number("rope_length", d.rope_length, min=0.1, max=100.0)

        seg = s.section("segmentation", {})
        ds = d.segmentation
        segmentation = SegmentationSettings(
            hue_low_max=seg.number("hue_low_max", ds.hue_low_max, min=0, max=180, integer=True),
            hue_high_min=seg.number("hue_high_min", ds.hue_high_min, min=0, max=180, integer=True),
            sat_min=seg.number("sat_min", ds.sat_min, min=0, max=255, integer=True),
            val_min=seg.number("val_min", ds.val_min, min=0, max=255, integer=True),
            open_px=seg.number("open_px", ds.open_px, min=0, max=15, integer=True),
            stride=seg.number("stride", ds.stride, min=1, max=8, integer=True),
            roi_margin_px=seg.number("roi_margin_px", ds.roi_margin_px, min=0, max=10000, integer=True),
        )
        seg.done()

        dep = s.section("depth", {})
        depth_min = dep.number("min", d.depth_min, min=0.0)
        depth_max = dep.number("max", d.depth_max, min=0.0, min_exclusive=True)
        if depth_max <= depth_min:
            raise dep.error("max", f"must be > depth.min ({depth_min:g}), got {depth_max:g}")
        dep.done()

        voxel_size = s.number("voxel_size", d.voxel_size, min=1e-4, max=0.5)

        g = s.section("gate", {})
        dg = d.gate
        gate = GateSettings(
            ellipsoid_margin=g.number("ellipsoid_margin", dg.ellipsoid_margin, min=0.0, max=2.0),
            plane_tol=g.number("plane_tol", dg.plane_tol, min=0.0, min_exclusive=True, max=1.0),
            fit_tol=g.number("fit_tol", dg.fit_tol, min=0.0, min_exclusive=True, max=1.0),
            min_points=g.number("min_points", dg.min_points, min=1, max=100000, integer=True),
            plane_candidates=g.number("plane_candidates", dg.plane_candidates, min=1, max=10000, integer=True),
            max_roll_deg=g.number("max_roll_deg", dg.max_roll_deg, min=0.0, min_exclusive=True, max=89.0),
            a2_sigmas=g.number("a2_sigmas", dg.a2_sigmas, min=0.0, max=10.0),
        )
        g.done()

        w = s.section("weights", {})
        dw = d.weights
        weights = Weights(
            w_m=w.number("w_m", dw.w_m, min=0.0, min_exclusive=True),
            w_d=w.number("w_d", dw.w_d, min=0.0, min_exclusive=True),
            w_p=w.number("w_p", dw.w_p, min=0.0, min_exclusive=True),
            depth_sigma=w.number("depth_sigma", dw.depth_sigma, min=0.0, min_exclusive=True, max=1.0),
            a2_sigma=w.number("a2_sigma", dw.a2_sigma, min=0.0, min_exclusive=True, max=100.0),
        )
        w.done()

        q = s.section("quality", {})
        dq = d.quality
        quality = QualitySettings(
            blob_half_width=q.number("blob_half_width", dq.blob_half_width, min=0.0, max=1.0),
            surface_clearance=q.number("surface_clearance", dq.surface_clearance, min=0.0, max=1.0),
            min_support=q.number("min_support", dq.min_support, min=0.0, max=1.0),
            min_inlier_share=q.number("min_inlier_share", dq.min_inlier_share, min=0.0, max=1.0),
            max_rms=q.number("max_rms", dq.max_rms, min=0.0, min_exclusive=True, max=1.0),
            max_jump_deg=q.number("max_jump_deg", dq.max_jump_deg, min=0.0, min_exclusive=True, max=180.0),
            max_jump_a2=q.number("max_jump_a2", dq.max_jump_a2, min=0.0, min_exclusive=True, max=100.0),
            min_span=q.number("min_span", dq.min_span, min=0.0, max=100.0),
        )
        q.done()

        band = s.vector("length_band", 2, list(d.length_band))
        if not (0.0 < band[0] <= 1.0 <= band[1]):
            raise s.error("length_band", f"must be [low, high] with 0 < low <= 1 <= high, got {band.tolist()}")

        cam = s.section("camera", {})
        if cam.has("matrix"):
            T = check_array(cam.raw("matrix"), (4, 4), cam.key_path("matrix"), s.source)
            R = T[:3, :3]
            if not np.allclose(R @ R.T, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
                raise cam.error("matrix", "must be a rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)")
            for k in ("translation", "pan_deg", "tilt_deg"):
                if cam.has(k):
                    raise cam.error(k, "cannot be combined with camera.matrix")
        else:
            T = camera_transform(
                cam.vector("translation", 3, [0.05, -0.05, -0.05]),
                math.radians(cam.number("pan_deg", -90.0, min=-180.0, max=180.0)),
                math.radians(cam.number("tilt_deg", 45.0, min=-90.0, max=90.0)),
            )
        cam.done()

        k = s.section("kalman", {})
        dk = d.kalman
        pos = dict(min=0.0, min_exclusive=True)
        kalman = KalmanSettings(**{f: k.number(f, getattr(dk, f), **pos) for f in
                                   ("q_a", "q_b", "q_psi", "r_a", "r_b", "r_psi", "endpoints_only_scale")})
        k.done()

        rs = s.section("realsense", {})
        realsense = RealSenseSettings(
            width=rs.number("width", 640, min=16, max=4096, integer=True),
            height=rs.number("height", 480, min=16, max=4096, integer=True),
            fps=rs.number("fps", 30, min=1, max=300, integer=True),
            serial=rs.string("serial", None),
        )
        rs.done()

        sy = s.section("synthetic", {})
        dsy = d.synthetic
        synthetic = SyntheticSettings(
            width=sy.number("width", dsy.width, min=16, max=4096, integer=True),
            height=sy.number("height", dsy.height, min=16, max=4096, integer=True),
            fx=sy.number("fx", dsy.fx, min=1.0),
            fy=sy.number("fy", dsy.fy, min=1.0),
            cx=sy.number("cx", dsy.cx),
            cy=sy.number("cy", dsy.cy),
            rope_diameter=sy.number("rope_diameter", dsy.rope_diameter, min=0.0, min_exclusive=True, max=0.5),
            depth_noise=sy.number("depth_noise", dsy.depth_noise, min=0.0, max=1.0),
            dropout=sy.number("dropout", dsy.dropout, min=0.0, max=1.0),
            mixed_pixels=sy.number("mixed_pixels", dsy.mixed_pixels, min=0.0, max=1.0),
            glints=sy.number("glints", dsy.glints, min=0, max=100000, integer=True),
            hook_length=sy.number("hook_length", dsy.hook_length, min=0.0, max=2.0),
            depth_scale=sy.number("depth_scale", dsy.depth_scale, min=1e-6, max=1.0),
        )
        sy.done()
        s.done()
        return cls(rope_length, segmentation, depth_min, depth_max, voxel_size, gate, weights,
                   (float(band[0]), float(band[1])), T, kalman, realsense, synthetic, quality)

    @classmethod
    def from_yaml(cls, path) -> "PerceptionSettings":
        """The ``perception:`` key of a YAML file (e.g. config/robot1.yaml); other keys are not read."""
        top = Section.from_yaml(path)
        if not top.has("perception"):
            raise InputError("has no 'perception' key", "perception", path)
        return cls.from_section(top.section("perception"))
