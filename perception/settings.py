"""Perception settings: every threshold, gate, weight and noise of the rope estimator in one place.

The robot config embeds them under a ``perception:`` key; every key is optional (defaults below)
and read through `planner.validate.Section`, so a typo or an out-of-range value is an error naming
the file and the dotted key, e.g. ``robot1.yaml: perception.weights.w_d: must be > 0, got -1``.

    perception:
      rope_length: 2.8                  # L [m]; the .npz file's rope_length overrides it
      segmentation: {hue_low_max: 10, hue_high_min: 170, sat_min: 120, val_min: 60, open_px: 0, stride: 4,
                     roi_margin_px: 64}  # segment the last frame's rope region grown by this; 0: whole image
      depth: {min: 0.2, max: 6.0}       # valid depth range [m]
      voxel_size: 0.01                  # [m], voxel grid in the camera frame
      rope_diameter: 0.016              # [m] as the camera sees it: its points lie on the rope's near side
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
from dataclasses import dataclass

import numpy as np

from perception.litter import LitterDetectorSettings
from planner.declare import read_settings, setting
from planner.validate import InputError, Section, check_array


@dataclass(frozen=True)
class SegmentationSettings:
    """HSV thresholds in OpenCV units (hue 0..180, saturation and value 0..255). Red wraps at 0/180:
    a pixel is red when hue <= hue_low_max or hue >= hue_high_min (and S, V above their minima)."""

    hue_low_max: int = setting(10, "red: hue <= this (or >= hue_high_min)", min=0, max=180)
    hue_high_min: int = setting(170, "red: hue >= this (or <= hue_low_max)", min=0, max=180)
    sat_min: int = setting(120, "minimum saturation", min=0, max=255)
    val_min: int = setting(60, "minimum value", min=0, max=255)
    open_px: int = setting(0, "morphological opening kernel; 0 = off (the gate does the cleaning)", unit="px",
                           min=0, max=15)
    stride: int = setting(4, "segment every stride-th pixel and row of a 640 px wide image (4: 16x fewer pixels; "
                             "a 12 mm rope is 3.7 px wide at 2 m, hit on most sampled rows)", min=1, max=8)
    # after a frame that located the rope, the next one segments only the image region of its rope
    # grown by this many pixels (perception.track; ~0.1 m at 1 m with fx 615): the rope moves a few
    # pixels per frame at 30 Hz. 0: the whole image every frame
    roi_margin_px: int = setting(64, "segment only the last frame's rope region grown by this; 0: the whole image",
                                 unit="px", min=0, max=10000)

@dataclass(frozen=True)
class GateSettings:
    """Physical gates (DESIGN.md §5) and robust-fit tolerances, metres."""

    ellipsoid_margin: float = setting(0.05, "rope points satisfy |p-A1| + |p-A2| <= L + margin", unit="m",
                                      min=0.0, max=2.0)
    plane_tol: float = setting(0.03, "inlier distance to the rope plane", unit="m", min=0.0, min_exclusive=True,
                               max=1.0)
    fit_tol: float = setting(0.05, "residual beyond which a depth point is dropped from the parabola fit", unit="m",
                             min=0.0, min_exclusive=True, max=1.0)
    min_points: int = setting(8, "fewer rope points than this: endpoints-only estimate", min=1, max=100000)
    plane_candidates: int = setting(48, "candidate planes through A1 tried by the constrained RANSAC", min=1,
                                    max=10000)
    max_roll_deg: float = setting(30.0, "candidate rope planes tilted more than this from vertical are discarded",
                                  unit="deg", min=0.0, min_exclusive=True, max=89.0)
    a2_sigmas: float = setting(2.0, "the ellipsoid's margin is widened by a2_sigmas·weights.a2_sigma (GPS error "
                                    "of A2)", min=0.0, max=10.0)

@dataclass(frozen=True)
class Weights:
    """How much each source is trusted.

    depth_sigma and a2_sigma [m] are the 1-σ errors of a rope point measured by robot 1's camera
    (relative to A1) and of A2 from robot 2's GPS (~0.02 RTK, 0.2-1 plain GPS). They weight the
    catenary fit that locates A2 (perception.anchor): the GPS position of A2 is a prior of weight
    1/a2_sigma² against 1/depth_sigma² per rope point, so with enough rope in view the points decide.
    w_m, w_d, w_p weight the final parabola fit through A1, the depth points and that located A2
    (the endpoints are pinned, as in the shape's definition: DESIGN.md §5, docs/decisions.md)."""

    w_m: float = setting(100.0, "weight of A1 in the parabola fit", min=0.0, min_exclusive=True)
    w_d: float = setting(1.0, "weight of each depth point in the parabola fit", min=0.0, min_exclusive=True)
    w_p: float = setting(100.0, "weight of the located A2 in the parabola fit", min=0.0, min_exclusive=True)
    depth_sigma: float = setting(0.01, "1-σ error of a rope point measured by the camera (relative to A1)",
                                 unit="m", min=0.0, min_exclusive=True, max=1.0)
    a2_sigma: float = setting(0.2, "1-σ error of A2 from robot 2's GPS (~0.02 RTK, 0.2-1 plain GPS)", unit="m",
                              min=0.0, min_exclusive=True, max=100.0)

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

    blob_half_width: float = setting(0.02, "a red region wider than twice this is litter, not rope; 0: off",
                                     unit="m", min=0.0, max=1.0)
    surface_clearance: float = setting(0.03, "points this close to the water are not rope; 0: off", unit="m",
                                       min=0.0, max=1.0)
    min_support: float = setting(0.7, "share of the fitted rope's visible length it must be seen on", min=0.0,
                                 max=1.0)
    min_inlier_share: float = setting(0.25, "fewer of the gated points on the fitted rope: low quality", min=0.0,
                                      max=1.0)
    max_rms: float = setting(0.025, "larger RMS distance of the rope's points: low quality", unit="m", min=0.0,
                             min_exclusive=True, max=1.0)
    max_jump_deg: float = setting(10.0, "larger change of the yaw's offset from the previous frame: low quality",
                                  unit="deg", min=0.0, min_exclusive=True, max=180.0)
    max_jump_a2: float = setting(0.15, "larger change of the located A2's offset from the GPS: low quality",
                                 unit="m", min=0.0, min_exclusive=True, max=100.0)
    min_span: float = setting(0.2, "kept points spanning less of the rope's length: low quality", unit="m",
                              min=0.0, max=100.0)

@dataclass(frozen=True)
class KalmanSettings:
    """Constant-velocity Kalman filter on (a, b, ψ): q_* are white-acceleration spectral densities
    [unit²/s³], r_* measurement variances [unit²]; endpoints-only estimates get r·endpoints_only_scale."""

    q_a: float = setting(0.5, "white-acceleration spectral density of a", unit="1/m²/s³", min=0.0, min_exclusive=True)
    q_b: float = setting(0.5, "white-acceleration spectral density of b", unit="1/s³", min=0.0, min_exclusive=True)
    q_psi: float = setting(0.05, "white-acceleration spectral density of ψ", unit="rad²/s³", min=0.0, min_exclusive=True)
    r_a: float = setting(0.01, "measurement variance of a", unit="1/m²", min=0.0, min_exclusive=True)
    r_b: float = setting(0.01, "measurement variance of b", min=0.0, min_exclusive=True)
    r_psi: float = setting(2.5e-5, "measurement variance of ψ", unit="rad²", min=0.0, min_exclusive=True)
    endpoints_only_scale: float = setting(100.0, "endpoints-only estimates get r·this", min=0.0, min_exclusive=True)

@dataclass(frozen=True)
class RealSenseSettings:
    width: int = setting(640, "colour and depth stream width", unit="px", min=16, max=4096)
    height: int = setting(480, "colour and depth stream height", unit="px", min=16, max=4096)
    fps: int = setting(30, "frame rate", unit="Hz", min=1, max=300)
    serial: str | None = setting(None, "the camera's serial number; null: the only one connected")

@dataclass(frozen=True)
class SyntheticSettings:
    """The synthetic RGB-D camera (tests, simulation): pinhole intrinsics [px] and the sensor's defects."""

    width: int = setting(640, "image width", unit="px", min=16, max=4096)
    height: int = setting(480, "image height", unit="px", min=16, max=4096)
    fx: float = setting(615.0, "focal length x", unit="px", min=1.0)
    fy: float = setting(615.0, "focal length y", unit="px", min=1.0)
    cx: float = setting(320.0, "principal point x", unit="px")
    cy: float = setting(240.0, "principal point y", unit="px")
    rope_diameter: float = setting(0.016, "rope diameter", unit="m", min=0.0, min_exclusive=True, max=0.5)
    depth_noise: float = setting(0.0025, "σ_z = depth_noise · z² (RealSense-like)", unit="1/m", min=0.0, max=1.0)
    dropout: float = setting(0.02, "probability of a missing depth pixel", min=0.0, max=1.0)
    mixed_pixels: float = setting(0.5, "probability that an edge pixel of the rope gets a mixed depth", min=0.0,
                                  max=1.0)
    glints: int = setting(60, "specular glints on water per frame", min=0, max=100000)
    hook_length: float = setting(0.10, "the hook tool hanging from the rope's middle", unit="m", min=0.0, max=2.0)
    depth_scale: float = setting(0.001, "m per depth unit", unit="m", min=1e-6, max=1.0)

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


def _camera_mount(section: Section, key: str) -> np.ndarray:
    """T_body_camera from `camera:` — translation [m], pan_deg, tilt_deg, or a calibrated 4x4 matrix."""
    with section.section(key, {}) as cam:
        if cam.has("matrix"):
            T = check_array(cam.raw("matrix"), (4, 4), cam.key_path("matrix"), section.source)
            R = T[:3, :3]
            if not np.allclose(R @ R.T, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
                raise cam.error("matrix", "must be a rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)")
            for k in ("translation", "pan_deg", "tilt_deg"):
                if cam.has(k):
                    raise cam.error(k, "cannot be combined with camera.matrix")
            return T
        return camera_transform(
            cam.vector("translation", 3, [0.05, -0.05, -0.05]),
            math.radians(cam.number("pan_deg", -90.0, min=-180.0, max=180.0)),
            math.radians(cam.number("tilt_deg", 45.0, min=-90.0, max=90.0)),
        )


@dataclass(frozen=True)
class PerceptionSettings:
    """The rope estimator's settings (robot config, section `perception`)."""

    rope_length: float = setting(2.8, "L; the .npz file's rope_length overrides it", unit="m", min=0.1, max=100.0)
    segmentation: SegmentationSettings = setting(doc="HSV thresholds (OpenCV units)", factory=SegmentationSettings)
    depth_min: float = setting(0.2, "valid depth range, lower end", unit="m", key="depth.min", min=0.0)
    depth_max: float = setting(6.0, "valid depth range, upper end", unit="m", key="depth.max", min=0.0,
                               min_exclusive=True)
    voxel_size: float = setting(0.01, "voxel grid in the camera frame", unit="m", min=1e-4, max=0.5)
    gate: GateSettings = setting(doc="physical gates and robust-fit tolerances", factory=GateSettings)
    weights: Weights = setting(doc="how much each source is trusted", factory=Weights)
    length_band: tuple[float, float] = setting((0.9, 1.1), "[low, high]: low·L <= fitted length <= high·L", n=2)
    T_body_camera: np.ndarray = setting(doc="robot-1 body (x forward, y left, z up) -> camera (OpenCV axes): "
                                            "translation [m] (default [0.05, -0.05, -0.05]), pan_deg (-90: to the "
                                            "robot's right), tilt_deg (45: down), or matrix: a 4x4 hand-eye "
                                            "calibration", key="camera", parse=_camera_mount,
                                        kind="mapping {translation, pan_deg, tilt_deg} or {matrix}",
                                        factory=camera_transform)
    kalman: KalmanSettings = setting(doc="constant-velocity Kalman filter on (a, b, ψ)", factory=KalmanSettings)
    realsense: RealSenseSettings = setting(doc="the RealSense D415 streams", factory=RealSenseSettings)
    synthetic: SyntheticSettings = setting(doc="the synthetic RGB-D camera (tests, simulation)",
                                           factory=SyntheticSettings)
    quality: QualitySettings = setting(doc="rope or not rope, and when an estimate is not to be trusted",
                                       factory=QualitySettings)
    litter: LitterDetectorSettings = setting(doc="floating litter in the frames, located on the water (perception.litter)",
                                             factory=LitterDetectorSettings)
    # The camera measures the rope's near surface; its axis lies π/4·radius farther along the ray on
    # average over the rope's width (perception.cloud.to_axis). Not a constant of the plan (which
    # carries length, mass, hook, attachment): only the camera's points depend on it
    rope_diameter: float = setting(0.016, "the rope's thickness as the camera sees it (its points are moved "
                                   "from the near surface onto the axis); 0: no correction", unit="m", min=0.0, max=0.2)

    @classmethod
    def _check(cls, v: dict, section: Section) -> None:
        if v["depth_max"] <= v["depth_min"]:
            raise section.error("depth.max", f"must be > depth.min ({v['depth_min']:g}), got {v['depth_max']:g}")
        band = v["length_band"]
        if not (0.0 < band[0] <= 1.0 <= band[1]):
            raise section.error("length_band", f"must be [low, high] with 0 < low <= 1 <= high, got {list(band)}")

    def replace(self, **changes) -> "PerceptionSettings":
        import dataclasses

        return dataclasses.replace(self, **changes)

    @classmethod
    def from_section(cls, s: Section) -> "PerceptionSettings":
        """Read and validate a ``perception:`` mapping; calls ``s.done()`` (unknown keys are errors)."""
        return read_settings(cls, s)

    @classmethod
    def from_yaml(cls, path) -> "PerceptionSettings":
        """The ``perception:`` key of a YAML file (e.g. config/robot1.yaml); other keys are not read."""
        top = Section.from_yaml(path)
        if not top.has("perception"):
            raise InputError("has no 'perception' key", "perception", path)
        return cls.from_section(top.section("perception"))
