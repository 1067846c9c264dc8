"""The exact banded parabola fit against IPOPT (CasADi) and quadrature; the constrained plane; voxels vs open3d."""
import math

import casadi as ca
import numpy as np
import open3d as o3d
import pytest
from scipy.integrate import quad

from perception.cloud import ellipsoid_gate, voxel_centroids
from perception.fit import ParabolaFitter, arc_length, solve_h
from perception.plane import PlaneError, fit_plane
from planner.frames import psi_from_attachments

L = 2.8


def quad_length(a, b, y_end):
    return quad(lambda y: math.sqrt(1 + (2 * a * y + b) ** 2), y_end, 0.0, epsabs=1e-13, epsrel=1e-13)[0]


@pytest.mark.parametrize("a,b,y_end", [(2.0, 2.8, -1.4), (5.0, 5.0, -1.0), (0.3, -0.2, -2.0), (1e-7, 0.4, -1.5), (3.0, 8.0, -0.8)])
def test_arc_length_matches_quadrature(a, b, y_end):
    assert arc_length(a, b, y_end) == pytest.approx(quad_length(a, b, y_end), rel=1e-10)


def test_solve_h_inverts_the_length():
    D = 1.4
    m = np.linspace(-1.5, 1.5, 13)
    h = solve_h(m, L, D)
    # h = a·D and b = m + h, so the parabola's arc length must be L (checked by quadrature)
    for mi, hi in zip(m, h):
        assert quad_length(hi / D, mi + hi, -D) == pytest.approx(L, rel=1e-9)


def _ipopt(y, z, w, y_b, rope_length, band, x0):
    """The paper's problem, solved by IPOPT: squared residuals, 0.9 L <= g <= 1.1 L, a >= 0."""
    x = ca.MX.sym("x", 3)
    A, B, C = x[0], x[1], x[2]
    obj = ca.sum1(ca.DM(w) * (A * ca.DM(y) ** 2 + B * ca.DM(y) + C - ca.DM(z)) ** 2)

    def F(v):
        return v * ca.sqrt(1 + v**2) + ca.asinh(v)

    g = (F(B) - F(B + 2 * A * y_b)) / (4 * A)
    solver = ca.nlpsol("s", "ipopt", {"x": x, "f": obj, "g": g},
                       {"ipopt.print_level": 0, "print_time": 0, "ipopt.tol": 1e-12, "ipopt.sb": "yes"})
    res = solver(x0=x0, lbx=[1e-9, -ca.inf, -ca.inf], ubx=[ca.inf] * 3, lbg=band[0] * rope_length, ubg=band[1] * rope_length)
    assert solver.stats()["success"]
    return np.array(res["x"]).ravel()


def _data(a_true, d, noise, rng, y_lo=-1.3, y_hi=-0.3, n=40):
    ys = np.linspace(y_lo, y_hi, n)
    zs = a_true * ys**2 + a_true * d * ys + rng.normal(0, noise, n)
    y = np.r_[0.0, ys, -d]
    z = np.r_[0.0, zs, 0.0]
    w = np.r_[100.0, np.ones(n), 100.0]
    return y, z, w


@pytest.mark.slow
@pytest.mark.parametrize("rope_length,expected", [(2.8, "none"), (2.0, "band_high"), (4.2, "band_low")])
def test_fit_agrees_with_ipopt(rope_length, expected):
    rng = np.random.default_rng(7)
    y, z, w = _data(2.0, 1.4, 0.01, rng)
    fit = ParabolaFitter(rope_length).fit(y, z, w, -1.4)
    ref = _ipopt(y, z, w, -1.4, rope_length, (0.9, 1.1), [1.0, 1.0, 0.0])
    assert fit.active == expected
    np.testing.assert_allclose([fit.a, fit.b, fit.c], ref, atol=1e-6)
    if expected != "none":
        bound = 1.1 if expected == "band_high" else 0.9
        assert quad_length(fit.a, fit.b, -1.4) == pytest.approx(bound * rope_length, rel=1e-9)


@pytest.mark.slow
def test_fit_with_a_hump_keeps_a_nonnegative_and_is_the_feasible_optimum():
    """Data bulging upwards (a < 0 unconstrained): the answer is the best feasible parabola, found here
    by brute force over a fine grid of (a, b) with c eliminated in closed form."""
    rng = np.random.default_rng(1)
    ys = np.linspace(-1.3, -0.2, 30)
    y = np.r_[0.0, ys, -1.5]
    z = np.r_[0.0, -0.8 * ys * (ys + 1.5) + rng.normal(0, 0.005, 30), 0.3]
    w = np.r_[100.0, np.ones(30), 100.0]
    fit = ParabolaFitter(L).fit(y, z, w, -1.5)
    assert fit.a >= 0
    assert 0.9 * L - 1e-9 <= quad_length(fit.a, fit.b, -1.5) <= 1.1 * L + 1e-9
    A, B = np.meshgrid(np.linspace(0, 4, 801), np.linspace(-6, 6, 1201), indexing="ij")
    g = arc_length(A, B, -1.5)
    feasible = (g >= 0.9 * L) & (g <= 1.1 * L)
    # cost with the optimal c for each (a, b)
    Sw, Sy, Sy2, Sz = w.sum(), w @ y, w @ y**2, w @ z
    C = (Sz - A * Sy2 - B * Sy) / Sw
    res = A[..., None] * y**2 + B[..., None] * y + C[..., None] - z
    cost = np.where(feasible, (res**2 * w).sum(-1), np.inf)
    assert fit.cost <= cost.min() + 1e-9
    k = np.unravel_index(np.argmin(cost), cost.shape)
    assert abs(fit.a - A[k]) < 0.02 and abs(fit.b - B[k]) < 0.03


def test_endpoints_only_goes_through_both_ends_with_the_rope_length():
    fit = ParabolaFitter(L).endpoints_only(-1.3, 0.2)
    assert fit.c == 0.0
    assert fit.a * 1.3**2 - fit.b * 1.3 == pytest.approx(0.2, abs=1e-12)
    assert quad_length(fit.a, fit.b, -1.3) == pytest.approx(L, rel=1e-10)


def test_endpoints_farther_apart_than_the_band_is_infeasible():
    assert ParabolaFitter(L).endpoints_only(-3.5, 0.0).active == "infeasible"
    y = np.array([0.0, -1.0, -2.0, -3.5])
    fit = ParabolaFitter(L).fit(y, np.zeros(4), np.ones(4), -3.5)
    assert fit.active == "infeasible"


# -- plane -----------------------------------------------------------------------------------------
def _plane_scene(rng, swing, dz=0.2):
    a1 = np.array([1.0, 2.0, 1.4])
    a2 = np.array([0.2, 3.1, 1.4 + dz])
    u = (a2 - a1) / np.linalg.norm(a2 - a1)
    e1 = np.cross(u, [0, 0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    down = math.cos(swing) * (-e2 if e2[2] > 0 else e2) + math.sin(swing) * e1  # in the swung plane
    s = rng.uniform(0, 1, 300)
    depth = 1.1 * np.sin(np.pi * s)
    rope = a1 + np.outer(s, a2 - a1) + np.outer(depth, down) + rng.normal(0, 0.003, (300, 3))
    normal = np.cross(u, down)
    return a1, a2, rope, normal / np.linalg.norm(normal)


@pytest.mark.parametrize("swing_deg", [0.0, 12.0, -25.0])
def test_plane_through_the_line_recovers_yaw_and_roll_despite_litter_on_the_water(swing_deg):
    rng = np.random.default_rng(3)
    a1, a2, rope, n_true = _plane_scene(rng, math.radians(swing_deg))
    litter = np.column_stack([rng.uniform(-1, 3, 2000), rng.uniform(0, 5, 2000), rng.normal(0, 0.005, 2000)])
    pts = np.vstack([rope, litter])  # many more water points than rope points
    plane = fit_plane(pts, a1, a2, tol=0.03)
    # (litter points within tol of the plane where it meets the water are inliers too: a small bias)
    assert math.degrees(math.acos(min(1.0, abs(plane.normal @ n_true)))) < 0.2
    # independent yaw: the horizontal trace of the true plane, oriented A2 -> A1
    trace = np.cross(n_true, [0, 0, 1.0])
    trace *= np.sign(trace @ (a1 - a2))
    assert math.degrees(abs(plane.psi - psi_from_attachments(trace, np.zeros(3)))) < 0.05
    # the roll is the plane's tilt from vertical
    assert math.degrees(abs(abs(plane.roll) - math.asin(abs(n_true[2])))) < 0.2
    assert plane.inliers[:300].mean() > 0.95 and plane.inliers[300:].mean() < 0.05


def test_open3d_generic_ransac_locks_onto_the_water_the_pitfall_we_avoid():
    """DESIGN.md §5: the generic plane RANSAC picks the water plane when litter floats on it."""
    rng = np.random.default_rng(3)
    a1, a2, rope, n_true = _plane_scene(rng, 0.0)
    litter = np.column_stack([rng.uniform(-1, 3, 2000), rng.uniform(0, 5, 2000), rng.normal(0, 0.005, 2000)])
    o3d.utility.random.seed(0)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.vstack([rope, litter, a1[None], a2[None]])))
    model, _ = pcd.segment_plane(0.03, 3, 200)
    assert abs(model[2]) > 0.99  # horizontal: the water
    assert abs(fit_plane(np.vstack([rope, litter]), a1, a2, 0.03).normal[2]) < 0.5


def test_plane_with_no_points_is_the_vertical_plane_and_vertical_line_is_an_error():
    a1, a2 = np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.5, 1.3])
    plane = fit_plane(np.empty((0, 3)), a1, a2, 0.03)
    assert plane.vertical_fallback and abs(plane.roll) < 1e-12
    assert plane.psi == pytest.approx(psi_from_attachments(a1, a2), abs=1e-12)
    with pytest.raises(PlaneError, match="vertically above"):
        fit_plane(np.empty((0, 3)), a1, a1 + [0, 0, 1.0], 0.03)


# -- cloud -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("offset,voxel", [((0.3, -1.0, 1.2), 0.01), ((-0.2, 0.1, 0.9), 0.002)])
def test_voxel_centroids_match_open3d(offset, voxel):
    rng = np.random.default_rng(0)
    pts = rng.normal(0, 0.2, (5000, 3)) + offset
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    ref = np.asarray(pcd.voxel_down_sample(voxel).points)
    origin = pts.min(0) - voxel * 0.5  # open3d anchors its grid half a voxel below the minimum
    ours = voxel_centroids(pts, voxel, origin)
    assert len(ours) == len(ref)
    key = lambda p: np.lexsort(np.round(p, 9).T)  # noqa: E731
    np.testing.assert_allclose(ours[key(ours)], ref[key(ref)], atol=1e-12)


def test_voxel_centroids_come_in_key_order_and_average_their_points():
    pts = np.array([[0.015, 0.0, 0.0], [-0.005, 0.0, 0.0], [0.012, 0.0, 0.0], [-0.001, 0.004, -0.02]])
    out = voxel_centroids(pts, 0.01)
    # keys: (1,0,0) twice, (-1,0,0), (-1,0,-2): lexicographic order (-1,0,-2), (-1,0,0), (1,0,0)
    np.testing.assert_allclose(out, [[-0.001, 0.004, -0.02], [-0.005, 0.0, 0.0], [0.0135, 0.0, 0.0]])
    far = pts + [3.0e4, 0.0, 0.0]  # keys beyond the packing's range: the same grouping
    np.testing.assert_allclose(voxel_centroids(far, 0.01), out + [3.0e4, 0.0, 0.0], atol=1e-9)


def test_ellipsoid_gate_against_direct_distances():
    a1, a2 = np.array([0.0, 0.0, 1.5]), np.array([0.0, -1.4, 1.5])
    rng = np.random.default_rng(2)
    pts = rng.uniform(-2, 2, (1000, 3))
    keep = ellipsoid_gate(pts, a1, a2, L, 0.05)
    for p, k in zip(pts, keep):
        assert k == (math.dist(p, a1) + math.dist(p, a2) <= L + 0.05)
