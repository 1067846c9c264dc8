"""Typed, versioned messages of the link: frozen dataclasses <-> JSON bytes.

Every message is one JSON object ``{"type": <name>, "v": <schema version>, ...fields}``, UTF-8, no
NaN/Infinity. `from_bytes` checks the type tag, the version and every field (type, shape, range,
finiteness) and raises `MessageError` naming the field; unknown extra fields are ignored, so a
newer sender may add optional fields without breaking older receivers (a breaking change bumps
``v``, and a receiver refuses versions it does not speak).

Versions are per message type: a type lists the versions it reads (`READS`) and each message
says which one it is written as (`version()`, default `SCHEMA_VERSION`). `PlanAck` v2 adds the
robot's verdict (``accepted``, ``reasons``). An acceptance is still written as v1 (byte for byte
what v1 receivers read); a rejection is written as v2, so that a receiver speaking only v1 drops
it (and times out naming the robot) instead of reading it as an acknowledgement.

Units and frames: SI; positions/velocities in the WORLD frame W (x north, y west, z up, metres,
m/s, origin at the RTK base); yaw ψ in radians in W (from north, counter-clockwise about up);
times ``t`` / ``issued_at`` / ``t0`` in Unix seconds (the robots' clocks are GPS-disciplined).

Plans and commands travel signed with the ground's counter (see `mission.link.auth`); every other
message (poses, states, corrections, plan acknowledgements) travels sealed with the link key, a
per-sender sequence number and the sender's clock (`mission.link.envelope`), checked before it is
decoded: nothing a robot or the ground acts on is taken from a sender without the key.

The plan digest is ``sha256(canonical JSON of the plan dict)`` with sorted keys and no
whitespace (`plan_digest`), the same formula as `planner.plan.Plan.digest()`; robots acknowledge a
plan by it and report it in their `State`.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
from dataclasses import dataclass, field
from typing import Any, ClassVar

SCHEMA_VERSION = 1

#: Runner states (mission.runner_core.RunnerState values) as they appear in Pose/State.
#: Not enforced here: the link carries whatever the runner reports.
COMMAND_KINDS = ("prepare", "start", "abort")


class MessageError(ValueError):
    """A message that cannot be decoded; `field` names the offending field ("" for the whole)."""

    def __init__(self, message: str, field: str = "", type_name: str = ""):
        self.field, self.message, self.type_name = field, message, type_name
        where = ".".join(p for p in (type_name, field) if p)
        super().__init__(f"{where}: {message}" if where else message)


def canonical_json(obj: Any) -> bytes:
    """Sorted keys, no whitespace, ASCII (non-ASCII as \\u escapes), NaN refused: the byte form
    hashes are taken of -- byte for byte what `planner.plan.Plan.canonical_json` writes."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def plan_digest(plan: dict) -> str:
    """sha256 hex of the plan's canonical JSON (64 lowercase hex characters)."""
    return hashlib.sha256(canonical_json(plan)).hexdigest()


# -- field checks (raise MessageError naming the field) ---------------------------------------------
def _num(v: Any, name: str, *, lo: float | None = None, hi: float | None = None) -> float:
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise MessageError(f"must be a number, got {v!r}", name)
    v = float(v)
    if not math.isfinite(v):
        raise MessageError(f"must be finite, got {v!r}", name)
    if lo is not None and v < lo or hi is not None and v > hi:
        raise MessageError(f"must be in [{lo}, {hi}], got {v!r}", name)
    return v


def _int(v: Any, name: str, *, lo: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, numbers.Integral):
        raise MessageError(f"must be an integer, got {v!r}", name)
    v = int(v)
    if lo is not None and v < lo:
        raise MessageError(f"must be >= {lo}, got {v!r}", name)
    return v


def _vec(v: Any, name: str, n: int = 3) -> tuple[float, ...]:
    if isinstance(v, (str, bytes, dict)) or not hasattr(v, "__len__") or len(v) != n:
        raise MessageError(f"must be a list of {n} numbers, got {v!r}", name)
    return tuple(_num(x, f"{name}[{i}]") for i, x in enumerate(v))


def _str(v: Any, name: str, *, choices: tuple[str, ...] | None = None, max_len: int = 512) -> str:
    if not isinstance(v, str):
        raise MessageError(f"must be a string, got {v!r}", name)
    if len(v) > max_len:
        raise MessageError(f"longer than {max_len} characters", name)
    if choices is not None and v not in choices:
        raise MessageError(f"must be one of {', '.join(choices)}, got {v!r}", name)
    return v


def _bool(v: Any, name: str) -> bool:
    if not isinstance(v, bool):
        raise MessageError(f"must be true or false, got {v!r}", name)
    return v


def _robot(v: Any, name: str = "robot") -> int:
    v = _int(v, name)
    if v not in (1, 2):
        raise MessageError(f"must be 1 or 2, got {v!r}", name)
    return v


def _digest(v: Any, name: str) -> str:
    v = _str(v, name)
    if len(v) != 64 or any(c not in "0123456789abcdef" for c in v):
        raise MessageError("must be 64 lowercase hex characters (sha256)", name)
    return v


def _opt(check, v, name, **kw):
    return None if v is None else check(v, name, **kw)


class _Message:
    """Shared JSON (de)serialisation. Subclasses set TYPE and implement `_check()`."""

    TYPE: ClassVar[str] = ""
    #: schema versions `from_dict` reads for this type
    READS: ClassVar[tuple[int, ...]] = (SCHEMA_VERSION,)

    def __post_init__(self) -> None:
        try:
            self._check()
        except MessageError as exc:
            raise MessageError(exc.message, exc.field, self.TYPE) from None

    def _set(self, name: str, value: Any) -> None:
        object.__setattr__(self, name, value)

    def _check(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def version(self) -> int:
        """The schema version this message is written as (one of READS)."""
        return SCHEMA_VERSION

    def _omitted(self) -> tuple[str, ...]:
        """Fields left out of the written form (those its version does not have)."""
        return ()

    def to_dict(self) -> dict:
        d = {"type": self.TYPE, "v": self.version()}
        omitted = self._omitted()
        for f in dataclasses.fields(self):
            if f.name in omitted:
                continue
            value = getattr(self, f.name)
            d[f.name] = list(value) if isinstance(value, tuple) else value
        return d

    def to_bytes(self) -> bytes:
        return json.dumps(self.to_dict(), separators=(",", ":"), allow_nan=False).encode()

    @classmethod
    def from_dict(cls, d: Any):
        if not isinstance(d, dict):
            raise MessageError(f"must be a JSON object, got {type(d).__name__}", "", cls.TYPE)
        if d.get("type") != cls.TYPE:
            raise MessageError(f"expected a {cls.TYPE!r} message, got type {d.get('type')!r}", "type", cls.TYPE)
        v = d.get("v")
        if isinstance(v, bool) or v not in cls.READS:
            speaks = " and ".join(str(x) for x in cls.READS)
            raise MessageError(f"unsupported schema version {v!r} (this software speaks {speaks})",
                               "v", cls.TYPE)
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name in d:
                kwargs[f.name] = d[f.name]
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise MessageError("missing (required)", f.name, cls.TYPE)
        return cls(**kwargs)

    @classmethod
    def from_bytes(cls, data: bytes | bytearray | memoryview):
        try:
            d = json.loads(bytes(data))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise MessageError(f"not valid JSON: {exc}", "", cls.TYPE) from None
        except RecursionError:
            raise MessageError("not valid JSON: nested too deeply", "", cls.TYPE) from None
        return cls.from_dict(d)


@dataclass(frozen=True)
class Pose(_Message):
    """A robot's pose, published at 50 Hz by each robot. World frame, SI."""

    TYPE: ClassVar[str] = "pose"
    robot: int
    t: float                       #: Unix time of the measurement, s
    position: tuple[float, ...]    #: world frame, m
    velocity: tuple[float, ...]    #: world frame, m/s
    yaw: float                     #: world yaw ψ, rad
    state: str = ""                #: runner state (RunnerState value)
    mode: str = ""                 #: autopilot flight mode as MAVSDK names it
    #: clock exchange (mission.link.clock): `t` of the newest pose received from the peer (the
    #: peer's clock, s), and how long this robot held it before sending this pose (s)
    echo_t: float | None = None
    echo_hold: float | None = None
    #: this robot's measurement of the peer's clock minus its own (s), None before one
    offset: float | None = None

    def _check(self) -> None:
        self._set("robot", _robot(self.robot))
        self._set("t", _num(self.t, "t"))
        self._set("position", _vec(self.position, "position"))
        self._set("velocity", _vec(self.velocity, "velocity"))
        self._set("yaw", _num(self.yaw, "yaw"))
        self._set("state", _str(self.state, "state", max_len=64))
        self._set("mode", _str(self.mode, "mode", max_len=64))
        self._set("echo_t", _opt(_num, self.echo_t, "echo_t"))
        self._set("echo_hold", _opt(_num, self.echo_hold, "echo_hold", lo=0.0, hi=60.0))
        self._set("offset", _opt(_num, self.offset, "offset", lo=-60.0, hi=60.0))


@dataclass(frozen=True)
class Correction(_Message):
    """Shape-servo correction Δp from robot 1 to robot 2 at 30 Hz (world frame, m).

    `seq` increases by one per message (gaps = losses); `frozen` = robot 1 holds its corrections
    (e.g. perception lost the rope), so robot 2 must not extrapolate."""

    TYPE: ClassVar[str] = "correction"
    t: float
    seq: int
    dp: tuple[float, ...]
    frozen: bool = False

    def _check(self) -> None:
        self._set("t", _num(self.t, "t"))
        self._set("seq", _int(self.seq, "seq", lo=0))
        self._set("dp", _vec(self.dp, "dp"))
        self._set("frozen", _bool(self.frozen, "frozen"))


@dataclass(frozen=True)
class State(_Message):
    """A robot's mission state: published on every change and at >= 1 Hz as a heartbeat.

    `reason`: why the last abort / refusal happened ("" if none). `plan_digest`: digest of the plan
    the runner holds (None before one). `gps_fix`: fix type by its config name
    (mission.observation.GPS_FIX_TYPES: "no_gps", "no_fix", "fix_2d", "fix_3d", "fix_dgps",
    "rtk_float", "rtk_fixed"; "" unknown). `battery_percent`: 0..100 (None unknown). `t0`: the
    start time of the plan being executed (Unix s) or None. `refused`: the counter of the ground
    command that `reason` refuses (so the ground that sent it returns at once), None otherwise."""

    TYPE: ClassVar[str] = "state"
    robot: int
    t: float
    state: str
    reason: str = ""
    plan_digest: str | None = None
    gps_fix: str = ""
    battery_percent: float | None = None
    flight_mode: str = ""
    armed: bool = False
    t0: float | None = None
    refused: int | None = None

    def _check(self) -> None:
        self._set("robot", _robot(self.robot))
        self._set("t", _num(self.t, "t"))
        self._set("refused", _opt(_int, self.refused, "refused", lo=0))
        self._set("state", _str(self.state, "state", max_len=64))
        self._set("reason", _str(self.reason, "reason"))
        self._set("plan_digest", _opt(_digest, self.plan_digest, "plan_digest"))
        self._set("gps_fix", _str(self.gps_fix, "gps_fix", max_len=64))
        self._set("battery_percent", _opt(_num, self.battery_percent, "battery_percent", lo=0.0, hi=100.0))
        self._set("flight_mode", _str(self.flight_mode, "flight_mode", max_len=64))
        self._set("armed", _bool(self.armed, "armed"))
        self._set("t0", _opt(_num, self.t0, "t0"))


@dataclass(frozen=True)
class Command(_Message):
    """A ground command, signed. `t0` (Unix s) is required for "start" and absent otherwise.

    `counter` is the ground's monotonic counter (replay protection), `issued_at` the ground's Unix
    time when it was signed (freshness), `plan_digest` the plan the ground means (prepare/start: a
    robot holding another plan must refuse), `reason` a free text shown in the robots' logs."""

    TYPE: ClassVar[str] = "command"
    kind: str
    counter: int
    issued_at: float
    t0: float | None = None
    plan_digest: str | None = None
    reason: str = ""

    def _check(self) -> None:
        self._set("kind", _str(self.kind, "kind", choices=COMMAND_KINDS))
        self._set("plan_digest", _opt(_digest, self.plan_digest, "plan_digest"))
        self._set("counter", _int(self.counter, "counter", lo=0))
        self._set("issued_at", _num(self.issued_at, "issued_at"))
        self._set("t0", _opt(_num, self.t0, "t0"))
        self._set("reason", _str(self.reason, "reason"))
        if self.kind == "start" and self.t0 is None:
            raise MessageError("required for a start command", "t0")
        if self.kind != "start" and self.t0 is not None:
            raise MessageError(f"only a start command has t0, this is {self.kind!r}", "t0")


@dataclass(frozen=True)
class PlanMessage(_Message):
    """A plan as pushed by the ground, signed: the plan dict (format "litter-plan/1", DESIGN §8),
    its digest (`plan_digest`) and the ground's counter (a robot keeps only the newest)."""

    TYPE: ClassVar[str] = "plan"
    counter: int
    digest: str
    plan: dict = field(default_factory=dict)

    def _check(self) -> None:
        self._set("counter", _int(self.counter, "counter", lo=0))
        self._set("digest", _digest(self.digest, "digest"))
        if not isinstance(self.plan, dict):
            raise MessageError(f"must be a JSON object, got {type(self.plan).__name__}", "plan")

    @classmethod
    def create(cls, counter: int, plan: dict) -> "PlanMessage":
        """The message for `plan` with its digest computed."""
        return cls(counter=counter, digest=plan_digest(plan), plan=plan)

    def _prefix(self) -> bytes:
        return (f'{{"type":"{self.TYPE}","v":{SCHEMA_VERSION},"counter":{self.counter},'
                f'"digest":"{self.digest}","plan":').encode()

    def to_bytes(self) -> bytes:
        """The plan is written last, in canonical form: ``<header>"plan":<canonical JSON>}``, so a
        receiver checks the digest by hashing those bytes instead of re-serialising the plan."""
        return self._prefix() + canonical_json(self.plan) + b"}"

    def digest_matches(self, payload: bytes | None = None) -> bool:
        """Whether `digest` is the digest of `plan` (integrity beyond the signature). Given the
        `payload` this message was decoded from, in the layout `to_bytes` writes, the plan's bytes
        are hashed directly (a long plan costs ~1 ms instead of a re-serialisation)."""
        if payload is not None:
            prefix = self._prefix()
            if payload.startswith(prefix) and payload.endswith(b"}"):
                return hashlib.sha256(memoryview(payload)[len(prefix):-1]).hexdigest() == self.digest
        return plan_digest(self.plan) == self.digest


@dataclass(frozen=True)
class AmendmentMessage(_Message):
    """A plan amendment in flight (planner/replan.py `Amendment.to_dict`, format
    "litter-amendment/1"), sealed by the ground (`mission.link.envelope`: signature, freshness,
    sequence); `digest` is `Amendment.digest()`, checked against the content by the robot. Both
    robots vote on it with a PlanAck by that digest (mission/amendments.py)."""

    TYPE: ClassVar[str] = "amendment"
    digest: str
    amendment: dict = field(default_factory=dict)

    def _check(self) -> None:
        self._set("digest", _digest(self.digest, "digest"))
        if not isinstance(self.amendment, dict):
            raise MessageError(f"must be a JSON object, got {type(self.amendment).__name__}", "amendment")


#: Most litter tracks one LitterTracks message carries (mission.litter_tracker keeps at most 16 by default).
MAX_LITTER_TRACKS = 32


def _litter_track(v: Any, name: str) -> dict:
    """One track record of `mission.litter_tracker.LitterTrack.to_json`, checked field by field."""
    if not isinstance(v, dict):
        raise MessageError(f"must be a JSON object, got {type(v).__name__}", name)
    extra = set(v) - {"id", "t", "xy", "v", "cov", "n", "last_seen", "prior", "confirmed"}
    if extra:
        raise MessageError(f"unknown key {sorted(extra)[0]!r}", name)
    try:
        cov = _vec(v.get("cov"), f"{name}.cov", 10)
        out = {"id": _int(v.get("id"), f"{name}.id", lo=0), "t": _num(v.get("t"), f"{name}.t"),
               "xy": list(_vec(v.get("xy"), f"{name}.xy", 2)), "v": list(_vec(v.get("v"), f"{name}.v", 2)),
               "cov": list(cov), "n": _int(v.get("n"), f"{name}.n", lo=0),
               "last_seen": _opt(_num, v.get("last_seen"), f"{name}.last_seen"),
               "prior": _bool(v.get("prior", False), f"{name}.prior"),
               "confirmed": _bool(v.get("confirmed", True), f"{name}.confirmed")}
    except MessageError as exc:
        raise MessageError(exc.message, exc.field) from None
    # the upper triangle of a 4x4 covariance row by row: the diagonal is at 0, 4, 7, 9
    if any(cov[i] < 0 for i in (0, 4, 7, 9)):
        raise MessageError("a covariance with a negative variance", f"{name}.cov")
    return out


@dataclass(frozen=True)
class LitterTracks(_Message):
    """Robot 1's tracks of the floating litter (mission.litter_tracker), sealed like every message a
    robot acts on (`mission.link.envelope`). `t`: robot 1's clock (Unix s) of the tracks' time; `tracks`:
    `LitterTrack.to_json` records (world frame: xy [m], v [m/s], cov the 10 upper-triangle terms of
    (px, py, vx, vy) [m², m²/s, m²/s²]), at most MAX_LITTER_TRACKS; `frames`: camera frames the
    tracker has taken so far (a stalled camera shows as a count that stops)."""

    TYPE: ClassVar[str] = "litter_tracks"
    t: float
    tracks: list = field(default_factory=list)
    frames: int = 0

    def _check(self) -> None:
        self._set("t", _num(self.t, "t"))
        if not isinstance(self.tracks, (list, tuple)):
            raise MessageError(f"must be a list, got {type(self.tracks).__name__}", "tracks")
        if len(self.tracks) > MAX_LITTER_TRACKS:
            raise MessageError(f"more than {MAX_LITTER_TRACKS} tracks ({len(self.tracks)})", "tracks")
        self._set("tracks", [_litter_track(tr, f"tracks[{i}]") for i, tr in enumerate(self.tracks)])
        self._set("frames", _int(self.frames, "frames", lo=0))


@dataclass(frozen=True)
class PlanAck(_Message):
    """A robot's verdict on a plan, by digest (and the counter it came with), sent once its runner
    has checked the plan (geofence, separation, validity: mission.runner_core).

    `accepted` True: the robot holds the plan (written as v1, as before verdicts existed).
    `accepted` False: the robot refused it, `reasons` (each a sentence naming the rule, e.g. the
    geofence and where the planned path leaves it) say why; written as v2 (see the module
    docstring). Both versions are read with whatever verdict fields they carry (a v1 sender
    writes none: an acceptance)."""

    TYPE: ClassVar[str] = "plan_ack"
    READS: ClassVar[tuple[int, ...]] = (1, 2)
    #: at most this many reasons, each at most 512 characters
    MAX_REASONS: ClassVar[int] = 32
    robot: int
    digest: str
    counter: int | None = None
    accepted: bool = True
    reasons: tuple[str, ...] = ()

    def _check(self) -> None:
        self._set("robot", _robot(self.robot))
        self._set("digest", _digest(self.digest, "digest"))
        self._set("counter", _opt(_int, self.counter, "counter", lo=0))
        self._set("accepted", _bool(self.accepted, "accepted"))
        reasons = self.reasons
        if isinstance(reasons, (str, bytes, dict)) or not hasattr(reasons, "__len__"):
            raise MessageError(f"must be a list of strings, got {reasons!r}", "reasons")
        if len(reasons) > self.MAX_REASONS:
            raise MessageError(f"more than {self.MAX_REASONS} reasons", "reasons")
        self._set("reasons", tuple(_str(r, f"reasons[{i}]") for i, r in enumerate(reasons)))
        if self.accepted and self.reasons:
            raise MessageError("only a rejection (accepted false) has reasons", "reasons")

    @classmethod
    def rejection(cls, robot: int, digest: str, counter: int | None, reasons) -> "PlanAck":
        """A rejection with `reasons` cut to what the message carries (the first MAX_REASONS, each
        to 512 characters), so that an over-long explanation never stops the rejection itself."""
        return cls(robot, digest, counter, accepted=False,
                   reasons=tuple(str(r)[:512] for r in list(reasons)[:cls.MAX_REASONS]))

    def version(self) -> int:
        return 1 if self.accepted else 2

    def _omitted(self) -> tuple[str, ...]:
        return ("accepted", "reasons") if self.accepted else ()
