"""Figures of one processed frame (the paper's three panels) and point-cloud export.

Panels: (1) the camera image with the fitted parabola drawn on it, (2) the binary mask (with the
region of interest segmented, perception.track, as a dashed rectangle), (3) the point
cloud in frame P seen from the side (y right, z up): points used in the fit, points rejected by the
gates, the fitted parabola and the attachment points.

Drawing the parabola in the image needs 3-D points: the fit lives in frame P's (y, z) plane, the rope
plane has normal n_P = (cos φ, 0, sin φ) in P (φ the roll, perception.plane), so a fitted point
(y, z) lies at x = -tan(φ)·z on the plane; it is then taken to W (planner.frames.parabola_to_world)
and projected with the intrinsics.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from perception.pipeline import Debug, RopeEstimate
from perception.sources import Frame
from perception.track import project as track_project
from planner.frames import parabola_to_world, world_to_parabola


def parabola_points_world(est: RopeEstimate, a1, a2, n: int = 100) -> np.ndarray:
    """World points (n, 3) of the estimated parabola between A2 and A1, on the estimated rope plane."""
    a1 = np.asarray(a1, float)
    y_b = world_to_parabola(np.asarray(a2, float)[None], a1, est.psi)[0, 1]
    y = np.linspace(y_b, 0.0, n)
    z = est.a * y * y + est.b * y + est.c
    x = -math.tan(est.roll) * z if math.isfinite(est.roll) else np.zeros_like(z)
    return parabola_to_world(np.column_stack([x, y, z]), a1, est.psi)


def project(points_W: np.ndarray, frame: Frame) -> np.ndarray:
    """Pixel coordinates (N, 2) of world points (those behind the camera are dropped)."""
    u, v, z = track_project(np.asarray(points_W, float), np.asarray(frame.T_world_camera, float),
                            np.asarray(frame.K, float))
    front = z > 0.05
    return np.column_stack([u[front], v[front]])


def full_mask(debug: Debug, shape: tuple[int, int]) -> np.ndarray:
    """The estimator's mask at the image's resolution (H, W): a strided mask's pixels repeated, a
    region's mask placed where it was taken (the rest black: not segmented on that frame)."""
    h, w = shape
    out = np.zeros((h, w), np.uint8)
    if debug.mask is None or debug.mask.size == 0:
        return out
    s = max(int(debug.mask_stride), 1)
    u0, v0 = (0, 0) if debug.roi is None else debug.roi[:2]
    big = np.repeat(np.repeat(debug.mask, s, axis=0), s, axis=1)
    big = big[: h - v0, : w - u0]
    out[v0:v0 + big.shape[0], u0:u0 + big.shape[1]] = big
    return out


def _draw_roi(ax, roi) -> None:
    """The region of interest segmented on this frame, as a dashed rectangle."""
    if roi is None:
        return
    u0, v0, u1, v1 = roi
    ax.plot([u0, u1, u1, u0, u0], [v0, v0, v1, v1, v0], "--", color="yellow", lw=1.0, label="region segmented")


def _draw_litter(ax, litter) -> None:
    """Litter detections (perception.litter.LitterDetection): their boxes, and where each was put on the
    water (x, y [m]) ± its 1-σ [cm] and how (depth or the camera ray)."""
    for k, d in enumerate(litter):
        u0, v0, u1, v1 = d.box
        ax.plot([u0, u1, u1, u0, u0], [v0, v0, v1, v1, v0], "-", color="lime", lw=1.2,
                label="litter" if k == 0 else None)
        ax.text(u0, v0 - 3, f"({d.xy[0]:.2f}, {d.xy[1]:.2f}) m ±{100 * d.sigma:.0f} cm {d.method}", color="lime",
                fontsize=7, va="bottom")


def save_overlay(path: str | Path, frame: Frame, est: RopeEstimate, debug: Debug, litter=()) -> Path:
    """Write the three-panel PNG of one frame (with `litter`: its LitterDetections); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6), gridspec_kw={"width_ratios": [1, 1, 1.1]})
    ok = est.ok and math.isfinite(est.a)
    title = (f"t = {est.t:.2f} s   a = {est.a:.3f}  b = {est.b:.3f}  c = {est.c:.3f}  "
             f"ψ = {math.degrees(est.psi):.2f}°  roll = {math.degrees(est.roll):.2f}°  "
             f"n = {est.n_points}  {est.ms:.1f} ms" if ok else f"t = {est.t:.2f} s  not ok: {est.reason}")
    if est.endpoints_only:
        title += "  [endpoints only]"
    fig.suptitle(title, fontsize=10)

    ax = axes[0]
    ax.imshow(frame.rgb)
    if ok:
        uv = project(parabola_points_world(est, frame.a1, frame.a2), frame)
        ax.plot(uv[:, 0], uv[:, 1], "-", color="cyan", lw=1.5, label="fitted parabola")
    _draw_roi(ax, debug.roi)
    _draw_litter(ax, litter)
    if ok or debug.roi is not None or len(litter):
        ax.legend(loc="lower right", fontsize=8)
    h, w = frame.rgb.shape[:2]
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_title("camera view")
    ax.axis("off")

    ax = axes[1]
    ax.imshow(full_mask(debug, (h, w)), cmap="gray", vmin=0, vmax=255)
    _draw_roi(ax, debug.roi)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_title("binary mask" if debug.roi is None else "binary mask (of the region segmented)")
    ax.axis("off")

    ax = axes[2]
    if math.isfinite(est.psi):
        a1 = np.asarray(frame.a1, float)
        pw = debug.points_world
        if len(pw):
            P = world_to_parabola(pw, a1, est.psi)
            ax.scatter(P[:, 1], P[:, 2], s=3, c="0.6", label="all cloud points (grey: rejected)")
        if len(debug.rope_points):
            R = world_to_parabola(debug.rope_points, a1, est.psi)
            ax.scatter(R[:, 1], R[:, 2], s=4, c="tab:red", label="rope points used")
        b2 = world_to_parabola(np.asarray(frame.a2, float)[None], a1, est.psi)[0]
        ax.scatter([0.0, b2[1]], [0.0, b2[2]], s=40, marker="s", c="k", label="A1, A2")
        if ok:
            y = np.linspace(b2[1], 0.0, 200)
            ax.plot(y, est.a * y * y + est.b * y + est.c, "-", c="tab:blue", lw=1.5, label="fit")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(loc="lower left", fontsize=8)
    ax.set_xlabel("y_P [m]")
    ax.set_ylabel("z_P [m]")
    ax.set_title("point cloud, frame P (side view)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def save_ply(path: str | Path, points_W: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """Write world points (N, 3) as a .ply point cloud with open3d."""
    import open3d as o3d

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_W, float)))
    if colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(np.asarray(colors, float))
    if not o3d.io.write_point_cloud(str(path), pcd):
        raise OSError(f"open3d could not write {path}")
    return path
