"""What `mission simulate --out DIR` writes: summary.json, an MCAP log and the paper-like figures.

summary.json (SI units; angles in degrees for people, marked ``_deg``):
    hook_tracking   {rms, max}: |hook - p_hook| over the plan [m]
    shape_error     {a_rms, b_rms, d_rms, psi_rms_deg}: true rope (parabola fitted to the catenary
                    in frame P; attachment separation and yaw) against the plan
    estimate_error  {a_rms, b_rms, psi_rms_deg, a_mean, a_rel_rms, frames_with_estimate, estimates}: what
                    the servo acted on against the true rope (a_rel_rms = a_rms / a_mean, a_mean the true
                    rope's mean a; endpoints-only and low-quality estimates, on which the servo freezes,
                    are not counted: `estimates` {frames, good, endpoints_only, low_quality, not_ok}
                    counts them, real time only)
    correction      {max, rms}: |Δp_1| of the shape servo [m] (Δp_2 = -Δp_1)
    min_separation  [m] between the robots' centres;  max_roll_deg;  tension {max, mean} [N]
    captured, captured_at [s], litter_min_distance [m]; aborts [{t, robot, reason}]; events; outcome
Figures (PNG, matplotlib Agg): trajectories_3d.png, trajectories_top.png (robots, hook and their
references, with the rope and the estimated parabola at three instants), shape.png (a, d, ψ: reference,
true, estimated; and the estimate's error against the true rope), hook.png (hook reference vs actual per axis, and the tracking error).
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from mission.sim.recording import Recording
from mission.stats import finite_max as _max
from mission.stats import json_safe as _clean
from mission.stats import rms as _rms
from planner.frames import parabola_to_world, wrap_angle


def summarize(rec: Recording) -> dict[str, Any]:
    """The figures of merit of one flight (see the module docstring)."""
    t = rec["t"]
    active = (t >= 0.0) & (t <= rec.meta.get("plan_duration", t[-1]))
    if rec.meta.get("stopped_at") is not None:
        active &= t <= rec.meta["stopped_at"]
    hook_err = np.linalg.norm(rec["hook"] - rec["hook_ref"], axis=1)[active]
    dpsi_true = wrap_angle(rec["psi_true"] - rec["psi_ref"])[active]
    dpsi_est = wrap_angle(rec["psi_est"] - rec["psi_true"])[active]
    corr = np.linalg.norm(rec["dp1"], axis=1)
    tension = np.maximum(rec["tension1"], rec["tension2"])
    aborts = [e for e in rec.events if e["what"] in ("abort", "hold", "killed", "pilot")]
    captured = bool(rec["captured"][-1] > 0.5)
    out = {
        "scenario": rec.meta.get("scenario"),
        "mode": rec.meta.get("mode", "fast"),
        "seed": rec.meta.get("seed"),
        "duration": float(t[-1]),
        "hook_tracking": {"rms": _rms(hook_err), "max": _max(hook_err)},
        "shape_error": {
            "a_rms": _rms((rec["a_true"] - rec["a_ref"])[active]),
            "b_rms": _rms((rec["b_true"] - rec["b_ref"])[active]),
            "d_rms": _rms((rec["d_true"] - rec["d_ref"])[active]),
            "psi_rms_deg": math.degrees(_rms(dpsi_true)),
        },
        "estimate_error": _estimate_error(rec, active, dpsi_est),
        "correction": {"max": _max(corr), "rms": _rms(corr)},
        "min_separation": float(np.min(rec["separation"])),
        "max_roll_deg": math.degrees(_max(np.abs(np.concatenate([rec["roll1"], rec["roll2"]])))),
        "tension": {"max": _max(tension), "mean": float(np.mean(tension))},
        "captured": captured,
        "captured_at": rec.meta.get("captured_at"),
        "litter_min_distance": rec.meta.get("litter_min_distance"),
        "aborts": [{"t": e["t"], "robot": e["robot"], "reason": e["reason"]} for e in aborts],
        "events": rec.events,
        "outcome": rec.meta.get("outcome", "captured" if captured else "missed"),
    }
    return _clean(out)


def _estimate_error(rec: Recording, active: np.ndarray, dpsi_est: np.ndarray) -> dict[str, Any]:
    """The estimate (what the servo saw) against the true rope over the active part of the flight."""
    a_rms = _rms((rec["a_est"] - rec["a_true"])[active])
    a_true = rec["a_true"][active]
    a_true = a_true[np.isfinite(a_true) & np.isfinite(rec["a_est"][active])]
    a_mean = float(np.mean(a_true)) if a_true.size else float("nan")
    return {
        "a_rms": a_rms,
        "b_rms": _rms((rec["b_est"] - rec["b_true"])[active]),
        "psi_rms_deg": math.degrees(_rms(dpsi_est)),
        "a_mean": a_mean,
        "a_rel_rms": a_rms / a_mean if a_mean > 0 else float("nan"),
        "frames_with_estimate": int(np.sum(np.isfinite(rec["a_est"]))),
        # real time: the estimator's frames, and how many of them the servo froze on (flagged)
        "estimates": rec.meta.get("estimates"),
    }


def write_summary(summary: dict[str, Any], out_dir: Path) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "summary.json"
    path.write_text(json.dumps(summary, indent=2) + "\n")
    return path


# -- MCAP ---------------------------------------------------------------------------------------
def write_mcap(rec: Recording, path: Path, robot_logs: dict | None = None, epoch: float | None = None) -> Path:
    """The recording as an MCAP flight log (mission.flightlog: JSON channels Foxglove opens).

    Channels: sim/robot1, sim/robot2 (true, planned, commanded position, correction, roll, tension,
    GPS error), sim/rope (true and estimated shape, hook and its reference), sim/litter, sim/events,
    and, when given, each runner core's own records as ``robot1/<topic>`` (telemetry, setpoint,
    correction, state, events — what the field's flight log holds), and Foxglove's well-known
    schemas for its 3D and Map panels (`mission.sim.foxglove_truth`: /tf, /robotN/fix, the true and
    estimated rope, the plan, the litter). Times: `epoch` + plan time [s]; `epoch` defaults to t0 of
    a real-time run (wall time: the same axis as the robots' flight logs), else to now.
    """
    import time as _time

    from mission.flightlog import FlightLog

    path = Path(path)
    if path.exists():
        path.unlink()                       # our own output of an earlier run into the same folder
    t0 = rec.meta.get("t0") or 0.0
    if epoch is None and rec.meta.get("mode") == "realtime" and rec.meta.get("t0"):
        epoch = float(rec.meta["t0"])       # t0 is wall time: the robots' flight logs share this time axis
    epoch = _time.time() if epoch is None else epoch
    from mission.sim.foxglove_truth import TruthScene

    fox = TruthScene(rec)
    with FlightLog(path, flush_interval=1e9, fsync_interval=None,
                   metadata={k: v for k, v in rec.meta.items() if k != "robot_logs"}) as flog:
        for k in range(len(rec)):
            t = float(rec["t"][k])
            at = epoch + t
            for i in (1, 2):
                flog.log(f"sim/robot{i}", at, {
                    "t": t, "position": rec[f"p{i}"][k], "plan": rec[f"p{i}_plan"][k],
                    "command": rec[f"p{i}_cmd"][k], "correction": rec[f"dp{i}"][k],
                    "roll": float(rec[f"roll{i}"][k]), "tension": float(rec[f"tension{i}"][k]),
                    "gps_error": rec[f"gps_err{i}"][k]})
            flog.log("sim/rope", at, {
                "t": t, "a": float(rec["a_true"][k]), "b": float(rec["b_true"][k]), "psi": float(rec["psi_true"][k]),
                "d": float(rec["d_true"][k]), "a_est": float(rec["a_est"][k]), "b_est": float(rec["b_est"][k]),
                "psi_est": float(rec["psi_est"][k]), "a_ref": float(rec["a_ref"][k]), "b_ref": float(rec["b_ref"][k]),
                "psi_ref": float(rec["psi_ref"][k]), "d_ref": float(rec["d_ref"][k]),
                "hook": rec["hook"][k], "hook_ref": rec["hook_ref"][k]})
            flog.log("sim/litter", at, {"t": t, "position": rec["litter"][k], "captured": bool(rec["captured"][k])})
            for topic, message in fox.sample(k, at):
                flog.log_message(topic, at, message)
        for e in rec.events:
            flog.log("sim/events", epoch + float(e["t"]), dict(e))
        for robot, entries in (robot_logs or {}).items():
            for now, records in entries:
                for topic, record in records:
                    flog.log(f"{robot}/{topic}", epoch + (now - t0), record)
    return path


# -- figures ------------------------------------------------------------------------------------
def _instants(rec: Recording) -> list[int]:
    """Three sample indices worth drawing: early, at the closest approach / capture, late."""
    t = rec["t"]
    n = len(t)
    cap = rec.meta.get("captured_at")
    if cap is not None:
        mid = int(np.searchsorted(t, cap))
    else:
        d = np.linalg.norm(rec["hook"][:, :2] - rec["litter"][:, :2], axis=1)
        mid = int(np.argmin(d))
    first = int(np.searchsorted(t, 0.0))
    idx = sorted({min(max(first + (mid - first) // 4, 0), n - 1), min(mid, n - 1), n - 1 - (n - 1 - mid) // 4})
    return idx


def _parabola_points(rec: Recording, k: int, n: int = 40) -> np.ndarray | None:
    """The estimated parabola at sample k in W (None when there was no estimate)."""
    a, b, psi = rec["a_est"][k], rec["b_est"][k], rec["psi_est"][k]
    if not (np.isfinite(a) and np.isfinite(b) and np.isfinite(psi)):
        return None
    d = rec["d_true"][k]
    y = np.linspace(0.0, -d, n)
    pts = np.stack([np.zeros(n), y, a * y * y + b * y], -1)
    return parabola_to_world(pts, rec["est_a1"][k], float(psi))


def write_figures(rec: Recording, out_dir: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    t = rec["t"]
    paths = []
    colors = {"p1": "tab:blue", "p2": "tab:orange", "hook": "tab:red"}
    inst = _instants(rec)
    title = f"{rec.meta.get('scenario', '')}  ({'captured at %.1f s' % rec.meta['captured_at'] if rec.meta.get('captured_at') is not None else 'not captured'})"

    # 3-D and top views
    for kind in ("3d", "top"):
        fig = plt.figure(figsize=(8.5, 7))
        ax = fig.add_subplot(111, projection="3d") if kind == "3d" else fig.add_subplot(111)

        def plot(xyz, *args, **kw):
            if kind == "3d":
                ax.plot(xyz[:, 0], xyz[:, 1], xyz[:, 2], *args, **kw)
            else:
                ax.plot(xyz[:, 0], xyz[:, 1], *args, **kw)

        for key, label in (("p1", "robot 1"), ("p2", "robot 2"), ("hook", "hook")):
            ref = rec[f"{key}_plan"] if key != "hook" else rec["hook_ref"]
            plot(ref, "--", color=colors[key], lw=1.2, alpha=0.7, label=f"{label} reference")
            plot(rec[key], "-", color=colors[key], lw=1.8, label=f"{label}")
        for j, k in enumerate(inst):
            plot(rec["rope"][k], "-", color="0.25", lw=2.5, alpha=0.8, label="rope (true)" if j == 0 else None)
            est = _parabola_points(rec, k)
            if est is not None:
                plot(est, ":", color="tab:green", lw=2.2, label="estimated parabola" if j == 0 else None)
            for key in ("p1", "p2"):
                p = rec[key][k]
                if kind == "3d":
                    ax.scatter(*p, color=colors[key], s=30)
                else:
                    ax.scatter(p[0], p[1], color=colors[key], s=30)
            p = rec["hook"][k]
            if kind == "3d":
                ax.text(p[0], p[1], p[2] - 0.25, f"t={t[k]:.1f}s", fontsize=8)
            else:
                ax.annotate(f"t={t[k]:.1f}s", (p[0], p[1]), textcoords="offset points", xytext=(6, -12), fontsize=8)
        lit0, lit1 = rec["litter"][0], rec["litter"][-1]
        if kind == "3d":
            ax.scatter(*lit0, marker="*", s=160, color="gold", edgecolor="k", label="litter (start)")
            ax.plot(rec["litter"][:, 0], rec["litter"][:, 1], rec["litter"][:, 2], color="goldenrod", lw=1)
            ax.set_zlabel("z up [m]")
            ax.view_init(elev=22, azim=-125)
        else:
            ax.scatter(lit0[0], lit0[1], marker="*", s=220, color="gold", edgecolor="k", zorder=5, label="litter (start)")
            ax.plot(rec["litter"][:, 0], rec["litter"][:, 1], color="goldenrod", lw=1.2, label="litter path")
            ax.scatter(lit1[0], lit1[1], marker="o", s=30, color="goldenrod", zorder=5)
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(alpha=0.3)
            # x north up the page would be a rotation; keep W axes, y (west) as drawn, say so.
        ax.set_xlabel("x north [m]")
        ax.set_ylabel("y west [m]")
        ax.set_title(("3-D view  " if kind == "3d" else "top view  ") + title, fontsize=10)
        ax.legend(fontsize=7, loc="best")
        fig.tight_layout()
        p = out_dir / f"trajectories_{kind}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    # shape parameters, and the estimate's error
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    rows = (("a", "a [1/m]", 1.0), ("d", "d [m]", 1.0), ("psi", "ψ [deg]", 180 / math.pi))
    for ax, (key, label, scale) in zip(axes[:3], rows):
        ref = rec[f"{key}_ref"] * scale
        tru = rec[f"{key}_true"] * scale
        ax.plot(t, ref, "k--", lw=1.4, label="reference (plan)")
        ax.plot(t, tru, color="tab:blue", lw=1.4, label="true rope")
        if key != "d":
            est = rec[f"{key}_est"] * scale
            ax.plot(t, est, ".", color="tab:green", ms=2.5, label="estimated (servo input)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        _mark_events(ax, rec)
    ax = axes[3]
    ax.plot(t, rec["a_est"] - rec["a_true"], ".", color="tab:green", ms=2.5, label="a: estimated - true [1/m]")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_ylabel("a error [1/m]")
    ax.grid(alpha=0.3)
    twin = ax.twinx()
    twin.plot(t, np.degrees(wrap_angle(rec["psi_est"] - rec["psi_true"])), ".", color="tab:purple", ms=2.0,
              label="ψ: estimated - true [deg]")
    twin.set_ylabel("ψ error [deg]", color="tab:purple")
    _mark_events(ax, rec)
    handles = ax.get_legend_handles_labels()[0] + twin.get_legend_handles_labels()[0]
    ax.legend(handles, [h.get_label() for h in handles], fontsize=8, loc="best")
    axes[0].legend(fontsize=8, loc="best")
    axes[-1].set_xlabel("t [s] from the plan's start")
    axes[0].set_title("rope shape: reference vs true vs estimated  " + title, fontsize=10)
    fig.tight_layout()
    p = out_dir / "shape.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    # hook reference vs actual
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    for i, (ax, name) in enumerate(zip(axes[:3], ("x north", "y west", "z up"))):
        ax.plot(t, rec["hook_ref"][:, i], "k--", lw=1.4, label="p_hook reference")
        ax.plot(t, rec["hook"][:, i], color="tab:red", lw=1.4, label="hook (true)")
        ax.set_ylabel(f"{name} [m]")
        ax.grid(alpha=0.3)
        _mark_events(ax, rec)
    axes[2].axhline(0.0, color="tab:cyan", lw=1, label="water")
    err = np.linalg.norm(rec["hook"] - rec["hook_ref"], axis=1)
    axes[3].plot(t, err, color="tab:purple", lw=1.4)
    axes[3].set_ylabel("|error| [m]")
    axes[3].grid(alpha=0.3)
    _mark_events(axes[3], rec)
    axes[0].legend(fontsize=8, loc="best")
    axes[2].legend(fontsize=8, loc="best")
    axes[-1].set_xlabel("t [s] from the plan's start")
    axes[0].set_title("hook: reference vs actual  " + title, fontsize=10)
    fig.tight_layout()
    p = out_dir / "hook.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def _mark_events(ax, rec: Recording) -> None:
    cap = rec.meta.get("captured_at")
    if cap is not None:
        ax.axvline(cap, color="gold", lw=1.5, alpha=0.9)
    for e in rec.events:
        if e["what"] in ("abort", "hold", "killed", "pilot"):
            ax.axvline(e["t"], color="tab:red", lw=1, ls=":")


def write_all(rec: Recording, out_dir: Path, figures: bool = True, robot_logs: dict | None = None) -> dict[str, Any]:
    """summary.json + sim.mcap (+ figures) in `out_dir`; returns the summary."""
    out_dir = Path(out_dir)
    summary = summarize(rec)
    write_summary(summary, out_dir)
    write_mcap(rec, out_dir / "sim.mcap", robot_logs)
    if figures:
        write_figures(rec, out_dir)
    return summary


class Progress:
    """A one-line progress bar on stderr: ``simulate [#####.....] 52%  15.6/30.0 s  x34``."""

    def __init__(self, total: float, label: str = "simulate", stream: TextIO | None = None, width: int = 30,
                 enabled: bool = True):
        self.total, self.label, self.width = max(float(total), 1e-9), label, width
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self._start = time.monotonic()
        self._last = -1.0

    def update(self, done: float, note: str = "") -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.1 and done < self.total:
            return
        self._last = now
        frac = min(max(done / self.total, 0.0), 1.0)
        n = int(round(frac * self.width))
        wall = max(now - self._start, 1e-9)
        speed = done / wall
        self.stream.write(f"\r{self.label} [{'#' * n}{'.' * (self.width - n)}] {frac * 100:3.0f}%  "
                          f"{done:5.1f}/{self.total:.1f} s  x{speed:.0f} {note}\033[K")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
