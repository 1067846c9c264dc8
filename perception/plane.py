"""The rope plane: constrained to contain the A1-A2 line, found by a small RANSAC, refined by least squares.

A hanging rope lies in a plane that contains both attachment points (DESIGN.md §5). Planes that
contain the line through A1 with unit direction u form a one-parameter family: with e1, e2 an
orthonormal basis of the plane ⟂ u (e1 horizontal), and q = ((p - A1)·e1, (p - A1)·e2) the
coordinates of a point around the line, the plane at angle θ has normal
    n(θ) = -sin θ·e1 + cos θ·e2,   and the distance of p to it is |n(θ)·(p - A1)| = |-sin θ q1 + cos θ q2|.
Each point defines one candidate plane (θ = atan2(q2, q1)); the candidate with the most inliers
(distance < tol) wins — a generic 3-point RANSAC instead locks onto the water plane when red litter
floats on it. Refinement: minimise Σ (n·(p_i - A1))² over the inliers with n ⟂ u, i.e. n is the
eigenvector of the smallest eigenvalue of the 2x2 matrix Σ q_i q_iᵀ (no centring: the plane goes
through A1 and A2, which are thus fitted exactly).

Yaw and roll of the plane (world W, radians): the horizontal line of the plane h = n × e_z is oriented
from A2 towards A1, so it is y_T; x_T = y_T × e_z and ψ = atan2(x_T,y, x_T,x) — directly comparable
to ψ_ref (planner/frames.py). With n oriented along +x_T, roll φ = atan2(n_z, n·x_T) (0 = vertical
plane; φ < 0 when the rope trails behind the direction of travel x_T).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

E_Z = np.array([0.0, 0.0, 1.0])


class PlaneError(ValueError):
    """The rope plane is undefined (attachments on a vertical line or coincident)."""


@dataclass(frozen=True)
class Plane:
    normal: np.ndarray  # unit normal (3,), world, oriented along +x_T
    inliers: np.ndarray  # bool mask over the input points
    psi: float  # rope yaw [rad]
    roll: float  # tilt of the plane from vertical [rad]
    vertical_fallback: bool  # too few off-line points: the vertical plane through A1-A2 was used
    warm: bool = False  # started from the previous frame's plane (`fit_plane_at_a1(warm_normal=...)`)


def line_basis(a1: np.ndarray, a2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, e1, e2): unit line direction A1->A2 and an orthonormal basis ⟂ u with e1 = u × e_z horizontal."""
    ux, uy, uz = (float(a2[i]) - float(a1[i]) for i in range(3))
    norm = math.sqrt(ux * ux + uy * uy + uz * uz)
    if norm < 1e-6:
        raise PlaneError("attachment points coincide")
    ux, uy, uz = ux / norm, uy / norm, uz / norm
    n1 = math.hypot(ux, uy)  # |u × e_z|
    if n1 < 1e-3:
        raise PlaneError("attachment points are vertically above each other: the rope plane is undefined")
    e1 = (uy / n1, -ux / n1, 0.0)  # u × e_z, normalised
    e2 = (uy * e1[2] - uz * e1[1], uz * e1[0] - ux * e1[2], ux * e1[1] - uy * e1[0])  # u × e1
    return np.array([ux, uy, uz]), np.array(e1), np.array(e2)


def yaw_roll(normal: np.ndarray, a1: np.ndarray, a2: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Orient `normal` along +x_T and return (normal, ψ, roll) — see the module docstring."""
    nx, ny, nz = (float(v) for v in normal)
    norm = math.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx / norm, ny / norm, nz / norm
    hn = math.hypot(nx, ny)  # h = n × e_z = (ny, -nx, 0)
    if hn < 1e-9:
        raise PlaneError("rope plane is horizontal")
    hx, hy = ny / hn, -nx / hn
    if hx * (float(a1[0]) - float(a2[0])) + hy * (float(a1[1]) - float(a2[1])) < 0:
        hx, hy = -hx, -hy  # y_T points from A2 to A1
    xx, xy = hy, -hx  # x_T = y_T × e_z
    along = nx * xx + ny * xy
    if along < 0:
        nx, ny, nz, along = -nx, -ny, -nz, -along
    return np.array([nx, ny, nz]), math.atan2(xy, xx), math.atan2(nz, along)


def _smallest_eigenvector(S: np.ndarray) -> np.ndarray:
    """Unit eigenvector of the smaller eigenvalue of a symmetric 2x2 matrix (closed form)."""
    a, b, c = S[0, 0], S[0, 1], S[1, 1]
    theta = 0.5 * math.atan2(2.0 * b, a - c)  # direction of the larger eigenvalue
    return np.array([-math.sin(theta), math.cos(theta)])


def smallest_eigenvector3(S: np.ndarray) -> np.ndarray:
    """Unit eigenvector of the smallest eigenvalue of a symmetric positive semi-definite 3x3 matrix, in
    closed form (np.linalg.eigh's call overhead is ~20 µs at this size; this runs twice per frame).

    Eigenvalues by the trigonometric solution of the characteristic cubic: with q = tr S / 3,
    p = √(|S - qI|²_F / 6) and B = (S - qI)/p, the eigenvalues are q + 2p·cos(φ + 2πk/3), φ = acos(det B / 2)/3;
    k = 1 gives the smallest. Its eigenvector is orthogonal to the rows of S - λI: the largest of their
    pairwise cross products, normalised (accurate while λ is apart from the middle eigenvalue; a rope's
    cloud has one thin direction, the plane normal)."""
    (a, b, c), (_, d, e), (_, _, f) = S.tolist()
    q = (a + d + f) / 3.0
    p2 = (a - q) ** 2 + (d - q) ** 2 + (f - q) ** 2 + 2.0 * (b * b + c * c + e * e)
    if p2 <= 1e-300:
        return np.array([0.0, 0.0, 1.0])  # S = qI: every direction is an eigenvector
    p = math.sqrt(p2 / 6.0)
    ba, bd, bf, bb, bc, be = (a - q) / p, (d - q) / p, (f - q) / p, b / p, c / p, e / p
    r = 0.5 * (ba * (bd * bf - be * be) - bb * (bb * bf - be * bc) + bc * (bb * be - bd * bc))
    phi = math.acos(min(max(r, -1.0), 1.0)) / 3.0
    lam = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    r0 = (a - lam, b, c)
    r1 = (b, d - lam, e)
    r2 = (c, e, f - lam)
    best, best_n = (0.0, 0.0, 1.0), 0.0
    for x, y in ((r0, r1), (r0, r2), (r1, r2)):
        v = (x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0])
        n = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        if n > best_n:
            best, best_n = v, n
    if best_n <= 0.0:
        return np.array([0.0, 0.0, 1.0])
    inv = 1.0 / math.sqrt(best_n)
    return np.array([best[0] * inv, best[1] * inv, best[2] * inv])


def fit_plane(points: np.ndarray, a1: np.ndarray, a2: np.ndarray, tol: float, n_candidates: int = 48,
              min_spread: float | None = None) -> Plane:
    """The rope plane through A1 and A2 from world points (N, 3) [m] — see the module docstring.

    With fewer than 3 points farther than `min_spread` (default 2·tol) from the A1-A2 line the plane is
    not observable: the vertical plane through the line is returned (`vertical_fallback`)."""
    a1 = np.asarray(a1, float)
    _, e1, e2 = line_basis(a1, a2)
    min_spread = 2.0 * tol if min_spread is None else min_spread
    rel = points - a1
    q = np.column_stack([rel @ e1, rel @ e2]) if len(points) else np.empty((0, 2))
    radius = np.hypot(q[:, 0], q[:, 1])
    if np.count_nonzero(radius > min_spread) < 3:
        n, psi, roll = yaw_roll(e1, a1, a2)  # e1 is horizontal and ⟂ the line: the vertical plane
        return Plane(n, np.abs(q @ np.array([1.0, 0.0])) < tol, psi, roll, True)
    far = np.flatnonzero(radius > min_spread)
    pick = far[np.linspace(0, len(far) - 1, min(n_candidates, len(far))).astype(int)]
    theta = np.arctan2(q[pick, 1], q[pick, 0])
    normals = np.column_stack([-np.sin(theta), np.cos(theta)])  # (C, 2)
    dist = np.abs(normals @ q.T)  # (C, N)
    inl = dist < tol
    counts = inl.sum(1)
    best = counts.max()
    tied = np.flatnonzero(counts == best)
    cost = np.where(inl[tied], dist[tied] ** 2, 0.0).sum(1)
    nq = normals[tied[np.argmin(cost)]]
    for _ in range(2):  # least-squares refinement on the inliers, then re-select them
        inliers = np.abs(q @ nq) < tol
        qi = q[inliers]
        if len(qi) < 3:
            break
        nq = _smallest_eigenvector(qi.T @ qi)
    inliers = np.abs(q @ nq) < tol
    n, psi, roll = yaw_roll(nq[0] * e1 + nq[1] * e2, a1, a2)
    return Plane(n, inliers, psi, roll, False)


def fit_plane_at_a1(points: np.ndarray, a1: np.ndarray, a2: np.ndarray, tol: float, n_candidates: int = 48,
                    max_roll: float = math.radians(30.0), min_spread: float | None = None,
                    warm_normal: np.ndarray | None = None, warm_fraction: float = 1.0) -> Plane:
    """The rope plane through A1 alone, fitted to the rope points (N, 3) [m, world].

    Unlike `fit_plane`, A2 (robot 2's GPS, possibly biased) does not constrain the plane: it only
    orients y_T (A2 -> A1) and seeds the candidates. Planes through A1 form a two-parameter family;
    each candidate passes through A1 and two points, one from each half of the cloud ordered along
    A1 -> A2 (so the pair spans the rope), with normal q_i × q_j (q = p - A1). Candidates tilted more
    than `max_roll` from vertical are discarded (a hanging rope's plane is near vertical; planes
    through litter on the water are not); the one with the most inliers (distance < tol) wins and is
    refined: n = the eigenvector of the smallest eigenvalue of Σ q qᵀ over the inliers (no centring:
    the plane contains A1 exactly). Falls back to `fit_plane`'s vertical plane through A1-A2 when
    fewer than 3 points lie farther than `min_spread` (default 2·tol) from the A1-A2 line, or when no
    candidate passes the roll gate.

    `warm_normal`: the previous frame's plane normal. When it passes the roll gate and at least
    `warm_fraction` of the points lie within `tol` of its plane through A1, those points start the
    refinement and no candidates are drawn (`Plane.warm`); otherwise the candidates decide."""
    a1 = np.asarray(a1, float)
    u, e1, _ = line_basis(a1, a2)
    min_spread = 2.0 * tol if min_spread is None else min_spread
    rel = points - a1 if len(points) else np.empty((0, 3))
    along = rel @ u
    off2 = np.einsum("ij,ij->i", rel, rel) - along * along  # squared distance to the A1-A2 line
    if np.count_nonzero(off2 > min_spread * min_spread) < 3:
        return fit_plane(points, a1, a2, tol, n_candidates, min_spread)
    sin_max_roll = math.sin(max_roll)
    if warm_normal is not None and abs(float(warm_normal[2])) <= sin_max_roll:
        start = np.abs(rel @ warm_normal) < tol
        if np.count_nonzero(start) >= max(3.0, warm_fraction * len(rel)):
            return _refined(rel, rel[start], a1, a2, tol, warm=True)
    order = np.argsort(along)
    half = len(order) // 2
    k = max(1, min(n_candidates, half))
    first = order[np.linspace(0, half - 1, k).astype(int)]
    second = order[half + np.linspace(0, len(order) - half - 1, k).astype(int)]
    # pair the first half's points with the second half's, alternately in the same and reversed order:
    # varied spans, `n_candidates` planes in all
    second = np.where(np.arange(k) % 2 == 0, second, second[::-1])
    p, q = rel[first], rel[second]
    normals = np.column_stack([p[:, 1] * q[:, 2] - p[:, 2] * q[:, 1], p[:, 2] * q[:, 0] - p[:, 0] * q[:, 2],
                               p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]])  # p × q (np.cross is ~5x slower here)
    norm = np.sqrt(np.einsum("ij,ij->i", normals, normals))
    good = norm > 1e-6 * (1.0 + float(np.max(norm, initial=0.0)))
    normals = normals[good] / norm[good, None]
    normals = normals[np.abs(normals[:, 2]) <= sin_max_roll]
    if len(normals) == 0:
        return fit_plane(points, a1, a2, tol, n_candidates, min_spread)
    score = rel[:: max(1, len(rel) // 200)]  # candidates are scored on ≤ ~200 points (cost ∝ C·N)
    dist = np.abs(normals @ score.T)  # (C, N')
    inl = dist < tol
    counts = inl.sum(1)
    tied = np.flatnonzero(counts == counts.max())
    cost = np.where(inl[tied], dist[tied] ** 2, 0.0).sum(1)
    n = normals[tied[np.argmin(cost)]]
    return _refined(rel, rel[np.abs(rel @ n) < tol], a1, a2, tol, warm=False, fallback=n)


def _refined(rel: np.ndarray, start: np.ndarray, a1, a2, tol: float, warm: bool,
             fallback: np.ndarray | None = None) -> Plane:
    """The plane through A1 fitted by least squares to the points `start` (relative to A1), its inliers
    among all the points `rel` re-selected (`fit_plane_at_a1`'s refinement). With fewer than 3 start
    points the plane of normal `fallback` is kept."""
    n = smallest_eigenvector3(start.T @ start) if len(start) >= 3 else fallback
    inliers = np.abs(rel @ n) < tol
    n, psi, roll = yaw_roll(n, a1, a2)
    return Plane(n, inliers, psi, roll, False, warm)


def plane_axes(plane: Plane) -> tuple[np.ndarray, np.ndarray]:
    """(h, v): the plane's horizontal unit trace y_T (oriented A2 -> A1, yaw ψ; planner.frames.tool_y_axis)
    and the in-plane unit vector perpendicular to it pointing up (v = ±n × h; e_z when the plane is
    vertical). Plain floats: this runs per frame."""
    hx, hy = -math.sin(plane.psi), math.cos(plane.psi)  # tool_y_axis(ψ)
    nx, ny, nz = (float(c) for c in plane.normal)
    vx, vy, vz = -nz * hy, nz * hx, nx * hy - ny * hx  # n × (hx, hy, 0)
    norm = math.sqrt(vx * vx + vy * vy + vz * vz)
    if vz < 0:
        norm = -norm
    return np.array([hx, hy, 0.0]), np.array([vx / norm, vy / norm, vz / norm])


def refit_plane(plane: Plane, points: np.ndarray, a1: np.ndarray, a2: np.ndarray, use: np.ndarray) -> Plane:
    """`plane` refitted through A1 to the points `use` selects (least squares, as in `fit_plane_at_a1`),
    keeping its inlier mask; e.g. to the rope points a catenary kept, which litter in the plane cannot
    tilt. Returns `plane` unchanged with fewer than 3 selected points."""
    q = points[use] - np.asarray(a1, float)
    if len(q) < 3:
        return plane
    n = smallest_eigenvector3(q.T @ q)
    if abs(n[2]) > 0.999:
        return plane
    n, psi, roll = yaw_roll(n, a1, a2)
    return Plane(n, plane.inliers, psi, roll, plane.vertical_fallback, plane.warm)
