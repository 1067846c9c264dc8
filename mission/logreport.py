"""What one robot did in one run, from its flight log's records: `summarize` and `series` (pure).

Input: the (topic, t, record) triples of one log as `mission.flightlog.read_records` yields them
(t: wall clock, s since the Unix epoch), in any order; the records are those of the runner
(mission/runner_core.py `_log_records`: telemetry, peer, setpoint, correction, state, events; and
mission/runner.py: estimate, servo, run, events of kind ``action_failed``). No I/O, no printing:
`mission log` (mission/commands/log.py) reads the file and prints or plots what these return.

Frames and units: positions in the world frame W (x north, y west, z up), metres; times in the
summary are seconds since the log's first record unless named ``start``/``end`` (wall clock);
shape (a [1/m], b [-], ψ [rad]) in frame P as the perception and the servo log it.

"While executing" means the records with start <= t < end of an interval in which the state
timeline (topic "state") says ``executing``; the tick that enters executing belongs to it, the
one that leaves it (finished / aborted / passive) does not -- the same split as the setpoint's own
"state" field. A log cut short while executing has the interval run to its last record.

Whatever a log lacks comes out as None (a follower logs no estimate or servo record, a crashed
runner no "run" record, a run that never reached executing has no tracking figures).
"""
from __future__ import annotations

import datetime as _dt
import re
from typing import Any, Iterable, Optional

import numpy as np

# the simulation report's NaN-skipping statistics and JSON cleaning serve here unchanged
from mission.stats import finite_max as _max
from mission.stats import json_safe as _clean
from mission.stats import rms as _rms

EXECUTING = "executing"

#: A telemetry record farther than this from a setpoint in time [s] is not paired with it (a gap
#: in telemetry must not count as tracking error). At 50 Hz both are logged in the same tick.
MAX_PAIR_GAP = 0.1

Record = tuple[str, float, dict]

_LOG_NAME = re.compile(r"^(?P<prefix>.+?)-(?P<stamp>\d{8}T\d{6}Z)(?:-\d+)?\.mcap$")


def parse_log_name(name: str) -> dict[str, Any]:
    """{"prefix", "robot"} of a flight log's file name ``<prefix>-YYYYmmddTHHMMSSZ[-k].mcap``
    (`mission.flightlog.run_log_path`); the runner's prefix is ``robotN`` (robot N). Unknown: None."""
    m = _LOG_NAME.match(name)
    prefix = m.group("prefix") if m else None
    robot = re.fullmatch(r"robot(\d+)", prefix) if prefix else None
    return {"prefix": prefix, "robot": int(robot.group(1)) if robot else None}


# -- building blocks ----------------------------------------------------------------------------
def _sorted(records: Iterable[Record]) -> list[Record]:
    """By time; stable, so records of one tick (same t) keep the order they were written in."""
    return sorted(records, key=lambda r: r[1])


def _topic(records: list[Record], topic: str) -> list[tuple[float, dict]]:
    return [(t, rec) for top, t, rec in records if top == topic]


def _vectors(recs: list[tuple[float, dict]], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(t (N,), v (N,3)) of a 3-vector field; a missing or null field gives a row of NaN."""
    t = np.array([t for t, _ in recs], float)
    rows = [r.get(key) if isinstance(r.get(key), list) and len(r.get(key)) == 3 else [None] * 3 for _, r in recs]
    return t, np.array(rows, dtype=float).reshape(-1, 3)     # None -> NaN with dtype float


def _scalars(recs: list[tuple[float, dict]], key: str) -> np.ndarray:
    """A numeric field of each record; missing, null or non-numeric -> NaN."""
    def num(v):
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else np.nan
    return np.array([num(r.get(key)) for _, r in recs], float)


def state_timeline(records: list[Record]) -> list[dict]:
    """[{"t" (wall clock s), "state", "previous", "reason"}] from the "state" topic, in time order."""
    return [{"t": t, "state": r.get("state"), "previous": r.get("previous"), "reason": r.get("reason", "")}
            for t, r in _topic(records, "state")]


def executing_intervals(timeline: list[dict], end: float) -> list[tuple[float, float]]:
    """[start, stop) wall-clock intervals in which the state was executing; an interval still open
    at the last state change is closed just after `end` (the log's last record) so it is included."""
    out, start = [], None
    for ch in timeline:
        if ch["state"] == EXECUTING and start is None:
            start = ch["t"]
        elif ch["state"] != EXECUTING and start is not None:
            out.append((start, ch["t"]))
            start = None
    if start is not None:
        out.append((start, np.nextafter(end, np.inf)))
    return out


def _inside(t: np.ndarray, intervals: list[tuple[float, float]]) -> np.ndarray:
    mask = np.zeros(t.shape, bool)
    for lo, hi in intervals:
        mask |= (t >= lo) & (t < hi)
    return mask


def _during(records: list[Record], topic: str, intervals: list[tuple[float, float]]) -> list[tuple[float, dict]]:
    """The (t, record) of `topic` inside the intervals."""
    recs = _topic(records, topic)
    mask = _inside(np.array([t for t, _ in recs], float), intervals)
    return [r for r, inside in zip(recs, mask) if inside]


def tracking_errors(records: list[Record], max_gap: float = MAX_PAIR_GAP) -> tuple[np.ndarray, np.ndarray]:
    """(t (N,), |p_telemetry - p_setpoint| (N,) [m]) for every setpoint with a telemetry record
    within `max_gap` s.

    Pairing: each setpoint record is paired with the telemetry record nearest to it in time (on a
    tie the earlier one). The runner logs both in the same tick at the same t, the telemetry being
    what the vehicle reported just before that tick's setpoint was computed; so the error is the
    distance between where the vehicle was and where it was told to be at that instant (the
    setpoint moves by speed/rate within a tick: 1 cm at 0.5 m/s and 50 Hz). Setpoints without a
    telemetry record within `max_gap` are left out.
    """
    t_tel, p_tel = _vectors(_topic(records, "telemetry"), "position")
    t_sp, p_sp = _vectors(_topic(records, "setpoint"), "position")
    if not t_tel.size or not t_sp.size:
        return np.zeros(0), np.zeros(0)
    order = np.argsort(t_tel, kind="stable")
    t_tel, p_tel = t_tel[order], p_tel[order]
    right = np.clip(np.searchsorted(t_tel, t_sp, side="left"), 0, t_tel.size - 1)
    left = np.clip(right - 1, 0, t_tel.size - 1)
    nearest = np.where(np.abs(t_tel[left] - t_sp) <= np.abs(t_tel[right] - t_sp), left, right)
    ok = np.abs(t_tel[nearest] - t_sp) <= max_gap
    err = np.linalg.norm(p_tel[nearest] - p_sp, axis=1)
    keep = ok & np.isfinite(err)
    return t_sp[keep], err[keep]


def _events(records: list[Record], start: float) -> dict[str, list[dict]]:
    """Aborts, refused commands, failed actions and plan verdicts, times since `start` [s]."""
    out: dict[str, list[dict]] = {"aborts": [], "refused": [], "action_failures": [], "plans": []}
    for t, r in _topic(records, "events"):
        kind, rel = r.get("kind"), t - start
        if kind == "abort":
            out["aborts"].append({"t": rel, "origin": r.get("origin"), "reason": r.get("reason", ""),
                                  "state": r.get("state")})
        elif kind == "refused":
            out["refused"].append({"t": rel, "command": r.get("command"), "reasons": r.get("reasons") or [],
                                   "reason": r.get("reason", "")})
        elif kind == "action_failed":
            # the shell's record of the failure; the core's "info" echo of it on the next tick is not counted
            out["action_failures"].append({"t": rel, "action": r.get("action"), "reason": r.get("reason", "")})
        elif kind in ("plan_accepted", "plan_rejected"):
            out["plans"].append({"t": rel, "kind": kind, "reason": r.get("reason", "")})
    return out


def link_refusals(records: list[Record]) -> dict[str, int]:
    """The counts of the "refusals" topic summed: {"unsigned poses": 312, "replayed commands": 4}."""
    total: dict[str, int] = {}
    for _, rec in _topic(records, "refusals"):
        for what, n in (rec.get("counts") or {}).items():
            if isinstance(n, int) and not isinstance(n, bool):
                total[what] = total.get(what, 0) + n
    return total


def _estimate_stats(recs: list[tuple[float, dict]], window: float) -> Optional[dict]:
    """count, mean rate over the executing time `window` [Hz], shares of ok / endpoints-only
    estimates, median processing time [ms] (None when not logged)."""
    if not recs:
        return None
    ms = _scalars(recs, "ms")
    ms = ms[np.isfinite(ms)]
    return {"count": len(recs), "rate_hz": len(recs) / window if window > 0 else np.nan,
            "ok_share": float(np.mean([bool(r.get("ok")) for _, r in recs])),
            "endpoints_only_share": float(np.mean([bool(r.get("endpoints_only")) for _, r in recs])),
            "median_ms": float(np.median(ms)) if ms.size else None}


def _servo_stats(recs: list[tuple[float, dict]]) -> Optional[dict]:
    """RMS of the shape error e = s - s_ref per component (a [1/m], b [-], ψ [rad]); NaN samples
    (no valid estimate) are skipped; frozen and saturated shares."""
    if not recs:
        return None
    _, e = _vectors(recs, "e")
    return {"count": len(recs), "error_rms": {k: _rms(e[:, i]) for i, k in enumerate(("a", "b", "psi"))},
            "frozen_share": float(np.mean([bool(r.get("frozen")) for _, r in recs])),
            "saturated_share": float(np.mean([bool(r.get("saturated")) for _, r in recs]))}


def litter_stats(records: list[Record]) -> Optional[dict]:
    """Robot 1's litter (topics ``litter``: the frames that saw litter, ``litter_tracks``): frames with
    litter, detections, median detection cost [ms], and the last tracks message's confirmed tracks
    {id, xy, v, n, prior} (None when neither was logged)."""
    dets = _topic(records, "litter")
    tracks = _topic(records, "litter_tracks")
    if not dets and not tracks:
        return None
    ms = _scalars(dets, "ms")
    ms = ms[np.isfinite(ms)]
    last = tracks[-1][1] if tracks else {}
    confirmed = [{k: tr.get(k) for k in ("id", "xy", "v", "n", "prior")} for tr in last.get("tracks", [])
                 if tr.get("confirmed", True)]
    return {"frames_with_litter": len(dets), "detections": sum(len(r.get("detections", [])) for _, r in dets),
            "median_ms": float(np.median(ms)) if ms.size else None, "frames": last.get("frames"),
            "tracks": confirmed}


def _utc(t: float) -> str:
    return _dt.datetime.fromtimestamp(t, _dt.timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


# -- the summary --------------------------------------------------------------------------------
def summarize(records: Iterable[Record], name: Optional[str] = None, complete: bool = True,
              max_gap: float = MAX_PAIR_GAP) -> dict[str, Any]:
    """The summary of one flight log (JSON-able; NaN -> None). `name`: the file name (gives the
    robot); `complete`: False for a log cut short (no summary section), said in the summary.

    Keys: file, prefix, robot, complete, records, topics {topic: count}, start, end (wall clock s),
    start_utc, end_utc, duration [s], final_state, states [{t, state, previous, reason}],
    aborts [{t, origin, reason, state}], refused [{t, command, reasons, reason}],
    action_failures [{t, action, reason}], plans [{t, kind, reason}], and while executing:
    executing {start, end, duration}, tracking {rms, max, count} [m], correction {max, count} [m]
    (|applied|), estimate {count, rate_hz, ok_share, endpoints_only_share, median_ms},
    servo {count, error_rms {a, b, psi}, frozen_share, saturated_share}; run {stop, jitter,
    tick_time, skipped, state} as the runner logged it at its end; link_refused {"unsigned poses": 312,
    ...}: what the link refused (mission.link.refusals), summed over the log; litter (robot 1,
    `litter_stats`: frames with litter, detections, median_ms, frames, the last confirmed tracks).
    Times t are since `start`.
    """
    recs = _sorted(records)
    out: dict[str, Any] = {"file": name, **parse_log_name(name or ""), "complete": complete,
                           "records": len(recs), "topics": {}}
    for topic, _, _ in recs:
        out["topics"][topic] = out["topics"].get(topic, 0) + 1
    none = dict.fromkeys(("start", "end", "start_utc", "end_utc", "duration", "final_state", "executing",
                          "tracking", "correction", "estimate", "servo", "run"))
    if not recs:
        return _clean({**out, **none, "states": [], "aborts": [], "refused": [], "action_failures": [],
                       "plans": [], "link_refused": {}, "litter": None})
    start, end = recs[0][1], recs[-1][1]
    timeline = state_timeline(recs)
    out.update(none, start=start, end=end, start_utc=_utc(start), end_utc=_utc(end), duration=end - start,
               final_state=timeline[-1]["state"] if timeline else None,
               states=[{**ch, "t": ch["t"] - start} for ch in timeline], **_events(recs, start))

    intervals = executing_intervals(timeline, end)
    if intervals:
        window = sum(min(hi, end) - lo for lo, hi in intervals)
        out["executing"] = {"start": intervals[0][0] - start, "end": min(intervals[-1][1], end) - start,
                            "duration": window}
        t_err, err = tracking_errors(recs, max_gap)
        err = err[_inside(t_err, intervals)]
        if err.size:
            out["tracking"] = {"rms": _rms(err), "max": _max(err), "count": int(err.size)}
        corr = _during(recs, "correction", intervals)
        if corr:
            _, applied = _vectors(corr, "applied")
            out["correction"] = {"max": _max(np.linalg.norm(applied, axis=1)), "count": len(corr)}
        out["estimate"] = _estimate_stats(_during(recs, "estimate", intervals), window)
        out["servo"] = _servo_stats(_during(recs, "servo", intervals))
    out["link_refused"] = link_refusals(recs)
    out["litter"] = litter_stats(recs)
    runs = _topic(recs, "run")
    if runs:
        r = runs[-1][1]
        out["run"] = {k: r.get(k) for k in ("stop", "jitter", "tick_time", "skipped", "state")}
    return _clean(out)


# -- time series for the figures ----------------------------------------------------------------
def series(records: Iterable[Record], max_gap: float = MAX_PAIR_GAP) -> dict[str, Any]:
    """Arrays for the figures, times in s since the log's first record.

    telemetry (t, p (N,3)), setpoint (t, p), tracking (t, |error| [m]) over all setpoints (every
    commanding state, not only executing), estimate (t, a, b, psi, ok), servo (t, e (N,3),
    s_ref (N,3)), correction (t, |applied|, |raw|) [m], states [(t, state)], executing
    [(start, stop)]. A topic the log lacks gives empty arrays.
    """
    recs = _sorted(records)
    start = recs[0][1] if recs else 0.0
    rel = lambda t: np.asarray(t, float) - start
    t_tel, p_tel = _vectors(_topic(recs, "telemetry"), "position")
    t_sp, p_sp = _vectors(_topic(recs, "setpoint"), "position")
    t_err, err = tracking_errors(recs, max_gap)
    est = _topic(recs, "estimate")
    servo = _topic(recs, "servo")
    _, e = _vectors(servo, "e")
    _, s_ref = _vectors(servo, "s_ref")
    corr = _topic(recs, "correction")
    _, applied = _vectors(corr, "applied")
    _, raw = _vectors(corr, "raw")
    timeline = state_timeline(recs)
    end = recs[-1][1] if recs else 0.0
    return {
        "telemetry": (rel(t_tel), p_tel), "setpoint": (rel(t_sp), p_sp), "tracking": (rel(t_err), err),
        "estimate": (rel([t for t, _ in est]), _scalars(est, "a"), _scalars(est, "b"), _scalars(est, "psi"),
                     np.array([bool(r.get("ok")) for _, r in est], bool)),
        "servo": (rel([t for t, _ in servo]), e, s_ref),
        "correction": (rel([t for t, _ in corr]), np.linalg.norm(applied, axis=1), np.linalg.norm(raw, axis=1)),
        "states": [(ch["t"] - start, ch["state"]) for ch in timeline],
        "executing": [(lo - start, min(hi, end) - start) for lo, hi in executing_intervals(timeline, end)],
    }


__all__ = ["EXECUTING", "MAX_PAIR_GAP", "executing_intervals", "parse_log_name", "series", "state_timeline",
           "summarize", "tracking_errors"]
