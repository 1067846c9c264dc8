"""A synthetic RGB-D camera: renders the rope the way robot 1's RealSense sees it.

The rope is the **catenary** of the given length and mass between the two attachment points
(planner/catenary.py), not a parabola, so the estimator's model error is real. Scene, world frame W:

- ground plane z = 0: water (grey-blue ripples, specular glints that saturate colour and drop depth)
  or grass (green texture);
- litter: red spheres floating on the water (the same hue as the rope: the estimator must reject them),
  or any `Blob` (an ellipsoid: a flat bag, a bottle, a cup) of any colour;
- the rope: a tube of diameter `rope_diameter` around the catenary, red, shaded, anti-aliased edges;
- the hook tool: a dark-grey rod of `hook_length` hanging from the rope's middle;
- occluders: `Blob`s traced after the rope (in front of it: a branch, a float, another robot's leg);
- glare: bright discs (u, v, radius px) that wash out everything under them, the rope included, and
  drop most of their depth (sun glitter on the water, lens flare).

`SyntheticCamera.last_labels` holds what each pixel of the last frame shows (`LABEL_*`), the truth the
hard test set (perception.sources.hard_set) scores the estimator's rope / not-rope split against.

Every pixel is ray-traced: ray through pixel (u, v) in camera coordinates r_c = ((u-cx)/fx, (v-cy)/fy, 1),
so the ray parameter at a hit *is* the depth (camera z). Rope segments are traced only inside their
projected bounding boxes. Depth defects of a RealSense-like sensor: noise σ_z = depth_noise·z²,
random dropouts, no return below 0.15 m, and mixed ("flying") pixels at the rope's edges, whose
depth lies between the rope and the background.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable

import cv2
import numpy as np

from perception.settings import PerceptionSettings, SyntheticSettings, camera_transform
from perception.sources import Frame, camera_pose
from planner.catenary import Catenary
from planner.frames import psi_from_attachments, tool_y_axis

ROPE_RGB = np.array([200.0, 22.0, 28.0])
LITTER_RGB = np.array([215.0, 30.0, 26.0])
HOOK_RGB = np.array([45.0, 45.0, 50.0])
LITTER_RADIUS = 0.05  # m
MIN_RANGE = 0.15  # m: the sensor returns no depth closer than this
_N_ROPE_SEGMENTS = 120
_BANK_PAD = 64
WATER_RGB = (52.0, 78.0, 92.0)
# `SyntheticCamera.last_labels`: what a pixel shows
LABEL_BACKGROUND, LABEL_ROPE, LABEL_LITTER, LABEL_HOOK, LABEL_OCCLUDER = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class Blob:
    """An ellipsoid in the world: centre (3,) [m], semi-axes (rx, ry, rz) [m] along its own axes, which
    are the world's turned by `yaw` [rad] about z; colour RGB 0..255. Litter lying on the water has
    its centre at z = rz·(1 - 2·draft): a flat bag (rz ~ 1 cm), a bottle, a cup."""

    center: tuple
    radii: tuple
    yaw: float = 0.0
    rgb: tuple = tuple(LITTER_RGB)

    @staticmethod
    def floating(ground_xy, radii, yaw: float = 0.0, rgb=tuple(LITTER_RGB), draft: float = 0.3) -> "Blob":
        """A blob floating on the water z = 0 with `draft` of its height under water."""
        rz = float(radii[2])
        return Blob((float(ground_xy[0]), float(ground_xy[1]), rz * (1.0 - 2.0 * draft)), tuple(float(r) for r in radii),
                    float(yaw), tuple(float(c) for c in rgb))


class SyntheticCamera:
    """Renders `Frame`s of the rope scene. Build once (the ray grid and textures are cached)."""

    def __init__(self, settings: PerceptionSettings | SyntheticSettings | None = None):
        if settings is None:
            settings = PerceptionSettings()
        if isinstance(settings, PerceptionSettings):
            self.T_body_camera = settings.T_body_camera
            settings = settings.synthetic
        else:
            self.T_body_camera = camera_transform()
        self.s: SyntheticSettings = settings
        s = settings
        u, v = np.meshgrid(np.arange(s.width, dtype=float), np.arange(s.height, dtype=float))
        self._rays_c = np.stack([(u - s.cx) / s.fx, (v - s.cy) / s.fy, np.ones_like(u)], -1).astype(np.float32)  # (H,W,3)
        tex_rng = np.random.default_rng(12345)
        self._grass = tex_rng.normal(0.0, 1.0, (256, 256)).astype(np.float32)
        self._grass = cv2.GaussianBlur(self._grass, (0, 0), 1.2)
        self._grass /= self._grass.std()
        # noise banks, larger than the image: each frame uses a window at a random offset (drawing
        # fresh Gaussian noise for 300k pixels would cost more than the rest of the rendering)
        pad = _BANK_PAD
        self._gauss3 = tex_rng.standard_normal((s.height + pad, s.width + pad, 3), dtype=np.float32)
        self._gauss1 = tex_rng.standard_normal((s.height + pad, s.width + pad), dtype=np.float32)
        self._unif = tex_rng.random((3, s.height + pad, s.width + pad), dtype=np.float32)

    # -- poses --------------------------------------------------------------------------------------
    def camera_pose(self, robot1_position, yaw: float) -> np.ndarray:
        """T_world_camera from robot 1's position (W, m) and yaw ψ (rad) via the configured T_body_camera."""
        return camera_pose(robot1_position, yaw, self.T_body_camera)

    # -- rendering ----------------------------------------------------------------------------------
    def render(
        self,
        T_world_camera: np.ndarray,
        a1,
        a2,
        rope_length: float,
        rope_mass: float = 0.25,
        litter: Iterable = (),
        background: str = "water",
        t: float = 0.0,
        rng: np.random.Generator | int | None = None,
        depth_shift_px: tuple[int, int] = (0, 0),
        show_rope: bool = True,
        swing: float = 0.0,
        occluders: Iterable["Blob"] = (),
        glare: Iterable[tuple[float, float, float]] = (),
        rope_rgb=None,
        water_rgb=None,
        ripple: float = 0.08,
    ) -> Frame:
        """One frame. `litter`: world positions (3,) of red spheres on the water, or `Blob`s;
        `depth_shift_px` (du, dv) shifts the depth image against the colour image (a misaligned sensor);
        `rng` seeds the noise; `swing` [rad] rotates the rope about the A1->A2 axis (right-hand rule), as
        wind or drag would; `occluders`: `Blob`s drawn after the rope (they hide what is behind them);
        `glare`: discs (u, v, radius) [px] washed out to white (rope included), depth mostly dropped;
        `rope_rgb`, `water_rgb` (0..255) and `ripple` (relative amplitude of the water's brightness
        waves) vary the look. Sets `self.last_labels` (module docstring)."""
        if background not in ("water", "grass"):
            raise ValueError(f"background must be 'water' or 'grass', got {background!r}")
        rng = np.random.default_rng(rng)
        s = self.s
        T = np.asarray(T_world_camera, dtype=float)
        R, o = T[:3, :3], T[:3, 3]
        a1, a2 = np.asarray(a1, float), np.asarray(a2, float)
        rays = self._rays_c @ R.T.astype(np.float32)  # world directions, camera-z component 1 (H,W,3)

        # background: the plane z = 0
        dz = rays[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ground = np.where(dz < -1e-9, -o[2] / dz, np.inf)
        hit = np.isfinite(t_ground) & (t_ground > 0)
        depth = np.where(hit, t_ground, 0.0)
        gx = o[0] + rays[..., 0] * depth
        gy = o[1] + rays[..., 1] * depth
        glint = np.zeros((s.height, s.width), bool)
        if background == "grass":
            tex = self._grass[(np.floor(gx / 0.015).astype(np.int64) % 256), (np.floor(gy / 0.015).astype(np.int64) % 256)]
            tex = tex[..., None]
            color = np.array([62.0, 118.0, 42.0], np.float32) * (1.0 + 0.18 * tex) + np.array([10.0, -5.0, 8.0], np.float32) * tex
        else:
            wave = np.sin(3.1 * gx + 1.7 * gy + 2.0 * t) + 0.6 * np.sin(-2.3 * gx + 4.1 * gy - 1.3 * t)
            base = np.array(WATER_RGB if water_rgb is None else water_rgb, np.float32)
            color = base * (1.0 + ripple * wave[..., None]).astype(np.float32)
        if not hit.all():
            color[~hit] = (200.0, 212.0, 230.0)  # sky
        if background == "water":
            if s.glints:
                mask = np.zeros((s.height, s.width), np.uint8)
                us = rng.integers(0, s.width, s.glints)
                vs = rng.integers(0, s.height, s.glints)
                for uu, vv, rr in zip(us, vs, rng.integers(1, 4, s.glints)):
                    cv2.circle(mask, (int(uu), int(vv)), int(rr), 1, -1)
                glint = (mask > 0) & hit
                color[glint] = (245.0, 245.0, 240.0)

        labels = np.zeros((s.height, s.width), np.uint8)
        # litter: red spheres floating on the water, or blobs
        for p in litter:
            if isinstance(p, Blob):
                self._trace_blob(p, T, rays, depth, color, labels, LABEL_LITTER)
                continue
            c = np.asarray(p, float).reshape(3) + np.array([0.0, 0.0, 0.4 * LITTER_RADIUS])
            self._trace_blob(Blob(tuple(c), (LITTER_RADIUS,) * 3), T, rays, depth, color, labels, LABEL_LITTER)

        # rope and hook: capsules, anti-aliased
        rope_alpha = np.zeros((s.height, s.width))
        rope_depth = np.zeros((s.height, s.width))
        bg_depth = depth.copy()
        if show_rope:
            pts = rope_points(a1, a2, rope_length, rope_mass, _N_ROPE_SEGMENTS + 1, swing)
            mid = rope_points(a1, a2, rope_length, rope_mass, 3, swing)[1]
            r_rope = 0.5 * s.rope_diameter
            rgb_rope = ROPE_RGB if rope_rgb is None else np.asarray(rope_rgb, float)
            caps = [(pts[i], pts[i + 1], r_rope, rgb_rope, LABEL_ROPE) for i in range(_N_ROPE_SEGMENTS)]
            if s.hook_length > 0:
                caps.append((mid, mid - np.array([0.0, 0.0, s.hook_length]), 0.008, HOOK_RGB, LABEL_HOOK))
            self._trace_capsules(caps, T, rays, depth, color, rope_alpha, rope_depth, labels)
        for blob in occluders:
            self._trace_blob(blob, T, rays, depth, color, labels, LABEL_OCCLUDER)
            rope_alpha[labels == LABEL_OCCLUDER] = 0.0
        for gu, gv, gr in glare:  # washed out: white over everything, the rope too; most depth lost
            disc = np.zeros((s.height, s.width), np.uint8)
            cv2.circle(disc, (int(round(gu)), int(round(gv))), int(round(gr)), 1, -1)
            on = disc > 0
            color[on] = 0.2 * color[on] + 0.8 * np.array([250.0, 250.0, 245.0], np.float32)
            glint |= on
            labels[on & (labels == LABEL_ROPE)] = LABEL_BACKGROUND

        # depth defects (noise from the banks, at a random window offset)
        H, W = depth.shape
        oy, ox = (int(v) for v in rng.integers(0, _BANK_PAD + 1, 2))
        win = (slice(oy, oy + H), slice(ox, ox + W))
        uni = self._unif[(slice(None),) + win]
        z = depth.astype(np.float32)
        edge = (rope_alpha > 0) & (rope_alpha < 1)
        mixed = edge & (uni[0] < s.mixed_pixels)
        if mixed.any():
            w = rng.random(int(mixed.sum()))
            behind = np.where(bg_depth > 0, bg_depth, rope_depth)[mixed]
            z[mixed] = w * rope_depth[mixed] + (1 - w) * behind
        valid = z > MIN_RANGE
        z += self._gauss1[win] * (s.depth_noise * z * z)
        valid &= uni[1] >= s.dropout
        valid &= ~(glint & (uni[2] < 0.7))
        depth_u = np.where(valid, np.clip(np.round(z / s.depth_scale), 0, 65535), 0).astype(np.uint16)
        du, dv = depth_shift_px
        if du or dv:
            shifted = np.zeros_like(depth_u)
            src = depth_u[max(0, -dv):H - max(0, dv), max(0, -du):W - max(0, du)]
            shifted[max(0, dv):max(0, dv) + src.shape[0], max(0, du):max(0, du) + src.shape[1]] = src
            depth_u = shifted
        oy, ox = (int(v) for v in rng.integers(0, _BANK_PAD + 1, 2))
        color += 3.0 * self._gauss3[oy:oy + H, ox:ox + W]
        rgb = np.clip(np.round(color), 0, 255).astype(np.uint8)
        self.last_labels = labels
        return Frame(rgb, depth_u, s.depth_scale, s.K, T.copy(), a1.copy(), a2.copy(), float(t))

    def rope_in_view(self, T_world_camera, a1, a2, rope_length: float, rope_mass: float = 0.25,
                     swing: float = 0.0, n: int = 121, labels: np.ndarray | None = None) -> float:
        """Share of the rope (points equally spaced in arc length) that a frame taken at `T_world_camera`
        shows: in the image, in front of the camera and, with `labels` (`last_labels` of that frame),
        not hidden (its pixel, or one next to it, labelled rope). Without `labels`: the geometric
        share (what the camera would see with nothing in the way)."""
        pts = rope_points(a1, a2, rope_length, rope_mass, n, swing)
        uvz = self._project(pts, np.asarray(T_world_camera, float))
        h, w = self.s.height, self.s.width
        seen = 0
        for u, v, z in uvz:
            if not (z > MIN_RANGE and 0 <= u < w and 0 <= v < h):
                continue
            iu, iv = int(u), int(v)
            if labels is None or np.any(labels[max(iv - 1, 0):iv + 2, max(iu - 1, 0):iu + 2] == LABEL_ROPE):
                seen += 1
        return seen / n

    # -- tracing helpers ----------------------------------------------------------------------------
    def _project(self, p_world: np.ndarray, T: np.ndarray) -> np.ndarray:
        """World points (N,3) -> (N,3) of (u, v, z_camera)."""
        pc = (np.atleast_2d(p_world) - T[:3, 3]) @ T[:3, :3]
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.s.fx * pc[:, 0] / z + self.s.cx
            v = self.s.fy * pc[:, 1] / z + self.s.cy
        return np.column_stack([u, v, z])

    def _box(self, uvz: np.ndarray, radius: float) -> tuple[slice, slice] | None:
        """Pixel window covering projected points with a world `radius` around them, or None."""
        if np.any(uvz[:, 2] < 0.05):
            return None  # too close to (or behind) the camera to trace sensibly
        pad = self.s.fx * radius / uvz[:, 2].min() + 3
        u0 = int(max(0, math.floor(uvz[:, 0].min() - pad)))
        u1 = int(min(self.s.width, math.ceil(uvz[:, 0].max() + pad) + 1))
        v0 = int(max(0, math.floor(uvz[:, 1].min() - pad)))
        v1 = int(min(self.s.height, math.ceil(uvz[:, 1].max() + pad) + 1))
        if u0 >= u1 or v0 >= v1:
            return None
        return slice(v0, v1), slice(u0, u1)

    def _trace_blob(self, blob: "Blob", T, rays, depth, color, labels, label: int) -> None:
        """Trace an ellipsoid (depth-tested against what is drawn), shaded by its normal."""
        c = np.asarray(blob.center, float)
        radii = np.asarray(blob.radii, float)
        box = self._box(self._project(c[None], T), float(radii.max()))
        if box is None:
            return
        cy, sy = math.cos(blob.yaw), math.sin(blob.yaw)
        # world -> the unit sphere: rotate by -yaw, then divide by the semi-axes
        M = (np.array([[cy, sy, 0.0], [-sy, cy, 0.0], [0.0, 0.0, 1.0]]) / radii[:, None])
        d = rays[box] @ M.T.astype(np.float32)
        w0 = M @ (T[:3, 3] - c)
        A = np.einsum("...i,...i", d, d)
        B = 2 * d @ w0
        C = w0 @ w0 - 1.0
        disc = B * B - 4 * A * C
        ok = disc > 0
        tau = np.where(ok, (-B - np.sqrt(np.where(ok, disc, 0))) / (2 * A), np.inf)
        cur = depth[box]
        win = ok & (tau > 0) & ((cur <= 0) | (tau < cur))
        if not np.any(win):
            return
        q = w0 + d[win] * tau[win][:, None]  # hit points on the unit sphere
        n = q @ (M / radii[:, None])  # world normal ∝ Mᵀ q / r (gradient of |M(p - c)|²)
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        wd = rays[box][win]
        view = -wd / np.linalg.norm(wd, axis=-1, keepdims=True)
        shade = 0.55 + 0.45 * np.clip(np.einsum("...i,...i", n, view), 0, 1)
        cur[win] = tau[win]
        col = color[box]
        col[win] = np.asarray(blob.rgb, np.float32) * shade[:, None]
        labels[box][win] = label

    def _trace_capsules(self, caps, T, rays, depth, color, alpha_out, depth_out, labels) -> None:
        """Trace capsules (p0, p1, radius, rgb, label); composite with anti-aliased coverage α. Work arrays
        cover only the union of the capsules' pixel windows."""
        boxes = [(cap, self._box(self._project(np.stack([cap[0], cap[1]]), T), cap[2])) for cap in caps]
        boxes = [(cap, b) for cap, b in boxes if b is not None]
        if not boxes:
            return
        v0 = min(b[0].start for _, b in boxes)
        v1 = max(b[0].stop for _, b in boxes)
        u0 = min(b[1].start for _, b in boxes)
        u1 = max(b[1].stop for _, b in boxes)
        shape = (v1 - v0, u1 - u0)
        best = np.full(shape, np.inf)  # (dist - r) / footprint of the closest capsule, in pixels
        best_tau = np.zeros(shape)
        best_rgb = np.zeros(shape + (3,))
        best_label = np.zeros(shape, np.uint8)
        o = T[:3, 3]
        f = self.s.fx
        for (p0, p1, r, rgb, label), box in boxes:
            d = rays[box].astype(np.float64)
            dn = np.linalg.norm(d, axis=-1)
            dh = d / dn[..., None]
            e = p1 - p0
            w0 = o - p0
            b = dh @ e
            c = e @ e
            dd = dh @ w0
            ee = e @ w0
            denom = np.maximum(c - b * b, 1e-12)
            sp = np.clip((ee - b * dd) / denom, 0.0, 1.0)
            tau = sp * b - dd
            diff = w0 + dh * tau[..., None] - sp[..., None] * e
            dist = np.linalg.norm(diff, axis=-1)
            footprint = np.maximum(tau, 1e-6) / dn / f  # metres per pixel at that distance
            score = (dist - r) / footprint
            local = (slice(box[0].start - v0, box[0].stop - v0), slice(box[1].start - u0, box[1].stop - u0))
            cur_best = best[local]
            better = (tau > 0) & (score < cur_best) & (score < 1.0)
            if not np.any(better):
                continue
            inside = np.maximum(r * r - dist * dist, 0.0)
            tau_hit = (tau - np.sqrt(inside)) / dn  # camera depth of the tube's surface
            n = diff / np.maximum(dist, 1e-9)[..., None]
            shade = 0.65 + 0.35 * np.clip(np.abs(np.einsum("...i,...i", n, -dh)), 0, 1)
            cur_best[better] = score[better]
            best_tau[local][better] = tau_hit[better]
            best_rgb[local][better] = rgb * shade[better, None]
            best_label[local][better] = label
        region = (slice(v0, v1), slice(u0, u1))
        dep = depth[region]
        alpha = np.clip(0.5 - best, 0.0, 1.0)  # coverage of the pixel by the tube
        cover = (alpha > 0) & ((dep <= 0) | (best_tau < dep))
        alpha = np.where(cover, alpha, 0.0)
        col = color[region]
        col[:] = alpha[..., None] * best_rgb + (1 - alpha[..., None]) * col
        dep[:] = np.where(alpha >= 0.5, best_tau, dep)
        alpha_out[region] = alpha
        depth_out[region] = np.where(cover, best_tau, 0.0)
        lab = labels[region]
        lab[alpha >= 0.5] = best_label[alpha >= 0.5]


# -- scene helpers ------------------------------------------------------------------------------
def rope_points(a1, a2, rope_length: float, rope_mass: float = 0.25, n: int = 121, swing: float = 0.0) -> np.ndarray:
    """n world points of the catenary from A1 to A2, equally spaced in arc length, rotated by `swing`
    [rad] about the A1->A2 axis (Rodrigues' formula)."""
    a1, a2 = np.asarray(a1, float), np.asarray(a2, float)
    pts = Catenary.between(a1, a2, rope_length, rope_mass).points(n)
    if swing == 0.0:
        return pts
    k = (a2 - a1) / np.linalg.norm(a2 - a1)
    v = pts - a1
    c, s = math.cos(swing), math.sin(swing)
    rotated = v * c + np.cross(k, v) * s + np.outer(v @ k, k) * (1 - c)
    return rotated + a1


def attachments_for(hook, d: float, psi: float, rope_length: float, rope_mass: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Attachment points (A1, A2) at equal height, `d` apart horizontally along y_T(ψ), whose catenary's
    middle is at `hook` (world): A1 = hook + sag·e_z + (d/2)·y_T, A2 = hook + sag·e_z - (d/2)·y_T."""
    hook = np.asarray(hook, float)
    y = tool_y_axis(psi)
    probe = Catenary.between(np.zeros(3) + d / 2 * y, -d / 2 * y, rope_length, rope_mass)
    sag = -probe.middle[2]
    a1 = hook + np.array([0.0, 0.0, sag]) + d / 2 * y
    a2 = hook + np.array([0.0, 0.0, sag]) - d / 2 * y
    return a1, a2


def true_shape(a1, a2, rope_length: float, rope_mass: float = 0.25, n: int = 801, swing: float = 0.0,
               psi: float | None = None) -> dict:
    """The reference shape of the rope between A1 and A2 in frame P, as the planner and the servo define
    it (mission.servo_model): the parabola of length `rope_length` from A1 through A2, in the rope's
    plane, seen in frame P (a swung plane's parabola z = a y² + b y shows as cos(swing)·(a y² + b y)).
    ψ from the attachments (A1 -> A2 order) unless `psi` is given (a swung rope's plane yaw).
    Returns {"a", "b", "c", "psi"}; tests score the estimator against it. (`rope_mass` and `n` are
    unused: the rendered rope is the catenary, the shape is the model's.)

    The plane's axes: h = y_T(ψ) (horizontal, A2 -> A1; ψ must be the plane's yaw), v = the in-plane
    upward unit vector ⟂ h; A2 is at (y_B, z_B) = ((A2 - A1)·h, (A2 - A1)·v)."""
    from mission.servo_model import shape_in_plane

    a1, a2 = np.asarray(a1, float), np.asarray(a2, float)
    psi = float(psi_from_attachments(a1, a2)) if psi is None else float(psi)
    h = tool_y_axis(psi)
    r = a2 - a1
    # the plane's normal: the vertical plane's through A1-A2, turned by `swing` about A1->A2 (as the
    # renderer turns the rope); v = n × h, upwards
    u = r / np.linalg.norm(r)
    n0 = np.cross(u, [0.0, 0.0, 1.0])
    n0 /= np.linalg.norm(n0)
    nrm = n0 * math.cos(swing) + np.cross(u, n0) * math.sin(swing)
    v = np.cross(nrm, h)
    v /= np.linalg.norm(v)
    if v[2] < 0:
        v = -v
    y_b, z_b = float(r @ h), float(r @ v)
    a, b = shape_in_plane(-y_b, z_b, rope_length)
    return {"a": a * float(v[2]), "b": b * float(v[2]), "c": 0.0, "psi": psi}


def robot1_position(a1, z_att: float = 0.12) -> np.ndarray:
    """Robot 1's position from its attachment point: p1 = A1 + z_att·e_z (level flight)."""
    return np.asarray(a1, float) + np.array([0.0, 0.0, z_att])


__all__ = ["SyntheticCamera", "Blob", "attachments_for", "rope_points", "true_shape", "robot1_position",
           "LABEL_BACKGROUND", "LABEL_ROPE", "LABEL_LITTER", "LABEL_HOOK", "LABEL_OCCLUDER"]
