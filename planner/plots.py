"""Figures of a plan for a person to check before flying it (matplotlib, Agg backend, PNG).

    trajectories.png  3-D view and top view (x north up the page… as in the world frame W) of the hook
                      reference, both robots' CoM trajectories, the rope at a few instants and the litter
    timeseries.png    d with d_min / d_max, a, ψ, tension, roll (with its limit) and w_gr over time

Only files are written; nothing is shown on screen.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from planner.frames import R_world_tool  # noqa: E402
from planner.plan import Plan  # noqa: E402

HOOK, R1, R2, LITTER, ROPE = "#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#7f7f7f"


def rope_curve(plan: Plan, k: int, n: int = 40) -> np.ndarray:
    """The planned parabola at sample k in the world frame, (n, 3) [m], from robot 2's attachment to robot 1's."""
    y = np.linspace(-0.5 * plan.d[k], 0.5 * plan.d[k], n)
    pts_T = np.stack([np.zeros(n), y, plan.a[k] * y * y], -1)
    return plan.hook[k] + pts_T @ R_world_tool(plan.psi[k]).T


def _snapshots(plan: Plan, count: int = 5) -> list[int]:
    """Sample indices for rope snapshots: evenly in time, plus the one closest to the litter."""
    idx = set(np.linspace(0, plan.n - 1, count).round().astype(int).tolist())
    litter = np.asarray(plan.scenario.get("litter", plan.hook[0]), dtype=float)
    idx.add(int(np.argmin(np.linalg.norm(plan.hook[:, :2] - litter[:2], axis=1))))
    return sorted(idx)


def _litter(plan: Plan) -> np.ndarray | None:
    value = plan.scenario.get("litter")
    return None if value is None else np.asarray(value, dtype=float)


def plot_trajectories(plan: Plan, path: str | Path) -> Path:
    """3-D and top view of hook, robots, rope snapshots and litter; returns the PNG path."""
    path = Path(path)
    fig = plt.figure(figsize=(14, 6.5), dpi=110)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    litter = _litter(plan)
    h, p1, p2 = plan.hook, plan.robot1.position, plan.robot2.position
    ax3.plot(*h.T, color=HOOK, lw=2, label="hook reference")
    ax3.plot(*p1.T, color=R1, lw=1.5, label="robot 1 (camera)")
    ax3.plot(*p2.T, color=R2, lw=1.5, label="robot 2")
    for k in _snapshots(plan):
        c = rope_curve(plan, k)
        ax3.plot(*c.T, color=ROPE, lw=1)
        z = plan.attach_offset
        for p in (p1[k], p2[k]):
            ax3.plot([p[0], p[0]], [p[1], p[1]], [p[2] - z, p[2]], color=ROPE, lw=1)
        ax3.scatter(*h[k], color=HOOK, s=12)
    if litter is not None:
        ax3.scatter(*litter, color=LITTER, s=80, marker="*", edgecolor="k", label="litter", zorder=5)
    ax3.scatter(*h[0], color="k", s=20, marker="o", label="start")
    ax3.set_xlabel("x north [m]")
    ax3.set_ylabel("y west [m]")
    ax3.set_zlabel("z up [m]")
    pts = np.vstack([h, p1, p2] + ([litter[None]] if litter is not None else []))
    lo, hi = pts.min(0), pts.max(0)
    mid, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) + 0.2
    ax3.set_xlim(mid[0] - half, mid[0] + half)
    ax3.set_ylim(mid[1] - half, mid[1] + half)
    ax3.set_zlim(min(lo[2], 0.0), max(hi[2], 0.0) + 0.2)
    ax3.set_box_aspect((1, 1, max(0.35, (max(hi[2], 0.0) + 0.2 - min(lo[2], 0.0)) / (2 * half))))
    ax3.view_init(elev=22, azim=-130)
    ax3.set_title("3-D view (rope shown at a few instants)")
    ax3.legend(loc="upper left", fontsize=8)

    # top view in the usual map orientation: north up, west left (x up the page, y to the left)
    ax2.plot(h[:, 1], h[:, 0], color=HOOK, lw=2, label="hook reference")
    ax2.plot(p1[:, 1], p1[:, 0], color=R1, lw=1.5, label="robot 1 (camera)")
    ax2.plot(p2[:, 1], p2[:, 0], color=R2, lw=1.5, label="robot 2")
    labels: dict[tuple[float, float], list[str]] = {}
    for k in _snapshots(plan):
        ax2.plot([p2[k, 1], p1[k, 1]], [p2[k, 0], p1[k, 0]], color=ROPE, lw=1)
        spot = (round(float(h[k, 1]), 1), round(float(h[k, 0]), 1))  # snapshots over the same spot share a label
        labels.setdefault(spot, []).append(f"{plan.t[k]:.0f}")
    for (y, x), times in labels.items():
        ax2.annotate(", ".join(times) + " s", (y, x), fontsize=7, color="0.3", xytext=(4, 4), textcoords="offset points")
    # direction arrows on the hook path
    for k in np.linspace(0, plan.n - 2, 6).round().astype(int)[1:]:
        v = plan.hook_velocity[k]
        if np.hypot(v[0], v[1]) > 1e-6:
            ax2.annotate("", xy=(h[k, 1] + 0.3 * v[1] / np.hypot(v[0], v[1]), h[k, 0] + 0.3 * v[0] / np.hypot(v[0], v[1])),
                         xytext=(h[k, 1], h[k, 0]), arrowprops=dict(arrowstyle="->", color=HOOK))
    if litter is not None:
        ax2.scatter(litter[1], litter[0], color=LITTER, s=140, marker="*", edgecolor="k", label="litter", zorder=5)
    ax2.scatter(h[0, 1], h[0, 0], color="k", s=25, label="start", zorder=5)
    ax2.set_xlabel("y west [m]  (west to the left)")
    ax2.set_ylabel("x north [m]")
    ax2.invert_xaxis()
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.grid(alpha=0.3)
    ax2.set_title("top view (north up); grey: robot 2 — robot 1")
    ax2.legend(loc="best", fontsize=8)
    fig.suptitle(_title(plan), fontsize=11)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_timeseries(plan: Plan, path: str | Path) -> Path:
    """Time series of d (with limits), a, ψ, tension, roll and w_gr; returns the PNG path."""
    path = Path(path)
    t = plan.t
    fig, axes = plt.subplots(3, 2, figsize=(13, 8.5), dpi=110, sharex=True)
    ax = axes.ravel()
    rate = plan.scenario.get("robots", {}).get("max_separation_rate") if isinstance(plan.scenario.get("robots"), dict) else None
    label = f"d (planned, |ḋ| ≤ {rate:g} m/s)" if isinstance(rate, (int, float)) else "d (planned)"
    ax[0].plot(t, plan.d, color="k", lw=1.8, label=label)
    ax[0].plot(t, plan.d_max, color="C3", ls="--", lw=1.2, label="d_max")
    if plan.d_min is not None:
        ax[0].axhline(plan.d_min, color="C0", ls="--", lw=1.2, label="d_min")
    top = float(min(np.max(plan.d_max), plan.rope_length))
    ax[0].set_ylim(0.0, top * 1.08)
    ax[0].set_ylabel("separation d [m]")
    ax[0].legend(fontsize=8, loc="best")
    ax[1].plot(t, plan.a, color="C4")
    ax[1].set_ylabel("curvature a [1/m]")
    ax[2].plot(t, np.degrees(np.unwrap(plan.psi)), color="C1")
    ax[2].set_ylabel("yaw ψ [deg] (unwrapped)")
    ax[3].plot(t, plan.tension, color="C5")
    ax[3].set_ylabel("tension per end [N]")
    ax[4].plot(t, plan.roll_deg, color="C6", label="required roll")
    limit = plan.scenario.get("robots", {}).get("max_roll_deg") if isinstance(plan.scenario.get("robots"), dict) else None
    if isinstance(limit, (int, float)):
        ax[4].axhline(limit, color="C3", ls="--", lw=1.2, label="max_roll_deg")
        ax[4].set_ylim(0.0, max(float(limit), float(plan.roll_deg.max())) * 1.1)
    ax[4].set_ylabel("roll [deg]")
    ax[4].legend(fontsize=8, loc="best")
    ax[5].plot(t, plan.w_gr, color="C2")
    ax[5].set_ylabel("grasp weight w_gr [N/m]")
    ax[5].set_ylim(bottom=0.0)
    # mark the time of closest approach to the litter in every panel
    litter = _litter(plan)
    if litter is not None:
        k = int(np.argmin(np.linalg.norm(plan.hook[:, :2] - litter[:2], axis=1)))
        for a in ax:
            a.axvline(t[k], color=LITTER, lw=1, alpha=0.8)
        ax[0].annotate("closest to litter", (t[k], ax[0].get_ylim()[1] * 0.95), fontsize=7, color=LITTER,
                       xytext=(3, 0), textcoords="offset points", va="top")
    for a in ax:
        a.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    fig.suptitle(_title(plan), fontsize=11)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _title(plan: Plan) -> str:
    desc = plan.scenario.get("description") if isinstance(plan.scenario, dict) else None
    head = f"{desc} — " if desc else ""
    return (f"{head}{plan.duration:.1f} s at {plan.rate_hz:g} Hz, d {plan.d.min():.2f}–{plan.d.max():.2f} m, "
            f"max tension {plan.tension.max():.2f} N, max roll {plan.roll_deg.max():.1f}°")


def write_plots(plan: Plan, directory: str | Path) -> list[Path]:
    """Both figures into `directory` (created if needed)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    return [plot_trajectories(plan, directory / "trajectories.png"), plot_timeseries(plan, directory / "timeseries.png")]
