"""What re-planning in flight did, from the robots' flight logs: the plan flown and the litter figure.

    flown = flown_plan(plan, logs)           # the offline plan with every amendment robot 1 switched to
    switches = amendment_switches(logs)      # [(plan time, Amendment)] in order
    tracks = litter_estimates(logs, t0)      # robot 1's litter tracks: {id: (t, xy (n,2))}
    write_litter_figure(path, plan, flown, switches, tracks, truth_t, truth_xy)

The figure (replan.png, top view, world x north up the page's right, y west): the litter's true
drift, robot 1's tracked estimate of it, the offline hook path and the amended one, each switch
and the catch point the amendment aimed at; below, the hook's miss distance to the true litter over
time for the offline and the flown plan.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import numpy as np

from planner.replan import Amendment, apply


def amendment_switches(logs: dict[int, list]) -> list[tuple[float, Amendment]]:
    """(plan time, Amendment) of each switch robot 1 logged (event ``amendment_switched``), in order."""
    out = []
    for topic, _t, rec in logs.get(1, []):
        if topic == "events" and rec.get("kind") == "amendment_switched" and rec.get("amendment"):
            try:
                out.append((float(rec.get("plan_time", rec["amendment"]["switch_time"])),
                            Amendment.from_dict(rec["amendment"])))
            except (ValueError, KeyError, TypeError):
                continue
    return out


def flown_plan(plan: Any, logs: dict[int, list]) -> Any:
    """The plan robot 1 flew: `plan` with its logged amendments applied in order."""
    flown = plan
    for _, a in amendment_switches(logs):
        try:
            flown = apply(flown, a)
        except ValueError:
            break
    return flown


def litter_estimates(logs: dict[int, list], t0: Optional[float]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Robot 1's litter tracks from its flight log (topic ``litter_tracks``): {track id: (t from t0 (n,),
    xy (n, 2))}."""
    shift = t0 or 0.0
    out: dict[int, tuple[list, list]] = {}
    for topic, t, rec in logs.get(1, []):
        if topic != "litter_tracks":
            continue
        for tr in rec.get("tracks", []):
            try:
                ts, xs = out.setdefault(int(tr["id"]), ([], []))
                ts.append(float(tr.get("t", t)) - shift)
                xs.append([float(tr["xy"][0]), float(tr["xy"][1])])
            except (KeyError, TypeError, ValueError, IndexError):
                continue
    return {k: (np.asarray(ts), np.asarray(xs).reshape(-1, 2)) for k, (ts, xs) in out.items()}


def write_litter_figure(path: Path, plan: Any, flown: Any, switches: list, tracks: dict,
                        truth_t: np.ndarray, truth_xy: np.ndarray, hook_t: Optional[np.ndarray] = None,
                        hook_xy: Optional[np.ndarray] = None) -> Path:
    """replan.png (module docstring). truth_t (n,) s from t0, truth_xy (n, 2) the true litter; hook_*: the
    true hook (optional)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 9), gridspec_kw={"height_ratios": [3, 1]})
    # x north to the right, y west up: a map seen from above with north to the right
    ax.plot(plan.hook[:, 0], plan.hook[:, 1], color="0.6", ls="--", label="hook, offline plan")
    ax.plot(flown.hook[:, 0], flown.hook[:, 1], color="tab:blue", label="hook, amended plan (flown)")
    if hook_xy is not None and len(hook_xy):
        ax.plot(hook_xy[:, 0], hook_xy[:, 1], color="tab:blue", lw=0.8, alpha=0.5, label="hook, true")
    if len(truth_xy):
        ax.plot(truth_xy[:, 0], truth_xy[:, 1], color="tab:red", lw=2, label="litter, true drift")
        ax.plot(*truth_xy[0], "o", color="tab:red")
    for i, (_, (_, xy)) in enumerate(sorted(tracks.items())):
        if len(xy):
            ax.plot(xy[:, 0], xy[:, 1], ".", ms=2, color="tab:orange", label="litter, robot 1's estimate" if i == 0 else None)
    for prior, sigma in plan.litter_prior_arrays():
        ax.add_patch(plt.Circle(prior, sigma, fill=False, color="tab:red", ls=":", label="litter prior (1σ)"))
    for k, (_, a) in enumerate(switches):
        ks = int(round(a.switch_time * plan.rate_hz))
        ax.plot(*flown.hook[min(ks, flown.n - 1), :2], "s", color="tab:green", ms=6,
                label="switch to an amendment" if k == 0 else None)
        ax.plot(*a.catch_xy, "x", color="tab:purple", ms=9, mew=2, label="predicted catch" if k == 0 else None)
    ax.set_xlabel("x north [m]")
    ax.set_ylabel("y west [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"re-planning in flight: {len(switches)} amendment(s) flown")
    if len(truth_t):
        for p, style, name in ((plan, "--", "offline plan"), (flown, "-", "flown plan")):
            hx = np.interp(truth_t, p.t, p.hook[:, 0])
            hy = np.interp(truth_t, p.t, p.hook[:, 1])
            ax2.plot(truth_t, np.hypot(hx - truth_xy[:, 0], hy - truth_xy[:, 1]), style, label=f"hook of the {name}")
        ax2.set_xlim(0.0, float(plan.duration))
    for tau, _ in switches:
        ax2.axvline(tau, color="tab:green", lw=0.8)
    ax2.set_xlabel("plan time [s]")
    ax2.set_ylabel("to the true litter [m]")
    ax2.set_ylim(bottom=0.0)
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = ["amendment_switches", "flown_plan", "litter_estimates", "write_litter_figure"]
