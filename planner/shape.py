"""The optimal rope-shape planner: from a scenario to a `Plan` (DESIGN.md §4, paper Methods).

Per time step k the paper solves

    min_{a, d}  J = t(a, d) + w_gr,k · f_gr(a, d)     s.t.  g(a, d) = L,  d_min ≤ d ≤ d_max,k,  a ≥ 0
    w_gr,k = w / (1 + exp(-k_gr (k_pos - ‖p_hook,k - p_litter‖)))

(t the end tension [N], f_gr = L_hook - d_hook the unused hook width [m], both from planner.rope).
The length condition leaves one degree of freedom, the end slope u = a·d: d(u) decreases, so the
box on d is the box u ∈ [u(d_max,k), u(d_min)] and

    J_k(u) = t(u) + w_gr,k (L_hook - d_hook(u)),   J_k'(u) = t'(u) - w_gr,k d_hook'(u)   (closed form).

Per-step solve (`max_separation_rate: null`, exactly the paper's problem):
  1. global bracketing, vectorised over all steps: t and d_hook on one shared log-spaced grid of u
     (the grid does not depend on k, so J_k on the grid is an outer sum, N×K additions), plus each
     step's own bounds;
  2. bisection on the sign of J_k' inside the bracket, to ~1e-13 relative;
  3. certification and polish: at steps on a bound, the sign of J_k' (KKT); all steps with an
     interior optimum go into one CasADi/IPOPT solve at once (variables u_k and v_k = a d_hook with
     F(v) = F(u) L_hook/L, bounds on u), warm-started with the primal solution and its exact
     multipliers; it converges in one or two iterations. Per step the better of the two (by the
     exact J_k) is kept and the largest difference is reported in `Plan.solver`.

Horizon solve (`max_separation_rate: r`): the same NLP over the whole horizon plus
|d_{k+1} - d_k| ≤ r / rate_hz, solved by IPOPT from the per-step optimum passed through a
forward/backward rate limiter (d ≡ d_min is always feasible, so the problem is too). Where no rate
constraint is active the horizon optimum is the per-step optimum, so IPOPT only gets the windows
around the places where the limit binds (grown until their links to the rest are inactive).

Robot trajectories (W):  p_1,2 = z_att e_z + p_hook + R_z(ψ)(a (d/2)² e_z ± (d/2) e_y),  yaw ψ.
Their velocities are differentiated analytically:
    v_1,2 = v_hook + ṡ e_z ± (ḋ/2) y_T ∓ ψ̇ (d/2) x_T,    s = sag = u d / 4
with ψ̇ from the reference's acceleration and ḋ from the implicit function theorem on J_k'(u) = 0
(u̇ = w_gr' d_hook'(u) / J_k''(u)), zero at d_min, and the limit's own rate where d = d_max,k. With a
rate limit, ḋ is the central difference of the optimised d (smooth to solver tolerance).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from planner import rope as rp
from planner.frames import R_world_tool, planned_parabola_in_P, tool_y_axis, wrap_angle
from planner.plan import Plan, RobotTrajectory, ServoReference
from planner.reference import HookReference, build_reference
from planner.scenario import Scenario
from planner.validate import InputError

log = logging.getLogger(__name__)

GRID_POINTS = 192  # shared u grid for global bracketing
_BISECTIONS = 48


# --------------------------------------------------------------------------------------------------
# Objective pieces
# --------------------------------------------------------------------------------------------------
def sigmoid_weight(distance: np.ndarray | float, w: float, k_gr: float, k_pos: float) -> np.ndarray:
    """w_gr = w / (1 + exp(-k_gr (k_pos - distance))) [N/m]; distance = ‖p_hook - p_litter‖ [m]."""
    x = -k_gr * (k_pos - np.asarray(distance, dtype=float))
    with np.errstate(over="ignore"):  # exp → inf gives weight 0, which is right
        return w / (1.0 + np.exp(x))


def sigmoid_weight_rate(distance: np.ndarray, distance_rate: np.ndarray, w: float, k_gr: float, k_pos: float) -> np.ndarray:
    """d w_gr / dt [N/(m s)] = -w σ(1-σ) k_gr ṙ, with σ = w_gr / w."""
    if w == 0.0:
        return np.zeros_like(np.asarray(distance, dtype=float))
    sig = sigmoid_weight(distance, 1.0, k_gr, k_pos)
    return -w * sig * (1.0 - sig) * k_gr * np.asarray(distance_rate, dtype=float)


@dataclass(frozen=True)
class StepProblem:
    """The per-step problems of one horizon in the variable u: rope data, weights and u bounds."""

    length: float  # L [m]
    hook_length: float  # L_hook [m]
    rope_mass: float  # m [kg]
    w_gr: np.ndarray  # (N,) [N/m]
    u_lo: np.ndarray  # (N,) from d_max,k
    u_hi: float  # from d_min

    def objective(self, u: np.ndarray) -> np.ndarray:
        """J_k(u) [N] per step (u of shape (N,))."""
        dh, _ = rp.hook_width_from_u(u, self.length, self.hook_length)
        return rp.tension(u, self.rope_mass) + self.w_gr * (self.hook_length - dh)

    def gradient(self, u: np.ndarray, w_gr: np.ndarray | None = None) -> np.ndarray:
        """J_k'(u) [N] per step."""
        _, ddh = rp.hook_width_from_u(u, self.length, self.hook_length)
        w = self.w_gr if w_gr is None else w_gr
        return rp.tension_derivative(u, self.rope_mass) - w * ddh


# --------------------------------------------------------------------------------------------------
# Per-step optimum in numpy
# --------------------------------------------------------------------------------------------------
def solve_steps_numpy(problem: StepProblem) -> np.ndarray:
    """Global per-step minimiser u_k of J_k over [u_lo,k, u_hi] (see the module docstring)."""
    L, Lh, m = problem.length, problem.hook_length, problem.rope_mass
    w = problem.w_gr
    u_lo = problem.u_lo
    u_hi = np.full_like(u_lo, problem.u_hi)
    grid = np.geomspace(float(u_lo.min()), problem.u_hi, GRID_POINTS)
    t_grid = rp.tension(grid, m)
    f_grid = Lh - rp.hook_width_from_u(grid, L, Lh)[0]
    # J on the grid, with points outside a step's own bounds excluded
    J = t_grid[None, :] + w[:, None] * f_grid[None, :]
    inside = (grid[None, :] >= u_lo[:, None]) & (grid[None, :] <= problem.u_hi)
    J = np.where(inside, J, np.inf)
    j = np.argmin(J, axis=1)
    rows = np.arange(J.shape[0])
    any_in = np.any(inside, axis=1)
    j_best = np.where(any_in, J[rows, j], np.inf)
    J_lo, J_hi = problem.objective(u_lo), problem.objective(u_hi)
    first_in = np.argmax(inside, axis=1)
    last_in = GRID_POINTS - 1 - np.argmax(inside[:, ::-1], axis=1)
    # bracket of the best candidate: the grid argmin's neighbours, or a bound and its nearest grid point
    lo = np.where(j > 0, grid[np.maximum(j - 1, 0)], u_lo)
    hi = np.where(j < GRID_POINTS - 1, grid[np.minimum(j + 1, GRID_POINTS - 1)], u_hi)
    best_lo = (J_lo <= j_best) & (J_lo <= J_hi)
    best_hi = ~best_lo & (J_hi < j_best)
    lo = np.where(best_lo, u_lo, np.where(best_hi, grid[last_in], lo))
    hi = np.where(best_lo, grid[first_in], np.where(best_hi, u_hi, hi))
    lo = np.where(any_in, lo, u_lo)
    hi = np.where(any_in, hi, u_hi)
    lo = np.clip(lo, u_lo, u_hi)
    hi = np.maximum(np.clip(hi, u_lo, u_hi), lo)
    g_lo, g_hi = problem.gradient(lo), problem.gradient(hi)
    a, b = lo.copy(), hi.copy()
    for _ in range(_BISECTIONS):
        mid = 0.5 * (a + b)
        up = problem.gradient(mid) > 0.0
        b = np.where(up, mid, b)
        a = np.where(up, a, mid)
    root = np.where(g_lo >= 0.0, lo, np.where(g_hi <= 0.0, hi, 0.5 * (a + b)))
    # keep the best of: refined point, both bounds (guards against non-smooth corner cases)
    cand = np.stack([root, u_lo, u_hi])
    vals = np.stack([problem.objective(root), J_lo, J_hi])
    return cand[np.argmin(vals, axis=0), np.arange(cand.shape[1])]


# --------------------------------------------------------------------------------------------------
# CasADi: the whole-horizon NLP (polish of the per-step optimum, and the rate-limited problem)
# --------------------------------------------------------------------------------------------------
def _step_functions(length: float, hook_length: float, rope_mass: float):
    """CasADi functions of one step: J(x=[u, v], w), g(x) = F(v) - F(u) L_hook/L, d(x)."""
    import casadi as ca

    x = ca.SX.sym("x", 2)
    w = ca.SX.sym("w")
    u, v = x[0], x[1]

    def F(z):
        return z * ca.sqrt(1 + z * z) + ca.asinh(z)

    J = rope_mass * rp.G * ca.sqrt(1 + u * u) / (2 * u) + w * (hook_length - 2 * length * v / F(u))
    g = F(v) - F(u) * hook_length / length
    d = 2 * u * length / F(u)
    return (ca.Function("J", [x, w], [J]), ca.Function("g", [x, w], [g]), ca.Function("d", [x], [d]))


def _horizon_solver(n: int, length: float, hook_length: float, rope_mass: float, rate_limited: bool,
                    warm: bool, tol: float = 1e-10):
    """IPOPT over n steps; decision vector interleaved [u_0, v_0, u_1, v_1, …]; parameter w_gr (n)."""
    import casadi as ca

    Jf, gf, df = _step_functions(length, hook_length, rope_mass)
    X = ca.MX.sym("X", 2, n)
    W = ca.MX.sym("W", 1, n)
    cons = [ca.vec(gf.map(n)(X, W))]
    if rate_limited and n > 1:
        D = df.map(n)(X)
        cons.append(ca.vec(D[:, 1:] - D[:, :-1]))
    nlp = {"x": ca.vec(X), "p": ca.vec(W), "f": ca.sum2(Jf.map(n)(X, W)), "g": ca.vertcat(*cons)}
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": tol,
            "ipopt.max_iter": 500, "ipopt.constr_viol_tol": 1e-10, "ipopt.bound_relax_factor": 0.0}
    if warm:
        opts.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-9,
                     "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9,
                     "ipopt.warm_start_slack_bound_push": 1e-9})
    return ca.nlpsol("horizon", "ipopt", nlp, opts)


def _v_of_u(u: np.ndarray, problem: StepProblem) -> np.ndarray:
    return rp.arc_function_inverse(rp.arc_function(u) * problem.hook_length / problem.length)


def polish_with_casadi(u0: np.ndarray, problem: StepProblem) -> tuple[np.ndarray, dict]:
    """Certify the numpy optimum u0: KKT signs at active bounds, one IPOPT solve for the interior steps.

    At a step whose optimum sits on a bound the certificate is the sign of J_k' there (it must push
    outwards: J' ≤ 0 at u_hi, J' ≥ 0 at u_lo). The steps with an interior optimum go into one
    IPOPT solve (variables u_k, v_k, constraint F(v) = F(u) L_hook/L, bounds on u), warm-started with
    u0 and its exact multiplier λ_k = w_gr,k L / (F(u) √(1+v²)); it converges in an iteration or two.
    Per step the better of the two (by the exact J_k) is kept. Returns (u, report).
    """
    L = problem.length
    grad = problem.gradient(u0)
    at_hi = u0 >= problem.u_hi * (1 - 1e-12)
    at_lo = (u0 <= problem.u_lo * (1 + 1e-12)) & ~at_hi
    scale = np.maximum(np.abs(problem.objective(u0)), 1.0)
    kkt_bad = (at_hi & (grad > 1e-9 * scale)) | (at_lo & (grad < -1e-9 * scale))
    report: dict = {"bound_active_steps": int(np.sum(at_hi | at_lo)), "kkt_violations": int(np.sum(kkt_bad))}
    if np.any(kkt_bad):
        log.warning("%d steps violate the KKT sign condition at a bound", int(np.sum(kkt_bad)))
    inner = np.flatnonzero(~(at_hi | at_lo))
    report["interior_steps"] = int(inner.size)
    if inner.size == 0:
        report.update({"casadi_status": "not needed (all steps on a bound)", "casadi_iterations": 0,
                       "casadi_success": True, "max_polish_change_m": 0.0})
        return u0.copy(), report
    m = inner.size
    sub = StepProblem(L, problem.hook_length, problem.rope_mass, problem.w_gr[inner], problem.u_lo[inner],
                      problem.u_hi)
    ui = u0[inner]
    solver = _horizon_solver(m, L, sub.hook_length, sub.rope_mass, rate_limited=False, warm=True)
    v0 = _v_of_u(ui, sub)
    lam_g = sub.w_gr * L / (rp.arc_function(ui) * np.sqrt(1.0 + v0 * v0))
    res = solver(x0=np.column_stack([ui, v0]).ravel(), p=sub.w_gr,
                 lbx=np.column_stack([sub.u_lo, np.zeros(m)]).ravel(),
                 ubx=np.column_stack([np.full(m, sub.u_hi), np.full(m, np.inf)]).ravel(),
                 lbg=0.0, ubg=0.0, lam_g0=lam_g, lam_x0=np.zeros(2 * m))
    stats = solver.stats()
    u1 = np.clip(np.asarray(res["x"]).ravel()[0::2], sub.u_lo, sub.u_hi)
    better = sub.objective(u1) < sub.objective(ui)
    u = u0.copy()
    u[inner] = np.where(better, u1, ui)
    change = np.abs(rp.separation_from_u(u1, L) - rp.separation_from_u(ui, L))
    report.update({"casadi_status": stats["return_status"], "casadi_iterations": int(stats["iter_count"]),
                   "casadi_success": bool(stats["success"]), "max_polish_change_m": float(np.max(change))})
    if not stats["success"]:
        log.warning("CasADi certification of the per-step optimum did not converge (%s); keeping the "
                    "numpy optimum", stats["return_status"])
    return u, report


def rate_limit(d: np.ndarray, step: float, d_min: float, d_max: np.ndarray) -> np.ndarray:
    """A sequence close to d with |Δd| ≤ step, by a forward then a backward clipping pass (initial guess)."""
    out = np.clip(d, d_min, d_max).copy()
    for k in range(1, out.size):
        out[k] = min(max(out[k], out[k - 1] - step), out[k - 1] + step)
    for k in range(out.size - 2, -1, -1):
        out[k] = min(max(out[k], out[k + 1] - step), out[k + 1] + step)
    return np.clip(out, d_min, d_max)


def _dilate(mask: np.ndarray, margin: int) -> np.ndarray:
    """mask grown by `margin` samples on both sides."""
    if margin <= 0 or not mask.any():
        return mask.copy()
    return np.convolve(mask.astype(float), np.ones(2 * margin + 1), mode="same") > 0.5


def solve_rate_limited(u_step: np.ndarray, problem: StepProblem, d_min: float, d_max: np.ndarray,
                       step: float, source=None) -> tuple[np.ndarray, dict]:
    """The whole-horizon problem with |d_{k+1} - d_k| ≤ step [m per sample].

    Away from where the limit binds, the horizon optimum *is* the per-step optimum d* (KKT: a step
    whose rate constraints are inactive satisfies its own J_k' = 0 or sits on its bound). So IPOPT
    gets only the windows where the rate-limited guess differs from d*, grown by a margin, all in one
    solve; a window's link to its fixed neighbours becomes a bound on its first/last d. If such a
    link ends up active, the windows grow and the solve repeats (at worst over the whole horizon).
    Returns (u, report).
    """
    n = u_step.size
    L = problem.length
    d_star = rp.separation_from_u(u_step, L)
    d_guess = rate_limit(d_star, step, d_min, d_max)
    changed = np.abs(d_guess - d_star) > 1e-12
    violated = np.abs(np.diff(d_star)) > step
    changed[:-1] |= violated
    changed[1:] |= violated
    inner_step = step * (1.0 - 1e-7)  # a hair inside, so the solver's tolerance cannot exceed the limit
    margin = max(25, int(0.25 * np.sum(changed)))
    total_iterations = 0
    for attempt in range(8):
        window = _dilate(changed, margin) if attempt < 7 and margin < n else np.ones(n, bool)
        idx = np.flatnonzero(window)
        m = idx.size
        starts = np.flatnonzero(window & ~np.concatenate([[False], window[:-1]]))
        ends = np.flatnonzero(window & ~np.concatenate([window[1:], [False]]))
        d_lo = np.full(m, d_min)
        d_hi = d_max[idx].copy()
        pos = {int(k): i for i, k in enumerate(idx)}
        for s0 in starts:  # the step before the window is fixed at d*
            if s0 > 0:
                i = pos[int(s0)]
                d_lo[i] = max(d_lo[i], d_star[s0 - 1] - inner_step)
                d_hi[i] = min(d_hi[i], d_star[s0 - 1] + inner_step)
        for e0 in ends:
            if e0 < n - 1:
                i = pos[int(e0)]
                d_lo[i] = max(d_lo[i], d_star[e0 + 1] - inner_step)
                d_hi[i] = min(d_hi[i], d_star[e0 + 1] + inner_step)
        if np.any(d_lo > d_hi):  # a fixed neighbour leaves no room: grow the windows
            margin *= 3
            continue
        u_lo = np.maximum(rp.u_from_separation(np.maximum(d_hi, 1e-9), L), problem.u_lo[idx])
        u_hi = np.minimum(rp.u_from_separation(np.maximum(d_lo, 1e-9), L), problem.u_hi)
        u0 = np.clip(rp.u_from_separation(np.clip(d_guess[idx], d_lo, d_hi), L), u_lo, u_hi)
        sub = StepProblem(L, problem.hook_length, problem.rope_mass, problem.w_gr[idx], u_lo, problem.u_hi)
        solver = _horizon_solver(m, L, problem.hook_length, problem.rope_mass, rate_limited=True, warm=False,
                                 tol=1e-9)
        # consecutive variables in different windows are not neighbours in time: no constraint between them
        linked = np.diff(idx) == 1
        lbg = np.concatenate([np.zeros(m), np.where(linked, -inner_step, -np.inf)])
        ubg = np.concatenate([np.zeros(m), np.where(linked, inner_step, np.inf)])
        res = solver(x0=np.column_stack([u0, _v_of_u(u0, sub)]).ravel(), p=sub.w_gr,
                     lbx=np.column_stack([u_lo, np.zeros(m)]).ravel(),
                     ubx=np.column_stack([u_hi, np.full(m, np.inf)]).ravel(), lbg=lbg, ubg=ubg)
        stats = solver.stats()
        total_iterations += int(stats["iter_count"])
        if not stats["success"]:
            raise InputError(f"the whole-horizon solve with the separation rate limit failed ({stats['return_status']})",
                             "robots.max_separation_rate", source)
        u = u_step.copy()
        u[idx] = np.clip(np.asarray(res["x"]).ravel()[0::2], u_lo, u_hi)
        if m == n:
            break
        d = rp.separation_from_u(u, L)
        # the windows are right if no link to a fixed neighbour is (nearly) active
        gaps = np.abs(np.diff(d))
        border = np.zeros(n - 1, bool)
        border[starts[starts > 0] - 1] = True
        border[ends[ends < n - 1]] = True
        if not np.any(border & (gaps > step * (1.0 - 1e-4))):
            break
        margin *= 3
    return u, {"casadi_status": stats["return_status"], "casadi_iterations": total_iterations,
               "casadi_success": True, "window_steps": int(m), "window_rounds": attempt + 1}


# --------------------------------------------------------------------------------------------------
# Baseline: the straightforward one-IPOPT-solve-per-step planner (benchmark and cross-check)
# --------------------------------------------------------------------------------------------------
class PerStepIpopt:
    """The paper's problem in its own variables (a, d, d_hook), one IPOPT solve per step.

    Built once; each `solve` passes w_gr and d_max as parameters and warm-starts from the previous
    step. Constraints: F(a d) = 2 a L, F(a d_hook) = 2 a L_hook (the length conditions multiplied by
    2a, which keeps them finite), d_min ≤ d ≤ d_max, a ≥ 1e-3.
    """

    def __init__(self, length: float, hook_length: float, rope_mass: float, d_min: float):
        import casadi as ca

        a, d, dh = ca.SX.sym("a"), ca.SX.sym("d"), ca.SX.sym("dh")
        w, dmax = ca.SX.sym("w"), ca.SX.sym("dmax")

        def F(z):
            return z * ca.sqrt(1 + z * z) + ca.asinh(z)

        u = a * d
        J = rope_mass * rp.G * ca.sqrt(1 + u * u) / (2 * u) + w * (hook_length - dh)
        g = ca.vertcat(F(a * d) - 2 * a * length, F(a * dh) - 2 * a * hook_length, d - dmax)
        self._solver = ca.nlpsol("step", "ipopt", {"x": ca.vertcat(a, d, dh), "p": ca.vertcat(w, dmax), "f": J, "g": g},
                                 {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10})
        self.length, self.hook_length, self.d_min = length, hook_length, d_min
        d0 = 0.5 * (d_min + length)
        a0 = float(rp.curvature_from_u(rp.u_from_separation(d0, length), length))
        self._x = np.array([a0, d0, float(rp.hook_width(a0, hook_length))])

    def solve(self, w_gr: float, d_max: float) -> tuple[float, float]:
        """(a [1/m], d [m]) of one step."""
        res = self._solver(x0=self._x, p=[w_gr, d_max], lbx=[1e-3, self.d_min, 0.0],
                           ubx=[np.inf, self.length, self.hook_length], lbg=[0, 0, -np.inf], ubg=[0, 0, 0])
        self._x = np.asarray(res["x"]).ravel()
        return float(self._x[0]), float(self._x[1])

    def solve_all(self, w_gr: np.ndarray, d_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out = np.array([self.solve(float(w), float(m)) for w, m in zip(w_gr, d_max)])
        return out[:, 0], out[:, 1]


# --------------------------------------------------------------------------------------------------
# The pipeline
# --------------------------------------------------------------------------------------------------
def hook_reference(scenario: Scenario) -> HookReference:
    """The scenario's hook reference as a continuous-time trajectory."""
    spec = scenario.hook_reference
    return build_reference(spec.start, spec.segments, scenario.litter_prior, spec.litter_tolerance, scenario.source,
                           max_accel=spec.max_accel)


def separation_limits(scenario: Scenario, z_hook: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(d_max (N,), d_max^h (N,), d_max^t) [m]; an `InputError` when d_max < d_min anywhere."""
    rope, robots = scenario.rope, scenario.robots
    d_h = rp.d_max_height(z_hook, robots.min_height, rope.attach_offset, rope.length)
    d_t = rp.d_max_roll(robots.max_roll, rope.mass, robots.mass, rope.length)
    d_max = np.minimum(d_h, d_t)
    bad = d_max < robots.min_separation
    if np.any(bad):
        k = int(np.argmax(bad))
        if d_t < robots.min_separation:
            why = (f"robots.max_roll_deg = {robots.max_roll_deg:g}° allows at most d = {d_t:.3f} m "
                   f"(robot mass {robots.mass:g} kg, rope mass {rope.mass:g} kg)")
        else:
            why = (f"robots.min_height = {robots.min_height:g} m allows at most d = {d_h[k]:.3f} m when the hook "
                   f"is at z = {z_hook[k]:.2f} m (sample {k})")
        raise InputError(f"infeasible: d_max < d_min = {robots.min_separation:g} m — {why}",
                         "robots.min_separation", scenario.source)
    return d_max, d_h, d_t


def _d_max_rate(d_max: np.ndarray, d_h: np.ndarray, d_t: float, z_rate: np.ndarray, length: float) -> np.ndarray:
    """d(d_max)/dt [m/s] where d_max is the height limit: -4 d'(u) ż / (d + u d'(u))."""
    u = rp.u_from_separation(np.maximum(d_max, 1e-9), length)
    dd = rp.separation_from_u_derivative(u, length)
    rate = -4.0 * dd * z_rate / (d_max + u * dd)
    height_active = (d_h <= d_t) & (d_h < length)
    return np.where(height_active, rate, 0.0)


def separation_rate_per_step(u: np.ndarray, problem: StepProblem, w_rate: np.ndarray, d_max: np.ndarray,
                             d_h: np.ndarray, d_t: float, z_rate: np.ndarray) -> np.ndarray:
    """ḋ [m/s] of the per-step optimum, analytically.

    Interior optimum: J_k'(u) = 0 moves with w_gr, u̇ = ẇ_gr d_hook'(u) / J_k''(u) (J'' by a central
    difference in u of the closed-form J', not in time). On d_min: 0. On d_max^h: that limit's rate.
    """
    L = problem.length
    h = 1e-6 * np.maximum(u, 1e-3)
    J2 = (problem.gradient(u + h) - problem.gradient(u - h)) / (2.0 * h)
    _, ddh = rp.hook_width_from_u(u, L, problem.hook_length)
    u_rate = np.where(J2 > 0, w_rate * ddh / np.where(J2 > 0, J2, 1.0), 0.0)
    at_hi = u >= problem.u_hi * (1 - 1e-9)
    at_lo = (u <= problem.u_lo * (1 + 1e-9)) & ~at_hi
    d_rate = np.where(at_hi, 0.0, rp.separation_from_u_derivative(u, L) * u_rate)
    return np.where(at_lo, _d_max_rate(d_max, d_h, d_t, z_rate, L), d_rate)


def robot_trajectories(t: np.ndarray, p_hook: np.ndarray, v_hook: np.ndarray, psi: np.ndarray, psi_rate: np.ndarray,
                       u: np.ndarray, d_rate: np.ndarray, length: float, attach_offset: float
                       ) -> tuple[RobotTrajectory, RobotTrajectory]:
    """Both robots' CoM trajectories (W) for the rope shape u (N,) and its separation rate ḋ (N,).

        p_1,2 = p_hook + (z_att + s) e_z ± (d/2) y_T,     s = u d / 4
        v_1,2 = v_hook + ṡ e_z ± (ḋ/2) y_T ∓ ψ̇ (d/2) x_T   (ψ̇ e_z × y_T = -ψ̇ x_T)
    """
    d = rp.separation_from_u(u, length)
    dd_du = rp.separation_from_u_derivative(u, length)
    u_rate = d_rate / np.where(np.abs(dd_du) > 0, dd_du, -1e-12)
    sag = u * d / 4.0
    sag_rate = (u_rate * d + u * d_rate) / 4.0
    x_t = R_world_tool(psi)[:, :, 0]
    y_t = tool_y_axis(psi)
    ez = np.array([0.0, 0.0, 1.0])
    centre = p_hook + (attach_offset + sag)[:, None] * ez
    centre_v = v_hook + sag_rate[:, None] * ez
    half = (0.5 * d)[:, None]
    half_rate = (0.5 * d_rate)[:, None]
    spin = (psi_rate * 0.5 * d)[:, None] * x_t
    robot1 = RobotTrajectory(centre + half * y_t, centre_v + half_rate * y_t - spin, psi.copy(), t, psi_rate.copy())
    robot2 = RobotTrajectory(centre - half * y_t, centre_v - half_rate * y_t + spin, psi.copy(), t, psi_rate.copy())
    return robot1, robot2


def plan_scenario(scenario: Scenario) -> Plan:
    """The whole pipeline: hook reference → per-step (or horizon) optimum → robot trajectories."""
    rope, robots, weights = scenario.rope, scenario.robots, scenario.weights
    L, Lh, m = rope.length, rope.hook_length, rope.mass
    rate = scenario.hook_reference.rate_hz
    reference = hook_reference(scenario)
    t, p_hook, v_hook, acc_hook = reference.sample(rate)
    psi, psi_rate = reference.travel_yaw(t, v_hook, acc_hook)
    _check_yaw(psi, psi_rate, t, reference, scenario)

    # the separation opens near every piece the plan believes in (the nearest prior's distance)
    priors = scenario.litter_priors
    nearest = np.argmin(np.linalg.norm(p_hook[:, None, :] - priors[None, :, :], axis=2), axis=1)
    rel = p_hook - priors[nearest]
    dist = np.linalg.norm(rel, axis=1)
    w_gr = sigmoid_weight(dist, weights.w, weights.k_gr, weights.k_pos)
    d_max, d_h, d_t = separation_limits(scenario, p_hook[:, 2])
    d_min = robots.min_separation
    problem = StepProblem(L, Lh, m, w_gr, rp.u_from_separation(d_max, L), float(rp.u_from_separation(d_min, L)))

    u, info = polish_with_casadi(solve_steps_numpy(problem), problem)
    info["method"] = "per-step"
    d = rp.separation_from_u(u, L)
    d_rate = None
    if robots.max_separation_rate is not None and t.size > 1:
        step = robots.max_separation_rate / rate
        if np.max(np.abs(np.diff(d))) > step:
            u, horizon_info = solve_rate_limited(u, problem, d_min, d_max, step, scenario.source)
            info = {"method": "horizon", "per_step": info, **horizon_info}
            d = rp.separation_from_u(u, L)
            d_rate = np.gradient(d, t)  # of the converged optimum: smooth to solver tolerance
        else:
            info["method"] = "per-step (rate limit not binding)"
    if d_rate is None:
        r_rate = np.einsum("ij,ij->i", rel, v_hook) / np.maximum(dist, 1e-9)
        w_rate = sigmoid_weight_rate(dist, r_rate, weights.w, weights.k_gr, weights.k_pos)
        d_rate = separation_rate_per_step(u, problem, w_rate, d_max, d_h, d_t, v_hook[:, 2])

    robot1, robot2 = robot_trajectories(t, p_hook, v_hook, psi, psi_rate, u, d_rate, L, rope.attach_offset)
    roll = np.degrees(rp.required_roll(u, m, robots.mass))
    _check_limits(d, d_min, d_max, np.minimum(robot1.position[:, 2], robot2.position[:, 2]), roll, scenario)
    a = rp.curvature_from_u(u, L)
    sa, sb, _ = planned_parabola_in_P(a, d)
    return Plan(
        rate_hz=rate, t=t, hook=p_hook, hook_velocity=v_hook, a=a, d=d, psi=psi, tension=rp.tension(u, m),
        roll_deg=roll, w_gr=w_gr, d_max=d_max, robot1=robot1, robot2=robot2,
        servo_reference=ServoReference(sa, sb, psi.copy(), t), scenario=scenario.raw, rope_length=L,
        attach_offset=rope.attach_offset, d_min=d_min, separation_rate=d_rate, psi_rate=psi_rate,
        sag=u * d / 4.0, hook_width=rp.hook_width_from_u(u, L, Lh)[0], d_max_height=d_h, d_max_roll=float(d_t),
        rope_mass=m, hook_length=Lh, solver=info, litter_priors=litter_priors(scenario),
    )


def litter_priors(scenario: Scenario) -> list[dict]:
    """The plan's litter priors [{xy, sigma}] from the scenario's pieces (the litter tracker's seeds);
    a piece given without one states planner.scenario.DEFAULT_PRIOR_SIGMA."""
    return [{"xy": [float(v) for v in np.asarray(p.prior, float)[:2]], "sigma": float(p.sigma)}
            for p in scenario.litter]


def _check_limits(d, d_min, d_max, z_low, roll_deg, scenario: Scenario) -> None:
    """Last line of defence: the plan keeps every limit it was given (an internal error otherwise)."""
    robots = scenario.robots
    tol = 1e-6
    problems = []
    if np.any(d < d_min - tol) or np.any(d > d_max + tol):
        problems.append("separation outside [d_min, d_max]")
    if np.any(z_low < robots.min_height - tol):
        problems.append(f"a robot below min_height ({z_low.min():.3f} m)")
    if np.any(roll_deg > robots.max_roll_deg + tol):
        problems.append(f"required roll above max_roll_deg ({roll_deg.max():.2f}°)")
    if problems:
        raise RuntimeError("planner bug: the plan violates its limits: " + "; ".join(problems))


def _check_yaw(psi: np.ndarray, psi_rate: np.ndarray, t: np.ndarray, reference: HookReference, scenario: Scenario) -> None:
    """Turns of the travel direction faster than robots.max_yaw_rate_deg would swing both robots around
    the hook at once (a jump of up to d in their setpoints): an error naming the segment."""
    limit = scenario.robots.max_yaw_rate
    if t.size < 2:
        return
    dt = np.diff(t)
    jump = np.abs(wrap_angle(np.diff(psi))) / dt
    # the sampled jump includes the continuous turning: compare with 1.5× the limit plus a margin
    worst_jump, worst_rate = int(np.argmax(jump)), int(np.argmax(np.abs(psi_rate)))
    if jump[worst_jump] > 1.5 * limit + 1e-6 or abs(psi_rate[worst_rate]) > limit * (1 + 1e-9):
        k = worst_jump if jump[worst_jump] > 1.5 * limit + 1e-6 else worst_rate
        seg = reference.segments[int(reference.segment_index(t[min(k + 1, t.size - 1)]))]
        turn = math.degrees(abs(wrap_angle(psi[min(k + 1, t.size - 1)] - psi[k])))
        rate_deg = math.degrees(max(jump[worst_jump], abs(psi_rate[worst_rate])))
        raise InputError(
            f"the hook's direction of travel turns at {rate_deg:.0f}°/s near t = {t[k]:.2f} s ({turn:.0f}° in one "
            f"sample), more than robots.max_yaw_rate_deg = {scenario.robots.max_yaw_rate_deg:g}°/s: both robots "
            "would swing around the hook; join the directions with an arc or waypoints", seg.key, scenario.source)
