"""`mission log FLIGHT.mcap [MORE.mcap ...] [--plots DIR] [--json]`: what each robot did in a run.

For every flight log the onboard runner wrote (logs/robotN-<UTC>.mcap) it prints the robot, the
start and duration, the state timeline, aborts (origin, reason), refused commands and failed
actions, and while executing: the tracking error |telemetry - setpoint| (RMS, max), the largest
servo correction, the estimate rate and quality and the servo's shape error, and the runner's own
end record (stop cause, loop jitter). The figures live in `mission.logreport` (pure); this module
reads the files, prints and plots.

A log cut short by a crash or SIGKILL has no summary section: it is read up to its last complete
record and the output says so. `--json` prints one JSON object per log per line instead (the
`mission.logreport.summarize` dict). `--plots DIR` writes PNGs per log: <stem>-tracking.png
(x, y, z of telemetry vs setpoint, |error|; state changes marked), <stem>-shape.png (estimate
a, b, ψ with the servo reference, and the servo error) and <stem>-correction.png when logged.

Exit codes: 0 every log summarised; 2 a path is missing, a directory or not an MCAP flight log (the
message names it and the cause; the other logs are still summarised), or the --plots folder is a
file, cannot be created or is not writable (checked before any log is read).
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any, Optional

from mission.exitcodes import EXIT_BAD_INPUT, EXIT_OK
from planner.validate import InputError

log = logging.getLogger(__name__)

CUT_SHORT = "(log cut short: no summary section, read to the last complete record)"
_MAGIC = b"\x89MCAP0\r\n"       # the MCAP magic, at the start of every MCAP file and the end of a finished one


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="+", metavar="FLIGHT.mcap", help="flight logs written by `mission run`")
    parser.add_argument("--plots", metavar="DIR", help="write PNG figures of every log here")
    parser.add_argument("--json", action="store_true", help="one JSON object per log per line instead of text")


def run(args: argparse.Namespace) -> int:
    from mission import logreport

    from mission.outputs import writable_dir

    if args.plots:
        writable_dir(args.plots, "--plots")       # before reading any log: exit 2 naming the path
    rc = EXIT_OK
    for i, name in enumerate(args.logs):
        path = Path(name)
        try:
            records, complete = read_log(path)
        except InputError as exc:
            print(f"mission log: {exc}", file=sys.stderr)
            rc = EXIT_BAD_INPUT
            continue
        summary = logreport.summarize(records, name=path.name, complete=complete)
        if args.json:
            print(json.dumps(summary), flush=True)
        else:
            print(("\n" if i else "") + format_summary(summary), flush=True)
        if args.plots:
            for png in write_plots(logreport.series(records), Path(args.plots), path.stem, _title(summary)):
                log.info("wrote %s", png)
    return rc


# -- reading ------------------------------------------------------------------------------------
def read_log(path: Path) -> tuple[list, bool]:
    """(records, complete) of a flight log; complete is False when the file has no summary section
    (the writer never finished it). A path that is missing, a directory or not MCAP is an InputError."""
    from mcap.exceptions import McapError

    from mission.flightlog import read_records

    if path.is_dir():
        raise InputError("is a directory, not a flight log (give the .mcap files in it)", source=path)
    try:
        with open(path, "rb") as f:
            head = f.read(len(_MAGIC))
    except FileNotFoundError:
        raise InputError("file not found", source=path) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", source=path) from None
    if head != _MAGIC:
        raise InputError("not an MCAP file (it does not start with the MCAP magic bytes)", source=path)
    try:
        records = list(read_records(path))
    except McapError as exc:
        raise InputError(f"not a readable MCAP file: {exc}", source=path) from None
    except ValueError as exc:      # json / utf-8: an MCAP file, but not one of our JSON flight logs
        raise InputError(f"not a flight log of `mission run` (a message is not JSON: {exc})", source=path) from None
    if not records and _foreign_only(path):
        raise InputError("not a flight log of `mission run` (no JSON records, only other encodings)", source=path)
    return records, _has_summary(path)


def _foreign_only(path: Path) -> bool:
    """True when the file's channels are all non-JSON (our logs' Foxglove channels sit next to JSON ones)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel
    from mcap.stream_reader import StreamReader

    encodings = set()
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel):
                    encodings.add(record.message_encoding)
        except McapError:
            pass
    return bool(encodings) and "json" not in encodings


def _has_summary(path: Path) -> bool:
    """True when the file ends with a footer pointing at a summary section (the writer's `close`)."""
    import struct

    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        f.seek(0, 2)
        if f.tell() < 2 * len(_MAGIC):
            return False
        f.seek(-len(_MAGIC), 2)
        if f.read() != _MAGIC:
            return False                # cut in the data section: the linear reader read what is there
        f.seek(0)
        try:
            return make_reader(f).get_summary() is not None
        except (McapError, struct.error, ValueError):
            return False


# -- text ---------------------------------------------------------------------------------------
def _num(v: Optional[float], fmt: str, unit: str = "") -> str:
    return "n/a" if v is None else f"{v:{fmt}}{unit}"


def _title(s: dict) -> str:
    who = f"robot {s['robot']}" if s.get("robot") is not None else (s.get("prefix") or "")
    return f"{s.get('file') or ''}  {who}".strip()


def format_summary(s: dict[str, Any]) -> str:
    """The readable summary of one log (a `mission.logreport.summarize` dict): label column aligned,
    units on every number, times since the log's first record as ``+12.34 s``."""
    lines = [_title(s)]
    if not s["complete"]:
        lines.append(CUT_SHORT)
    if not s["records"]:
        lines.append("  (no records)")
        return "\n".join(lines)
    row = lambda label, text: lines.append(f"  {label:<15} {text}")
    row("start", f"{s['start_utc']}  (unix {s['start']:.3f} s)")
    row("duration", f"{s['duration']:.2f} s  ({s['records']} records)")
    row("last state", s["final_state"] or "n/a")
    if s["states"]:
        lines.append("  states:")
    else:
        row("states", "none logged")
    width = max((len(ch["state"] or "") for ch in s["states"]), default=0)
    for ch in s["states"]:
        reason = f"  ({ch['reason']})" if ch["reason"] else ""
        lines.append(f"  {_plus(ch['t'])}  {ch['state']:<{width}}{reason}".rstrip())
    for key, label, text in (
            ("aborts", "aborts", lambda e: f"from {e['origin']} in {e['state']}: {e['reason']}"),
            ("refused", "refused", lambda e: f"{e['command']}: {'; '.join(e['reasons']) or e['reason']}"),
            ("action_failures", "failed actions", lambda e: f"action {e['action']}: {e['reason']}"),
            ("plans", "plans", lambda e: f"{e['kind'].replace('plan_', '')}: {e['reason']}")):
        if not s[key]:
            row(label, "none")
            continue
        lines.append(f"  {label}:")
        lines += [f"  {_plus(e['t'])}  {text(e)}" for e in s[key]]
    from mission.link.refusals import describe

    row("link", "refused: " + describe(s["link_refused"]) if s.get("link_refused") else "nothing refused")
    ex = s["executing"]
    if ex is None:
        row("executing", "never")
    else:
        row("executing", f"{ex['duration']:.2f} s, from {_plus(ex['start']).strip()} to {_plus(ex['end']).strip()}")
        tr = s["tracking"]
        row("tracking", "n/a (no setpoint paired with telemetry)" if tr is None else
            f"|telemetry - setpoint| rms {tr['rms']:.3f} m, max {tr['max']:.3f} m  ({tr['count']} setpoints)")
        co = s["correction"]
        row("correction", "none logged" if co is None else f"|applied| max {co['max']:.3f} m")
        es = s["estimate"]
        row("estimates", "none logged" if es is None else
            f"{es['count']} at {_num(es['rate_hz'], '.1f', ' Hz')}, ok {es['ok_share'] * 100:.0f} %, "
            f"endpoints only {es['endpoints_only_share'] * 100:.0f} %, median {_num(es['median_ms'], '.1f', ' ms')}")
        row("servo error", "none logged" if s["servo"] is None else _servo_text(s["servo"]))
    lit = s.get("litter")
    if lit is not None:
        tracks = ", ".join(f"{tr['id']} at ({tr['xy'][0]:.2f}, {tr['xy'][1]:.2f}) m" for tr in lit["tracks"]) or "none"
        row("litter", f"{lit['detections']} detections in {lit['frames_with_litter']} frames "
            f"(median {_num(lit['median_ms'], '.2f', ' ms')}); tracks at the end: {tracks}")
    row("run", "no end record (the runner did not finish)" if s["run"] is None else _run_text(s["run"]))
    return "\n".join(lines)


def _servo_text(sv: dict) -> str:
    e = sv["error_rms"]
    psi = None if e["psi"] is None else math.degrees(e["psi"])
    return (f"rms a {_num(e['a'], '.4f', ' 1/m')}, b {_num(e['b'], '.4f')}, psi {_num(psi, '.2f', ' deg')}  "
            f"({sv['count']} steps, frozen {sv['frozen_share'] * 100:.0f} %, "
            f"saturated {sv['saturated_share'] * 100:.0f} %)")


def _run_text(rn: dict) -> str:
    """The runner's end record: why it stopped, its loop's lateness after each deadline."""
    j = rn.get("jitter") or {}
    return (f"stop: {rn.get('stop') or 'n/a'}; end state {rn.get('state') or 'n/a'}; loop lateness "
            f"p50 {_num(j.get('p50_ms'), '.2f', ' ms')}, p99 {_num(j.get('p99_ms'), '.2f', ' ms')}, "
            f"max {_num(j.get('max_ms'), '.2f', ' ms')}; skipped ticks {rn.get('skipped') or 0}")


def _plus(t: float) -> str:
    return f"{t:+9.2f} s"


# -- figures ------------------------------------------------------------------------------------
def write_plots(series: dict[str, Any], out_dir: Path, stem: str, title: str) -> list[Path]:
    """PNG figures of one log (a `mission.logreport.series` dict) in `out_dir`, named after `stem`;
    only the figures whose data the log has. Style of mission/sim/report.py."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        p = out_dir / f"{stem}-{name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    def mark(axes, label: bool = False) -> None:
        for ax in axes:
            for lo, hi in series["executing"]:
                ax.axvspan(lo, hi, color="tab:green", alpha=0.07)
            for t, state in series["states"]:
                ax.axvline(t, color="tab:red" if state in ("aborted", "passive") else "0.4", lw=0.9, ls=":")
        if label:   # state names along the top of the first panel
            ax = axes[0]
            for t, names in _label_groups(series["states"]):
                ax.text(t, 0.98, " " + " > ".join(names), transform=ax.get_xaxis_transform(), rotation=90,
                        va="top", ha="left", fontsize=7, color="0.3")

    t_tel, p_tel = series["telemetry"]
    t_sp, p_sp = series["setpoint"]
    t_err, err = series["tracking"]
    if t_tel.size or t_sp.size:
        fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
        for i, (ax, name) in enumerate(zip(axes[:3], ("x north", "y west", "z up"))):
            ax.plot(t_sp, p_sp[:, i], "k--", lw=1.4, label="setpoint")
            ax.plot(t_tel, p_tel[:, i], color="tab:blue", lw=1.4, label="telemetry")
            ax.set_ylabel(f"{name} [m]")
            ax.grid(alpha=0.3)
        axes[3].plot(t_err, err, color="tab:purple", lw=1.4)
        axes[3].set_ylabel("|tracking error| [m]")
        axes[3].grid(alpha=0.3)
        mark(axes, label=True)
        axes[0].legend(fontsize=8, loc="lower right")
        axes[-1].set_xlabel("t [s] from the log's start")
        axes[0].set_title("position (world W): setpoint vs telemetry  " + title, fontsize=10)
        save(fig, "tracking")

    t_est, a, b, psi, ok = series["estimate"]
    t_sv, e, s_ref = series["servo"]
    if t_est.size or t_sv.size:
        fig, axes = plt.subplots(3, 2, figsize=(12, 8), sharex=True)
        rows = (("a [1/m]", a, 1.0), ("b [-]", b, 1.0), ("ψ [deg]", psi, 180 / math.pi))
        for i, (label, est, scale) in enumerate(rows):
            ax = axes[i, 0]
            ax.plot(t_est[ok], est[ok] * scale, ".", color="tab:green", ms=2.5, label="estimate (ok)")
            if (~ok).any():
                ax.plot(t_est[~ok], est[~ok] * scale, "x", color="tab:red", ms=3, label="estimate (not ok)")
            if t_sv.size:
                ax.plot(t_sv, s_ref[:, i] * scale, "k--", lw=1.2, label="servo reference")
                axes[i, 1].plot(t_sv, e[:, i] * scale, ".-", color="tab:purple", lw=1.0, ms=3)
            ax.set_ylabel(label)
            axes[i, 1].set_ylabel("error " + label)
            for ax in axes[i]:
                ax.grid(alpha=0.3)
        mark(axes[:, 0], label=True)
        mark(axes[:, 1])
        axes[0, 0].legend(fontsize=8, loc="best")
        for ax in axes[-1]:
            ax.set_xlabel("t [s] from the log's start")
        axes[0, 0].set_title("rope shape (frame P): estimate  " + title, fontsize=10)
        axes[0, 1].set_title("servo error e = s - s_ref", fontsize=10)
        save(fig, "shape")

    t_c, applied, raw = series["correction"]
    if t_c.size:
        fig, ax = plt.subplots(1, 1, figsize=(9, 3.8))
        ax.plot(t_c, applied, color="tab:blue", lw=1.4, label="|applied| (after limits)")
        if np.isfinite(raw).any():
            ax.plot(t_c, raw, ".", color="0.5", ms=2, label="|received|")
        ax.set_ylabel("|correction| [m]")
        ax.set_xlabel("t [s] from the log's start")
        ax.grid(alpha=0.3)
        mark([ax], label=True)
        ax.legend(fontsize=8, loc="best")
        ax.set_title("servo correction Δp  " + title, fontsize=10)
        save(fig, "correction")
    return paths


def _label_groups(states: list[tuple[float, str]], close: float = 0.02) -> list[tuple[float, list[str]]]:
    """State changes closer than `close` of the time span to the previous one share one label (at
    the take-over, waiting_plan > waiting_takeoff > transit come within a few ticks)."""
    if not states:
        return []
    span = max(states[-1][0] - states[0][0], 1e-9)
    groups: list[tuple[float, list[str]]] = []
    for t, state in states:
        if groups and t - groups[-1][0] <= close * span:
            groups[-1][1].append(state)
        else:
            groups.append((t, [state]))
    return groups
