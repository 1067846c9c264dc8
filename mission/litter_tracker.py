"""Floating litter tracked in the world frame: one Kalman filter per piece, with its drift velocity.

Pure (no clock, no I/O): the same code runs on robot 1 in the field, in the real-time simulation and
in the fast one (`mission.sim.fast`), which feed it `LitterObservation`s from a camera or from an
observation model.

    tracker = LitterTracker([((-3.6, 7.0), 1.0)], LitterTrackerSettings())   # the plan's prior: xy, σ [m]
    tracks = tracker.update(observations, t)      # observations of one frame at time t [s]
    xy, cov = tracks[0].predict(t + 2.0)          # where the piece will be in 2 s, and how sure

World frame W (x north, y west, z up; the water is z = 0, so only x, y are tracked); SI units.

The water-current model (nearly constant velocity)
    A floating piece drifts with the surface current c (uniform or varying across a channel, up to
    ~0.5 m/s), plus the leeway of the wind and the robots' downwash near them (`mission.sim.litter`).
    The current under a piece changes slowly (the piece moves across the channel, the downwash pushes
    it for a second or two), so its velocity is a random walk driven by white acceleration of
    spectral density q [m²/s³]:

        x = (px, py, vx, vy),   x(t + Δ) = F x(t) + w,   F = [[I, Δ I], [0, I]],
        Q = q [[Δ³/3 I, Δ²/2 I], [Δ²/2 I, Δ I]]

    (Bar-Shalom, Li & Kirubarajan, "Estimation with Applications to Tracking and Navigation", §6.2.2).
    Before the first sighting the velocity is the prior current `current` ± `sigma_current` (the
    plan's current, or still water), so a piece out of view keeps drifting in the prediction and its
    covariance grows like Δ³ q/3 + Δ² σ_v²: that is what the replanner must aim at.

Measurement: a position (px, py) with its covariance R (2, 2) [m²] (`perception.litter` gives it
from the depth or the camera ray meeting the water, per detection): H = [I 0].

Seeded by the plan
    Each prior (xy, σ [m], from the plan or the scenario: where the litter was reported) makes one
    track at `t0` (default: the first time the tracker is advanced to) with covariance σ² I in
    position. A prior track is never dropped: unseen, it coasts on the model; the plan says it is there.

Robust to frames without the piece
    A frame in which a piece is hidden under the rope, out of view or simply not detected brings no
    measurement for it: its track coasts (prediction only). A frame never moves a track that it does
    not see: an observation updates a track only inside its validation gate, Mahalanobis distance
    d² = νᵀ S⁻¹ ν ≤ `gate` (χ² with 2 degrees of freedom; 13.8 is its 99.9 % point), S = H P Hᵀ + R.

Several pieces: data association
    Global nearest neighbour: the assignment of this frame's observations to tracks (each to at most
    one) that minimises Σ (d² + ln det S) over the gated pairs (`scipy.optimize.linear_sum_assignment`),
    so two pieces close together are not both given to one track. An observation outside every gate
    starts a new, tentative track (`spawn`: a piece the plan did not know about); it is confirmed after
    `confirm_updates` updates, and a spawned track unseen for `drop_after_s` (tentative:
    `tentative_drop_s`) is dropped. Prior tracks are confirmed from the start.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from planner.declare import setting

_I2 = np.eye(2)


@dataclass(frozen=True)
class LitterTrackerSettings:
    """The litter tracker (module docstring): the drift model, the gate, new pieces."""

    q_accel: float = setting(0.005, "white-acceleration spectral density of a piece's drift (how fast the current "
                             "under it changes)", unit="m²/s³", min=0.0, min_exclusive=True, max=100.0)
    current: tuple[float, ...] = setting((0.0, 0.0), "prior drift velocity (x, y) of a piece not yet seen",
                                         unit="m/s", n=2)
    sigma_current: float = setting(0.5, "1-σ of the prior drift velocity, per axis", unit="m/s", min=0.0,
                                   min_exclusive=True, max=10.0)
    gate: float = setting(13.8, "validation gate: largest Mahalanobis distance² of an observation to its track "
                          "(χ², 2 dof: 13.8 = 99.9 %)", min=0.0, min_exclusive=True, max=1e6)
    spawn: bool = setting(True, "an observation outside every gate starts a new track (a piece the plan did not "
                          "know)")
    confirm_updates: int = setting(3, "updates before a spawned track is confirmed", min=1, max=1000)
    drop_after_s: float = setting(10.0, "a confirmed spawned track unseen this long is dropped", unit="s",
                                  min=0.0, min_exclusive=True, max=1e6)
    tentative_drop_s: float = setting(1.0, "a tentative track unseen this long is dropped", unit="s", min=0.0,
                                      min_exclusive=True, max=1e6)
    max_tracks: int = setting(16, "most tracks held (new pieces beyond it are not tracked)", min=1, max=1000)


@dataclass(frozen=True)
class LitterObservation:
    """One piece of litter seen: its position on the water `xy` (2,) [m, world] at time `t` [s], with
    its covariance `cov` (2, 2) [m²]; `source`: what saw it ("camera", "model", ...)."""

    t: float
    xy: np.ndarray
    cov: np.ndarray
    source: str = "camera"

    def __post_init__(self) -> None:
        xy = np.asarray(self.xy, float).reshape(-1)[:2]
        cov = np.asarray(self.cov, float).reshape(2, 2)
        if xy.shape != (2,) or not np.all(np.isfinite(xy)):
            raise ValueError(f"litter observation xy must be 2 finite numbers, got {self.xy!r}")
        if not (np.all(np.isfinite(cov)) and cov[0, 0] > 0 and np.linalg.det(cov) > 0):
            raise ValueError(f"litter observation cov must be a positive definite 2x2 matrix, got {cov.tolist()}")
        object.__setattr__(self, "xy", xy)
        object.__setattr__(self, "cov", 0.5 * (cov + cov.T))
        object.__setattr__(self, "t", float(self.t))


def transition(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """(F, Q) of the nearly-constant-velocity model over `dt` [s] (module docstring); Q uses |dt|."""
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    a = abs(dt)
    Q = np.zeros((4, 4))
    Q[:2, :2] = q * a ** 3 / 3.0 * _I2
    Q[:2, 2:] = Q[2:, :2] = q * a ** 2 / 2.0 * _I2
    Q[2:, 2:] = q * a * _I2
    return F, Q


@dataclass(frozen=True)
class LitterTrack:
    """A tracked piece at time `t` [s]: position `xy` (2,) [m], drift velocity `v` (2,) [m/s], their
    joint covariance `cov` (4, 4) [m², m²/s, m²/s²] in the order (px, py, vx, vy); `n_updates`
    observations used, `last_seen` [s] the time of the newest (NaN: never); `prior`: seeded by the plan;
    `confirmed`: a prior track, or spawned and updated `confirm_updates` times; `q`: the model's
    white-acceleration density [m²/s³] `predict` uses."""

    id: int
    t: float
    xy: np.ndarray
    v: np.ndarray
    cov: np.ndarray
    n_updates: int = 0
    last_seen: float = math.nan
    prior: bool = False
    confirmed: bool = True
    q: float = 0.005

    def predict(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(xy (2,) [m], cov (2, 2) [m²]): where the piece is predicted at time `t` [s]."""
        F, Q = transition(float(t) - self.t, self.q)
        x = F @ np.concatenate([self.xy, self.v])
        P = F @ self.cov @ F.T + Q
        return x[:2], P[:2, :2]

    def at(self, t: float) -> "LitterTrack":
        """This track predicted to time `t` [s] (position, velocity and their covariance), the rest kept."""
        F, Q = transition(float(t) - self.t, self.q)
        x = F @ np.concatenate([self.xy, self.v])
        return dataclasses.replace(self, t=float(t), xy=x[:2], v=x[2:], cov=F @ self.cov @ F.T + Q)

    @property
    def sigma_xy(self) -> float:
        """The position's 1-σ radius [m]: sqrt of the largest eigenvalue of its covariance."""
        return math.sqrt(max(float(np.linalg.eigvalsh(self.cov[:2, :2])[-1]), 0.0))

    def to_json(self) -> dict:
        """The link / flight-log record (rounded: mm, mm/s, and the covariance's 10 upper-triangle terms)."""
        iu = np.triu_indices(4)
        return {"id": int(self.id), "t": round(float(self.t), 6), "xy": [round(float(v), 4) for v in self.xy],
                "v": [round(float(v), 4) for v in self.v], "cov": [float(f"{c:.5g}") for c in self.cov[iu]],
                "n": int(self.n_updates), "last_seen": None if not math.isfinite(self.last_seen) else
                round(float(self.last_seen), 6), "prior": bool(self.prior), "confirmed": bool(self.confirmed)}

    @classmethod
    def from_json(cls, d: dict, q: float = 0.005) -> "LitterTrack":
        """The inverse of `to_json` (raises ValueError / KeyError / TypeError on a malformed record)."""
        cov_u = np.asarray(d["cov"], float)
        if cov_u.shape != (10,):
            raise ValueError(f"cov must have the 10 upper-triangle terms of a 4x4 matrix, got {cov_u.size}")
        cov = np.zeros((4, 4))
        cov[np.triu_indices(4)] = cov_u
        cov = cov + np.triu(cov, 1).T
        xy, v = np.asarray(d["xy"], float), np.asarray(d["v"], float)
        if xy.shape != (2,) or v.shape != (2,):
            raise ValueError("xy and v must have 2 numbers each")
        last = d.get("last_seen")
        return cls(int(d["id"]), float(d["t"]), xy, v, cov, int(d["n"]), math.nan if last is None else float(last),
                   bool(d.get("prior", False)), bool(d.get("confirmed", True)), q)


@dataclass(frozen=True)
class LitterPrior:
    """Where a piece was reported: `xy` (2,) [m, world], 1-σ `sigma_m` [m] per axis; optionally its
    drift velocity `v` (2,) [m/s] ± `sigma_v` (None: the tracker's prior current)."""

    xy: tuple
    sigma_m: float
    v: tuple | None = None
    sigma_v: float | None = None


@dataclass
class _Filter:
    id: int
    t: float
    x: np.ndarray          # (4,)
    P: np.ndarray          # (4, 4)
    prior: bool
    n_updates: int = 0
    last_seen: float = math.nan
    created: float = math.nan

    def advance(self, t: float, q: float, FQ: tuple | None = None) -> None:
        """To time `t`; `FQ`: (F, Q) of this step when the caller has it (every track takes the same)."""
        if t > self.t:
            F, Q = FQ if FQ is not None else transition(t - self.t, q)
            self.x = F @ self.x
            self.P = F @ self.P @ F.T + Q
            self.t = t

    def innovation(self, obs: LitterObservation) -> tuple[np.ndarray, np.ndarray]:
        return obs.xy - self.x[:2], self.P[:2, :2] + obs.cov

    def correct(self, obs: LitterObservation, t: float) -> None:
        nu, S = self.innovation(obs)
        a, b, d = S[0, 0], S[0, 1], S[1, 1]
        S_inv = np.array([[d, -b], [-b, a]]) / (a * d - b * b)   # 2x2 in closed form (S symmetric)
        PHt = self.P[:, :2]
        K = PHt @ S_inv                                   # P Hᵀ S⁻¹
        self.x = self.x + K @ nu
        # Joseph form: stays symmetric positive definite whatever the rounding
        IKH = np.eye(4)
        IKH[:, :2] -= K
        self.P = IKH @ self.P @ IKH.T + K @ obs.cov @ K.T
        self.P = 0.5 * (self.P + self.P.T)
        self.n_updates += 1
        self.last_seen = t


@dataclass
class LitterTracker:
    """The tracks of every piece (module docstring). `priors`: (xy, σ [m]) pairs or `LitterPrior`s;
    `t0` [s]: when the priors hold (None: the first time the tracker is advanced to)."""

    priors: Sequence = ()
    settings: LitterTrackerSettings = field(default_factory=LitterTrackerSettings)
    t0: float | None = None

    def __post_init__(self) -> None:
        self._filters: list[_Filter] = []
        self._next_id = 1
        self.t: float | None = None if self.t0 is None else float(self.t0)
        self.rejected_stale = 0          # observations older than the tracker's time (ignored)
        self._pending = [_as_prior(p) for p in self.priors]
        if self.t is not None:
            self._seed(self.t)

    # -- the filter's two steps -------------------------------------------------------------------
    def predict(self, t: float) -> list[LitterTrack]:
        """Advance every track to time `t` [s] (no observation) and return them; a `t` before the
        tracker's time changes nothing (the tracks are returned as they are)."""
        t = float(t)
        if self.t is None:
            self.t = t
            self._seed(t)
        if t > self.t:
            q = self.settings.q_accel
            steps: dict[float, tuple] = {}            # (F, Q) per step length: one for all, usually
            for f in self._filters:
                if t > f.t:
                    dt = t - f.t
                    f.advance(t, q, steps.get(dt) or steps.setdefault(dt, transition(dt, q)))
            self.t = t
        self._drop(self.t)
        return self.tracks

    def update(self, observations: Iterable[LitterObservation], t: float) -> list[LitterTrack]:
        """The observations of one frame, taken at time `t` [s]: advance to `t`, associate (global
        nearest neighbour inside the gates), correct, start tracks for the unmatched ones. A frame
        older than the tracker's time is ignored (counted in `rejected_stale`). Returns the tracks."""
        obs = list(observations)
        t = float(t)
        if self.t is not None and t < self.t:
            self.rejected_stale += len(obs)
            return self.tracks
        self.predict(t)
        s = self.settings
        unmatched = list(range(len(obs)))
        if obs and self._filters:
            pairs = self._associate(obs)
            for i, j in pairs:
                self._filters[j].correct(obs[i], t)
            matched = {i for i, _ in pairs}
            unmatched = [i for i in unmatched if i not in matched]
        if s.spawn:
            for i in unmatched:
                if len(self._filters) >= s.max_tracks:
                    break
                o = obs[i]
                P = np.zeros((4, 4))
                P[:2, :2] = o.cov
                P[2:, 2:] = s.sigma_current ** 2 * _I2
                f = _Filter(self._new_id(), t, np.concatenate([o.xy, np.asarray(s.current, float)]), P, prior=False,
                            n_updates=1, last_seen=t, created=t)
                self._filters.append(f)
        return self.tracks

    @property
    def tracks(self) -> list[LitterTrack]:
        """Every track held (tentative ones included: filter on `confirmed`), at the tracker's time."""
        q, c = self.settings.q_accel, self.settings.confirm_updates
        return [LitterTrack(f.id, f.t, f.x[:2].copy(), f.x[2:].copy(), f.P.copy(), f.n_updates, f.last_seen, f.prior,
                            f.prior or f.n_updates >= c, q) for f in self._filters]

    @property
    def confirmed(self) -> list[LitterTrack]:
        return [tr for tr in self.tracks if tr.confirmed]

    # -- internals --------------------------------------------------------------------------------
    def _new_id(self) -> int:
        i, self._next_id = self._next_id, self._next_id + 1
        return i

    def _seed(self, t: float) -> None:
        s = self.settings
        for p in self._pending:
            P = np.zeros((4, 4))
            P[:2, :2] = p.sigma_m ** 2 * _I2
            sv = s.sigma_current if p.sigma_v is None else p.sigma_v
            P[2:, 2:] = sv ** 2 * _I2
            v = np.asarray(s.current if p.v is None else p.v, float)
            self._filters.append(_Filter(self._new_id(), t, np.concatenate([np.asarray(p.xy, float)[:2], v]), P,
                                         prior=True, created=t))
        self._pending = []

    def _associate(self, obs: list[LitterObservation]) -> list[tuple[int, int]]:
        """(observation, filter) index pairs: the least Σ (d² + ln det S) assignment inside the gates.
        Every pair's 2x2 innovation covariance at once, inverted in closed form."""
        from scipy.optimize import linear_sum_assignment

        z = np.array([o.xy for o in obs])                          # (n, 2)
        R = np.array([o.cov for o in obs])                         # (n, 2, 2)
        x = np.array([f.x[:2] for f in self._filters])             # (m, 2)
        P = np.array([f.P[:2, :2] for f in self._filters])         # (m, 2, 2)
        nu = z[:, None, :] - x[None, :, :]                         # (n, m, 2)
        S = R[:, None] + P[None]                                   # (n, m, 2, 2)
        a, b, d = S[..., 0, 0], S[..., 0, 1], S[..., 1, 1]
        det = a * d - b * b
        d2 = (d * nu[..., 0] ** 2 - 2.0 * b * nu[..., 0] * nu[..., 1] + a * nu[..., 1] ** 2) / det
        big = 1e9
        cost = np.where(d2 <= self.settings.gate, d2 + np.log(np.maximum(det, 1e-300)), big)
        rows, cols = linear_sum_assignment(cost)
        return [(int(i), int(j)) for i, j in zip(rows, cols) if cost[i, j] < big]

    def _drop(self, t: float) -> None:
        s = self.settings
        keep = []
        for f in self._filters:
            if not f.prior:
                seen = f.last_seen if math.isfinite(f.last_seen) else f.created
                limit = s.drop_after_s if f.n_updates >= s.confirm_updates else s.tentative_drop_s
                if t - seen > limit:
                    continue
            keep.append(f)
        self._filters = keep


def _as_prior(p) -> LitterPrior:
    if isinstance(p, LitterPrior):
        prior = p
    else:
        xy, sigma = p
        prior = LitterPrior(tuple(float(v) for v in np.asarray(xy, float).reshape(-1)[:2]), float(sigma))
    if not (len(prior.xy) >= 2 and all(math.isfinite(float(v)) for v in prior.xy[:2])):
        raise ValueError(f"a litter prior needs a finite position (x, y), got {prior.xy!r}")
    if not (math.isfinite(prior.sigma_m) and prior.sigma_m > 0):
        raise ValueError(f"a litter prior's uncertainty sigma_m must be > 0 m, got {prior.sigma_m!r}")
    return prior


__all__ = ["LitterObservation", "LitterTrack", "LitterTracker", "LitterTrackerSettings", "LitterPrior", "transition"]
