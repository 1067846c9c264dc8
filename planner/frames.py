"""The rope's frames, stated once (DESIGN.md §2). Every module that needs them imports them from here.

World W
    origin at the RTK base, x north, y west, z up (right-handed). Yaw ψ is measured from north (x_W)
    counter-clockwise about z_W, in radians.
Rope tool frame T  (origin at the hook, the rope's middle)
    x_T = horizontal direction of travel (cos ψ, sin ψ, 0), z_T = z_W, y_T = z_T × x_T = (-sin ψ, cos ψ, 0).
    The rope hangs in the y_T z_T plane: z = a y² (b = 0). Robot 1's attachment A1 is at +d/2 y_T,
    robot 2's A2 at -d/2 y_T.
Parabola frame P  (the servo's frame)
    same axes as T, origin at A1. A2 is then at y = -d, and the rope is z = a y² + b y + c with the
    vertex at y = -d/2, hence **b = +a·d** and c = 0 for the planned symmetric shape.

Transforms are named by their frames: ``R_world_tool`` maps T coordinates to W (``p_W = R_world_tool @ p_T``).
Attachment points: A_i = p_i - z_att·z_B (the body up axis, ≈ z_W for small tilt).
"""
from __future__ import annotations

import numpy as np

#: World up axis.
E_Z = np.array([0.0, 0.0, 1.0])


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap radians to [-π, π)."""
    wrapped = (np.asarray(angle, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi
    return wrapped if np.ndim(angle) else float(wrapped)


def R_world_tool(psi: float | np.ndarray) -> np.ndarray:
    """Rotation about z_W by ψ [rad]: columns are x_T, y_T, z_T in W. Shape (3,3), or (N,3,3) for ψ of shape (N,)."""
    psi = np.asarray(psi, dtype=float)
    c, s = np.cos(psi), np.sin(psi)
    z, o = np.zeros_like(psi), np.ones_like(psi)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def tool_y_axis(psi: float | np.ndarray) -> np.ndarray:
    """y_T in W: the horizontal direction from robot 2's attachment towards robot 1's."""
    psi = np.asarray(psi, dtype=float)
    return np.stack([-np.sin(psi), np.cos(psi), np.zeros_like(psi)], -1)


def psi_from_attachments(a1: np.ndarray, a2: np.ndarray) -> np.ndarray | float:
    """Rope yaw ψ [rad] in W from the attachment points (world, m), using the order A1 -> A2.

    y_T points from A2 to A1 (horizontally), x_T = y_T × z_T, ψ = atan2(x_T,y, x_T,x). This removes
    the sign ambiguity of a plane normal, so the estimate is directly comparable to ψ_ref.
    """
    delta = np.asarray(a1, float) - np.asarray(a2, float)
    dx, dy = delta[..., 0], delta[..., 1]
    # x_T = (y_y, -y_x): ψ = atan2(-y_x, y_y) with y = (dx, dy) / |.|
    return np.arctan2(-dx, dy)


def world_to_parabola(points_W: np.ndarray, a1_W: np.ndarray, psi: float) -> np.ndarray:
    """Points (N,3) from W to frame P (origin A1, axes of T at yaw ψ)."""
    return (np.asarray(points_W, float) - np.asarray(a1_W, float)) @ R_world_tool(psi)


def parabola_to_world(points_P: np.ndarray, a1_W: np.ndarray, psi: float) -> np.ndarray:
    """Points (N,3) from frame P to W."""
    return np.asarray(points_P, float) @ R_world_tool(psi).T + np.asarray(a1_W, float)


def planned_parabola_in_P(a: np.ndarray | float, d: np.ndarray | float) -> tuple:
    """The planner's symmetric shape z = a y² (frame T) written in frame P: (a, b, c) = (a, a·d, 0)."""
    a = np.asarray(a, dtype=float)
    return a, a * np.asarray(d, dtype=float), np.zeros_like(a)
