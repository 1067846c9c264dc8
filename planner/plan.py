"""The Plan: what the ground computer sends to both robots, and its file format (DESIGN.md §8).

A plan is sampled at `rate_hz` on t_k = k / rate_hz, k = 0 … N-1 (t_0 = 0). World frame W
(x north, y west, z up), metres, seconds, radians (roll in degrees, as the file says `roll_deg`).

    hook, hook_velocity (N,3)        hook reference and its velocity
    a [1/m], d [m], psi [rad] (N,)   the rope shape z = a y² (frame T) and the yaw ψ_ref
    tension [N], roll_deg, w_gr, d_max (N,)
    robot1, robot2                   RobotTrajectory: CoM position, velocity, yaw (and yaw rate)
    servo_reference                  (a, b = +a·d, ψ) in frame P (planner.frames.planned_parabola_in_P)
    scenario                         the scenario it came from, echoed verbatim
    litter_priors                    optional: where each piece of litter was believed to be when planned,
                                     [{xy: [x, y] m, sigma: m (1-σ, the stated uncertainty)}]: the
                                     litter tracker's seeds (mission/litter_tracker.py)

The file is JSON with `format: "litter-plan/1"`. It is written in canonical form (sorted keys, no
whitespace), so `sha256sum plan.json` equals `Plan.digest()`, and atomically (temporary file in the
same directory, fsync, rename): a failure never leaves a half-written plan.

Sampling between samples is linear, clamped to the first/last sample; yaw interpolates along the
shorter way round the circle.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.frames import wrap_angle
from planner.validate import InputError, check_array, check_number, read_input

FORMAT = "litter-plan/1"


def _interp_index(t_samples: np.ndarray, t: float) -> tuple[int, int, float]:
    """(i, j, frac): t lies between samples i and j = i+1 at fraction frac ∈ [0, 1] (clamped)."""
    n = t_samples.size
    if n == 1 or t <= t_samples[0]:
        return 0, 0, 0.0
    if t >= t_samples[-1]:
        return n - 1, n - 1, 0.0
    i = int(np.searchsorted(t_samples, t, side="right")) - 1
    i = min(max(i, 0), n - 2)
    span = t_samples[i + 1] - t_samples[i]
    return i, i + 1, float((t - t_samples[i]) / span) if span > 0 else 0.0


def _lerp_angle(y0: float, y1: float, frac: float) -> float:
    return float(wrap_angle(y0 + frac * wrap_angle(y1 - y0)))


def _need_time(t: np.ndarray | None, what: str) -> np.ndarray:
    if t is None:
        raise ValueError(f"{what} has no time base (t); build it with t or take it from a Plan")
    return t


@dataclass
class RobotTrajectory:
    """One robot's planned CoM trajectory (world frame): position (N,3) [m], velocity (N,3) [m/s], yaw (N,) [rad]."""

    position: np.ndarray
    velocity: np.ndarray
    yaw: np.ndarray
    t: np.ndarray | None = None  # (N,) [s], shared with the plan
    yaw_rate: np.ndarray | None = None  # (N,) [rad/s]

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        """(position (3,), velocity (3,), yaw) at time t [s] since the plan's start."""
        i, j, f = _interp_index(_need_time(self.t, "RobotTrajectory"), float(t))
        pos = (1.0 - f) * self.position[i] + f * self.position[j]
        vel = (1.0 - f) * self.velocity[i] + f * self.velocity[j]
        return pos, vel, _lerp_angle(float(self.yaw[i]), float(self.yaw[j]), f)

    def to_dict(self) -> dict:
        out = {"position": self.position.tolist(), "velocity": self.velocity.tolist(), "yaw": self.yaw.tolist()}
        if self.yaw_rate is not None:
            out["yaw_rate"] = self.yaw_rate.tolist()
        return out


@dataclass
class ServoReference:
    """The servo's reference in frame P: a [1/m], b = +a·d [-], psi [rad], each (N,)."""

    a: np.ndarray
    b: np.ndarray
    psi: np.ndarray
    t: np.ndarray | None = None

    def sample(self, t: float) -> np.ndarray:
        """(a, b, psi) at time t [s], as an array of shape (3,)."""
        i, j, f = _interp_index(_need_time(self.t, "ServoReference"), float(t))
        return np.array([(1 - f) * self.a[i] + f * self.a[j], (1 - f) * self.b[i] + f * self.b[j],
                         _lerp_angle(float(self.psi[i]), float(self.psi[j]), f)])

    def to_dict(self) -> dict:
        return {"a": self.a.tolist(), "b": self.b.tolist(), "psi": self.psi.tolist()}


# per-step arrays of the file: name -> trailing shape
_SERIES: dict[str, tuple[int, ...]] = {
    "hook": (3,), "hook_velocity": (3,), "a": (), "d": (), "psi": (), "tension": (), "roll_deg": (),
    "w_gr": (), "d_max": (),
}
_OPTIONAL_SERIES = ("separation_rate", "psi_rate", "sag", "hook_width", "d_max_height")
_OPTIONAL_NUMBERS = ("d_min", "d_max_roll", "rope_mass", "hook_length")


def _litter_priors(raw: Any, source) -> list[dict]:
    """Validate `litter_priors`: a list of {xy: [x, y], sigma >= 0}."""
    if not isinstance(raw, list):
        raise InputError("must be a list of {xy, sigma}", "litter_priors", source)
    out = []
    for i, item in enumerate(raw):
        key = f"litter_priors[{i}]"
        if not isinstance(item, dict) or set(item) != {"xy", "sigma"}:
            raise InputError("must be {xy: [x, y], sigma: m}", key, source)
        xy = check_array(item["xy"], (2,), key + ".xy", source)
        out.append({"xy": xy.tolist(), "sigma": check_number(item["sigma"], key + ".sigma", source, min=0.0)})
    return out


@dataclass
class Plan:
    rate_hz: float
    t: np.ndarray
    hook: np.ndarray
    hook_velocity: np.ndarray
    a: np.ndarray
    d: np.ndarray
    psi: np.ndarray
    tension: np.ndarray
    roll_deg: np.ndarray
    w_gr: np.ndarray
    d_max: np.ndarray
    robot1: RobotTrajectory
    robot2: RobotTrajectory
    servo_reference: ServoReference
    scenario: dict
    rope_length: float
    attach_offset: float
    # useful extras (optional in the file)
    d_min: float | None = None  # [m]
    separation_rate: np.ndarray | None = None  # ḋ [m/s]
    psi_rate: np.ndarray | None = None  # ψ̇ [rad/s]
    sag: np.ndarray | None = None  # [m]
    hook_width: np.ndarray | None = None  # d_hook [m]
    d_max_height: np.ndarray | None = None  # d_max^h [m]
    d_max_roll: float | None = None  # d_max^t [m]
    rope_mass: float | None = None  # [kg]
    hook_length: float | None = None  # [m]
    solver: dict = field(default_factory=dict)
    litter_priors: list[dict] | None = None  # [{"xy": [x, y] m, "sigma": m}]

    # -- access -----------------------------------------------------------------------------------
    def robot(self, i: int) -> RobotTrajectory:
        """Robot 1 (camera, attachment at +d/2 y_T) or robot 2."""
        if i == 1:
            return self.robot1
        if i == 2:
            return self.robot2
        raise ValueError(f"robot must be 1 or 2, got {i!r}")

    @property
    def duration(self) -> float:
        """Time of the last sample [s]."""
        return float(self.t[-1])

    @property
    def n(self) -> int:
        return int(self.t.size)

    # -- file format ------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        out: dict[str, Any] = {"format": FORMAT, "rate_hz": float(self.rate_hz), "t": self.t.tolist()}
        for name in _SERIES:
            out[name] = np.asarray(getattr(self, name), dtype=float).tolist()
        out["robot1"] = self.robot1.to_dict()
        out["robot2"] = self.robot2.to_dict()
        out["servo_reference"] = self.servo_reference.to_dict()
        out["scenario"] = self.scenario
        out["rope_length"] = float(self.rope_length)
        out["attach_offset"] = float(self.attach_offset)
        for name in _OPTIONAL_SERIES:
            value = getattr(self, name)
            if value is not None:
                out[name] = np.asarray(value, dtype=float).tolist()
        for name in _OPTIONAL_NUMBERS:
            value = getattr(self, name)
            if value is not None:
                out[name] = float(value)
        if self.solver:
            out["solver"] = self.solver
        if self.litter_priors is not None:
            out["litter_priors"] = [{"xy": [float(v) for v in p["xy"]], "sigma": float(p["sigma"])}
                                    for p in self.litter_priors]
        return out

    def litter_prior_arrays(self) -> list[tuple[np.ndarray, float]]:
        """The priors as (xy (2,) m, sigma m) pairs, the form `LitterTracker(priors, ...)` takes."""
        return [(np.asarray(p["xy"], float), float(p["sigma"])) for p in self.litter_priors or []]

    def canonical_json(self) -> bytes:
        """The canonical JSON bytes (sorted keys, no whitespace, no NaN) that `save` writes and `digest` hashes."""
        try:
            return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False).encode()
        except ValueError as exc:  # NaN / inf slipped in: never write such a plan
            raise ValueError(f"plan contains non-finite values: {exc}") from None

    def digest(self) -> str:
        """sha256 hex digest of the canonical JSON."""
        return hashlib.sha256(self.canonical_json()).hexdigest()

    def save(self, path: str | Path) -> str:
        """Write the plan atomically (temporary file in the same directory, fsync, rename); its
        `digest` (computed from the bytes written: the JSON is encoded once)."""
        path = Path(path)
        data = self.canonical_json()  # fails before anything is written
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            os.chmod(tmp, 0o644)  # mkstemp makes it private; a plan is meant to be read by others
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            raise
        return hashlib.sha256(data).hexdigest()

    @classmethod
    def load(cls, path: str | Path) -> "Plan":
        """Read and validate a plan file; `InputError` names the file and the key."""
        path = Path(path)
        text = read_input(path)
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"not valid JSON: {exc}", source=path) from None
        return cls.from_dict(data, source=path)

    @classmethod
    def from_dict(cls, d: Any, source: str | Path | None = None) -> "Plan":
        """Validate a parsed plan (format string, shapes, finite values, time base)."""
        if not isinstance(d, dict):
            raise InputError(f"a plan must be a JSON object, got {type(d).__name__}", source=source)
        known = {"format", "rate_hz", "t", "robot1", "robot2", "servo_reference", "scenario", "rope_length",
                 "attach_offset", "solver", "litter_priors", *_SERIES, *_OPTIONAL_SERIES, *_OPTIONAL_NUMBERS}
        for key in d:
            if key not in known:
                raise InputError("unknown key in a litter-plan/1 file", str(key), source)

        def need(key: str) -> Any:
            if key not in d:
                raise InputError("missing (required)", key, source)
            return d[key]

        fmt = need("format")
        if fmt != FORMAT:
            raise InputError(f"must be {FORMAT!r}, got {fmt!r}", "format", source)
        rate = check_number(need("rate_hz"), "rate_hz", source, min=0.0, min_exclusive=True)
        t = check_array(need("t"), (None,), "t", source)
        n = t.size
        if n < 1:
            raise InputError("needs at least one sample", "t", source)
        if abs(t[0]) > 1e-9:
            raise InputError(f"must start at 0, got {t[0]:g}", "t[0]", source)
        if n > 1:
            dt = np.diff(t)
            if np.any(dt <= 0):
                raise InputError(f"must increase strictly (t[{int(np.argmax(dt <= 0)) + 1}])", "t", source)
            if np.max(np.abs(dt - 1.0 / rate)) > 1e-6:
                raise InputError(f"samples must be 1/rate_hz = {1.0 / rate:g} s apart", "t", source)

        def series(key: str, trailing: tuple[int, ...], where: dict = d, prefix: str = "") -> np.ndarray:
            full = prefix + key
            if key not in where:
                raise InputError("missing (required)", full, source)
            return check_array(where[key], (n, *trailing), full, source)

        arrays = {k: series(k, shape) for k, shape in _SERIES.items()}
        if np.any(arrays["d"] <= 0):
            raise InputError("separations must be positive", "d", source)
        if np.any(arrays["a"] < 0):
            raise InputError("curvatures must be >= 0 (rope below the robots)", "a", source)

        def robot(key: str) -> RobotTrajectory:
            r = need(key)
            if not isinstance(r, dict):
                raise InputError("must be an object", key, source)
            for k in r:
                if k not in ("position", "velocity", "yaw", "yaw_rate"):
                    raise InputError("unknown key", f"{key}.{k}", source)
            yaw_rate = series("yaw_rate", (), r, key + ".") if "yaw_rate" in r else None
            return RobotTrajectory(series("position", (3,), r, key + "."), series("velocity", (3,), r, key + "."),
                                   series("yaw", (), r, key + "."), t, yaw_rate)

        r1, r2 = robot("robot1"), robot("robot2")
        s = need("servo_reference")
        if not isinstance(s, dict):
            raise InputError("must be an object", "servo_reference", source)
        for k in s:
            if k not in ("a", "b", "psi"):
                raise InputError("unknown key", f"servo_reference.{k}", source)
        servo = ServoReference(*(series(k, (), s, "servo_reference.") for k in ("a", "b", "psi")), t)
        scenario = need("scenario")
        if not isinstance(scenario, dict):
            raise InputError("must be an object (the scenario the plan came from)", "scenario", source)
        extras: dict[str, Any] = {}
        for k in _OPTIONAL_SERIES:
            if k in d:
                extras[k] = series(k, ())
        for k in _OPTIONAL_NUMBERS:
            if k in d:
                extras[k] = check_number(d[k], k, source)
        solver = d.get("solver", {})
        if not isinstance(solver, dict):
            raise InputError("must be an object", "solver", source)
        if "litter_priors" in d:
            extras["litter_priors"] = _litter_priors(d["litter_priors"], source)
        return cls(rate_hz=rate, t=t, **arrays, robot1=r1, robot2=r2, servo_reference=servo, scenario=scenario,
                   rope_length=check_number(need("rope_length"), "rope_length", source, min=0.0, min_exclusive=True),
                   attach_offset=check_number(need("attach_offset"), "attach_offset", source, min=0.0),
                   solver=solver, **extras)


__all__ = ["Plan", "RobotTrajectory", "ServoReference", "FORMAT"]
