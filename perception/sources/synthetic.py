"""A synthetic RGB-D camera: renders the rope the way robot 1's RealSense sees it.

The rope is the **catenary** of the given length and mass between the two attachment points
(planner/catenary.py), not a parabola, so the estimator's model error is real. Scene, world frame W:

- ground plane z = 0: water (grey-blue ripples, specular glints that saturate colour and drop depth)
  or grass (green texture);
- litter: red spheres floating on the water (the same hue as the rope: the estimator must reject them);
- the rope: a tube of diameter `rope_diameter` around the catenary, red, shaded, anti-aliased edges;
- the hook tool: a dark-grey rod of `hook_length` hanging from the rope's middle.

Every pixel is ray-traced: ray through pixel (u, v) in camera coordinates r_c = ((u-cx)/fx, (v-cy)/fy, 1),
so the ray parameter at a hit *is* the depth (camera z). Rope segments are traced only inside their
projected bounding boxes. Depth defects of a RealSense-like sensor: noise σ_z = depth_noise·z²,
random dropouts, no return below 0.15 m, and mixed ("flying") pixels at the rope's edges, whose
depth lies between the rope and the background.
"""
from __future__ import annotations

import math
from typing import Iterable

import cv2
import numpy as np

from perception.settings import PerceptionSettings, SyntheticSettings, camera_transform
from perception.sources import Frame, camera_pose
from planner.catenary import Catenary
from planner.frames import psi_from_attachments, tool_y_axis, world_to_parabola

ROPE_RGB = np.array([200.0, 22.0, 28.0])
LITTER_RGB = np.array([215.0, 30.0, 26.0])
HOOK_RGB = np.array([45.0, 45.0, 50.0])
LITTER_RADIUS = 0.05  # m
MIN_RANGE = 0.15  # m: the sensor returns no depth closer than this
_N_ROPE_SEGMENTS = 120
_BANK_PAD = 64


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
    ) -> Frame:
        """One frame. `litter`: world positions (3,) of litter on the water; `depth_shift_px` (du, dv)
        shifts the depth image against the colour image (a misaligned sensor); `rng` seeds the noise;
        `swing` [rad] rotates the rope about the A1->A2 axis (right-hand rule), as wind or drag would."""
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
            ripple = np.sin(3.1 * gx + 1.7 * gy + 2.0 * t) + 0.6 * np.sin(-2.3 * gx + 4.1 * gy - 1.3 * t)
            color = np.array([52.0, 78.0, 92.0], np.float32) * (1.0 + 0.08 * ripple[..., None]).astype(np.float32)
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

        # litter: red spheres floating on the water
        for p in litter:
            c = np.asarray(p, float).reshape(3) + np.array([0.0, 0.0, 0.4 * LITTER_RADIUS])
            self._trace_sphere(c, LITTER_RADIUS, LITTER_RGB, T, rays, depth, color)

        # rope and hook: capsules, anti-aliased
        rope_alpha = np.zeros((s.height, s.width))
        rope_depth = np.zeros((s.height, s.width))
        bg_depth = depth.copy()
        if show_rope:
            pts = rope_points(a1, a2, rope_length, rope_mass, _N_ROPE_SEGMENTS + 1, swing)
            mid = rope_points(a1, a2, rope_length, rope_mass, 3, swing)[1]
            r_rope = 0.5 * s.rope_diameter
            caps = [(pts[i], pts[i + 1], r_rope, ROPE_RGB) for i in range(_N_ROPE_SEGMENTS)]
            if s.hook_length > 0:
                caps.append((mid, mid - np.array([0.0, 0.0, s.hook_length]), 0.008, HOOK_RGB))
            self._trace_capsules(caps, T, rays, depth, color, rope_alpha, rope_depth)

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
        return Frame(rgb, depth_u, s.depth_scale, s.K, T.copy(), a1.copy(), a2.copy(), float(t))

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

    def _trace_sphere(self, c, radius, rgb, T, rays, depth, color) -> None:
        box = self._box(self._project(c[None], T), radius)
        if box is None:
            return
        d = rays[box]
        w0 = T[:3, 3] - c
        A = np.einsum("...i,...i", d, d)
        B = 2 * d @ w0
        C = w0 @ w0 - radius * radius
        disc = B * B - 4 * A * C
        ok = disc > 0
        tau = np.where(ok, (-B - np.sqrt(np.where(ok, disc, 0))) / (2 * A), np.inf)
        cur = depth[box]
        win = ok & (tau > 0) & ((cur <= 0) | (tau < cur))
        if not np.any(win):
            return
        p = T[:3, 3] + d * tau[..., None]
        n = (p - c) / radius
        view = -d / np.sqrt(A)[..., None]
        shade = 0.55 + 0.45 * np.clip(np.einsum("...i,...i", n, view), 0, 1)
        cur[win] = tau[win]
        col = color[box]
        col[win] = rgb * shade[win, None]

    def _trace_capsules(self, caps, T, rays, depth, color, alpha_out, depth_out) -> None:
        """Trace capsules (p0, p1, radius, rgb); composite with anti-aliased coverage α. Work arrays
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
        o = T[:3, 3]
        f = self.s.fx
        for (p0, p1, r, rgb), box in boxes:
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
    """The reference shape of the catenary in frame P: its least-squares parabola z = a y² + b y + c
    **through both attachment points** (c = 0 and z(y_B) = z_B, the form of the planner's shape and of
    the servo's reference), fitted to points spaced uniformly in y from A2 to A1; ψ from the attachments
    (A1 -> A2 order) unless `psi` is given (a swung rope's plane yaw). Returns {"a", "b", "c", "psi"};
    tests score the estimator against it.

    With z = a·y(y - y_B) + (z_B / y_B)·y the fit is linear in a alone: a = Σ φ r / Σ φ²,
    φ = y(y - y_B), r = z - (z_B / y_B)·y."""
    a1, a2 = np.asarray(a1, float), np.asarray(a2, float)
    psi = float(psi_from_attachments(a1, a2)) if psi is None else float(psi)
    dense = rope_points(a1, a2, rope_length, rope_mass, 20 * n, swing)
    P = world_to_parabola(dense, a1, psi)
    y_b, z_b = world_to_parabola(a2[None], a1, psi)[0, 1:]
    ys = np.linspace(y_b, 0.0, n)
    order = np.argsort(P[:, 1])
    zs = np.interp(ys, P[order, 1], P[order, 2])
    phi = ys * (ys - y_b)
    a = float(phi @ (zs - z_b / y_b * ys) / (phi @ phi))
    b = float(z_b / y_b - a * y_b)
    return {"a": a, "b": b, "c": 0.0, "psi": psi}


def robot1_position(a1, z_att: float = 0.12) -> np.ndarray:
    """Robot 1's position from its attachment point: p1 = A1 + z_att·e_z (level flight)."""
    return np.asarray(a1, float) + np.array([0.0, 0.0, z_att])


__all__ = ["SyntheticCamera", "attachments_for", "rope_points", "true_shape", "robot1_position"]
