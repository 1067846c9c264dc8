"""The hard test set: named sequences of rendered frames that try to make the estimator fit what is not
the rope (issue 14), and the one scoring of an estimator on them (tests and bench/perception.py).

Every sequence is a short run at 30 Hz in the flight envelope (separation d ∈ [1.2, 1.9] m, random
yaw, the hook drifting, robot 2 up to 15 cm higher or lower, the rope swung up to ±8°), robot 2's
attachment A2 given with a GPS error of 0.2 m (a bias per sequence), the rope's lowest point 8 cm
above the water (the hook skims it; litter's top is ~3 cm above it). Litter is the rope's colour unless said otherwise:

- ``litter_lowest_{1,3,5,10}``  a flat piece floating right under the rope's lowest point, in the rope's
  plane and inside the gate, covering 1 / 3 / 5 / 10 % of the image; it touches the rope in the image
- ``litter_beyond``             5 %, just beyond the lowest point (towards robot 2), under the far flank
- ``two_litter``                two pieces (3 % under the lowest point, a bottle under the near flank)
- ``occluded_part``             a grey float in front of the rope hides its middle third; litter 3 %
- ``occluded_full_litter``      no rope in view at all (hidden), litter 5 % under where it would be
- ``litter_only``               the camera turned away from the rope, litter 5 % in front of it
- ``no_rope``                   the camera turned away: water only
- ``out_of_view_part``          the camera yawed so that only 20-45 % of the rope it sees nominally is
                                left in the image; litter 3 %
- ``glare``                     sun glare: discs of 25-70 px on the water, two of 20-35 px on the rope
                                (washed out there, no depth); litter 3 %
- ``camera_yawed``              the robots' yaw lags the rope's by 15-30°: the rope seen from the side;
                                litter 3 %
- ``rope_3m``                   an independent rope: a 3.0 m catenary (the estimator told 3.0 m), 12 mm
                                thick, darker red; greener, rougher water; litter 5 % of another red
- ``thick_rope``                a 20 mm rope of an orange red, low sun (dark water), litter 5 %
- ``litter_capture``            the independent set's failure (issue 14): the 3.0 m darker rope over
                                greener water, a red crate or buoy (as tall as 0.6 of its radius) of
                                6 % of the image floating 25 cm beyond the lowest point and 20 cm off
                                the rope's plane (`CAPTURE`); the estimator before issue 14 reports
                                every frame good with ψ 10-50° off

Scoring (`score`), per sequence: frames, frames with the rope in view (any part), frames with at
least half of it in view, frames flagged (not ok, endpoints only or low quality), frames reported
good but wrong (|ψ error| > 5° or |a error| > 20 % against `true_shape`; on a frame without the rope
every good estimate is wrong), and the share of frames with at least half of the rope in view that
gave a good estimate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from perception.sources import Frame
from perception.sources.synthetic import Blob, SyntheticCamera, attachments_for, robot1_position, rope_points, true_shape
from planner.frames import tool_y_axis, wrap_angle

L_DEFAULT = 2.8
HOOK_Z = 0.08  # [m] height of the rope's lowest point above the water (the simulation's contact height)
GPS_ERROR = 0.20  # [m] robot 2's GPS bias, per sequence (plain GPS; weights.a2_sigma 0.2 by default)
WRONG_PSI_DEG = 5.0
WRONG_A = 0.20
SEQUENCES = ("litter_lowest_1", "litter_lowest_3", "litter_lowest_5", "litter_lowest_10", "litter_beyond",
             "two_litter", "occluded_part", "occluded_full_litter", "litter_only", "no_rope", "out_of_view_part",
             "glare", "camera_yawed", "rope_3m", "thick_rope", "litter_capture")
# the independent set's capture (issue 14), as `litter_capture` renders it: a red floating object of
# `share` of the image, `beyond` [m] past the lowest point towards robot 2 and `side` [m] off the rope's
# plane, its height `height` x its radius (a crate or a buoy, not a flat sheet)
CAPTURE = {"share": 0.06, "beyond": 0.25, "side": 0.2, "height": 0.6}


@dataclass
class Sample:
    """One frame of a sequence with its truth."""

    frame: Frame
    truth: dict  # true_shape: a, b, c, psi
    rope_in_view: float  # share of the rope the frame shows, relative to the nominal view (render_sequence)
    litter_share: float  # share of the image covered by litter
    labels: np.ndarray = field(repr=False)  # SyntheticCamera.last_labels


@dataclass
class Sequence:
    name: str
    rope_length: float  # what the estimator is told
    samples: list[Sample]


@dataclass(frozen=True)
class Motion:
    """How a sequence moves at camera rate: the robots' distance d [m] and the rope's yaw ψ [rad]
    change linearly (d kept in [1.2, 1.9] m), the hook drifts (m/s), robot 2 rises or sinks (at most
    ±0.15 m), the rope swings out of its vertical plane with a 2 s period."""

    d0: float
    d_rate: float       # m/s
    psi0: float
    psi_rate: float     # rad/s
    hook0: np.ndarray   # (3,) world, m
    drift: np.ndarray   # (3,) m/s
    dz0: float
    dz_rate: float      # m/s
    swing_amp: float    # rad
    swing_phase: float  # rad

    def at(self, tk: float, rope_length: float):
        """(d, ψ, hook, A1, A2, swing) at `tk` [s] after the sequence's first frame."""
        d = float(np.clip(self.d0 + self.d_rate * tk, 1.2, 1.9))
        psi = self.psi0 + self.psi_rate * tk
        hook = self.hook0 + self.drift * tk
        a1, a2 = attachments_for(hook, d, psi, rope_length)
        a2 = a2 + [0.0, 0.0, float(np.clip(self.dz0 + self.dz_rate * tk, -0.15, 0.15))]
        swing = self.swing_amp * math.sin(self.swing_phase + math.pi * tk)
        return d, psi, hook, a1, a2, swing


def plane_yaw(a1, a2, swing):
    """Yaw of the swung rope plane: the vertical plane's normal turned by `swing` about A1->A2."""
    u = (a2 - a1) / np.linalg.norm(a2 - a1)
    n0 = np.cross(u, [0.0, 0.0, 1.0])
    n0 /= np.linalg.norm(n0)
    n = n0 * math.cos(swing) + np.cross(u, n0) * math.sin(swing)
    trace = np.cross(n, [0.0, 0.0, 1.0])
    trace *= np.sign(trace @ (a1 - a2))
    return math.atan2(-trace[0], trace[1])


def image_share(cam: SyntheticCamera, T: np.ndarray, ground_xy, radius: float, n: int = 48) -> float:
    """Share of the image a flat disc of `radius` [m] on the water at `ground_xy` covers (its projected
    outline's area, clipped to the image by clipping the outline's points)."""
    th = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    pts = np.column_stack([ground_xy[0] + radius * np.cos(th), ground_xy[1] + radius * np.sin(th), np.zeros(n)])
    uvz = cam._project(pts, T)
    if np.any(uvz[:, 2] <= 0):
        return 1.0
    u = np.clip(uvz[:, 0], 0, cam.s.width)
    v = np.clip(uvz[:, 1], 0, cam.s.height)
    area = 0.5 * abs(float(u @ np.roll(v, 1) - v @ np.roll(u, 1)))
    return area / (cam.s.width * cam.s.height)


def radius_for_share(cam: SyntheticCamera, T: np.ndarray, ground_xy, share: float) -> float:
    """The radius [m] of a flat disc on the water at `ground_xy` that covers `share` of the image."""
    lo, hi = 0.005, 2.0
    for _ in range(30):
        mid = math.sqrt(lo * hi)
        if image_share(cam, T, ground_xy, mid) < share:
            lo = mid
        else:
            hi = mid
    return math.sqrt(lo * hi)


@dataclass(frozen=True)
class _Look:
    rope_length: float = L_DEFAULT
    rope_rgb: tuple | None = None
    rope_diameter: float | None = None
    water_rgb: tuple | None = None
    ripple: float = 0.08
    litter_rgb: tuple = (215.0, 30.0, 26.0)


_LOOKS = {
    "rope_3m": _Look(3.0, (165.0, 18.0, 30.0), 0.012, (48.0, 84.0, 70.0), 0.15, (190.0, 24.0, 40.0)),
    "thick_rope": _Look(L_DEFAULT, (225.0, 60.0, 20.0), 0.020, (28.0, 40.0, 52.0), 0.05, (230.0, 25.0, 35.0)),
    "litter_capture": _Look(3.0, (165.0, 18.0, 30.0), 0.012, (48.0, 84.0, 70.0), 0.15, (200.0, 22.0, 30.0)),
}


def _yaw_for_share(cam: SyntheticCamera, d: float, psi: float, hook, L: float, share: float, sign: float) -> float:
    """The camera's yaw offset [rad] (towards `sign`) at which `share` of the rope the nominal view shows
    is still in the image (bisection on the geometric share)."""
    a1, a2 = attachments_for(hook, d, psi, L)
    nominal = cam.rope_in_view(cam.camera_pose(robot1_position(a1), psi), a1, a2, L)
    lo, hi = 0.0, math.radians(90.0)
    for _ in range(20):
        mid = 0.5 * (lo + hi)
        seen = cam.rope_in_view(cam.camera_pose(robot1_position(a1), psi + sign * mid), a1, a2, L)
        if seen / max(nominal, 1e-9) > share:
            lo = mid
        else:
            hi = mid
    return sign * 0.5 * (lo + hi)


def render_sequence(name: str, n_frames: int = 12, seed: int = 0, cameras: dict | None = None) -> Sequence:
    """The named sequence (module docstring): `n_frames` at 30 Hz. `cameras` caches SyntheticCameras
    by rope diameter (building one costs ~50 ms)."""
    if name not in SEQUENCES:
        raise ValueError(f"unknown hard-set sequence {name!r}; known: {', '.join(SEQUENCES)}")
    look = _LOOKS.get(name, _Look())
    cameras = {} if cameras is None else cameras
    key = look.rope_diameter
    if key not in cameras:
        from perception.settings import PerceptionSettings
        import dataclasses

        ps = PerceptionSettings()
        if key is not None:
            ps = ps.replace(synthetic=dataclasses.replace(ps.synthetic, rope_diameter=key))
        cameras[key] = SyntheticCamera(ps)
    cam = cameras[key]
    L = look.rope_length
    rng = np.random.default_rng([seed, SEQUENCES.index(name)])
    dt = 1.0 / 30.0
    t0 = 1000.0 * (1 + SEQUENCES.index(name)) + 100.0 * seed
    d0, d_rate = rng.uniform(1.3, 1.8), rng.uniform(-0.3, 0.3)
    psi0, psi_rate = rng.uniform(-math.pi, math.pi), math.radians(rng.uniform(-15, 15))
    hook0 = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), HOOK_Z])
    heading, speed = rng.uniform(-math.pi, math.pi), rng.uniform(0.0, 0.3)
    drift = speed * np.array([math.cos(heading), math.sin(heading), 0.0])
    dz0, dz_rate = rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1)
    swing_amp, swing_phase = math.radians(rng.uniform(0, 8)), rng.uniform(0, 2 * math.pi)
    gps = rng.normal(size=3)
    gps *= GPS_ERROR / np.linalg.norm(gps)
    yaw_off = 0.0
    side = rng.choice([-1.0, 1.0]) if name == "litter_capture" else 1.0  # (no draw for the others: as before)
    if name in ("litter_only", "no_rope"):
        yaw_off = math.radians(110.0) * rng.choice([-1.0, 1.0])
    elif name == "out_of_view_part":
        yaw_off = _yaw_for_share(cam, d0, psi0, hook0, L, rng.uniform(0.2, 0.45), rng.choice([-1.0, 1.0]))
    elif name == "camera_yawed":
        yaw_off = math.radians(rng.uniform(15.0, 30.0)) * rng.choice([-1.0, 1.0])
    share = {"litter_lowest_1": 0.01, "litter_lowest_3": 0.03, "litter_lowest_5": 0.05, "litter_lowest_10": 0.10,
             "litter_beyond": 0.05, "occluded_full_litter": 0.05, "litter_only": 0.05, "rope_3m": 0.05,
             "thick_rope": 0.05, "no_rope": 0.0, "litter_capture": CAPTURE["share"]}.get(name, 0.03)
    glare_spots = [(rng.uniform(0.15, 0.85), rng.uniform(0.3, 0.9), rng.uniform(25, 70)) for _ in range(3)]
    # on the rope in view (the camera sees its arc from ~0.5, the lowest point, to ~0.8 of the way to A2)
    glare_on_rope = [(rng.uniform(0.55, 0.75), rng.uniform(20, 35)) for _ in range(2)]  # (arc share, radius px)
    samples = []
    radius = None
    motion = Motion(d0, d_rate, psi0, psi_rate, hook0, drift, dz0, dz_rate, swing_amp, swing_phase)
    for k in range(n_frames):
        tk = k * dt
        _, psi, hook, a1, a2, swing = motion.at(tk, L)
        y_t = tool_y_axis(psi)
        x_t = np.array([math.cos(psi), math.sin(psi), 0.0])
        T = cam.camera_pose(robot1_position(a1), psi + yaw_off)
        g = hook[:2]
        if name == "litter_only":  # in front of the turned camera, 1.2 m away on the water
            look_dir = np.array([math.cos(psi + yaw_off - math.pi / 2), math.sin(psi + yaw_off - math.pi / 2)])
            g = a1[:2] + 1.3 * look_dir
        if name == "litter_beyond":
            g = g - 0.25 * y_t[:2]
        if name == "litter_capture":
            g = g - CAPTURE["beyond"] * y_t[:2] + CAPTURE["side"] * side * x_t[:2]
        litter: list = []
        if share > 0 and name != "no_rope":
            if radius is None:
                radius = radius_for_share(cam, T, g, share)
            # a floating bag or sheet, 4 cm high (its top 2.8 cm above the water): 5 cm below the rope
            if name == "litter_capture":  # a crate or a buoy: as tall as `height` x its radius
                litter.append(Blob.floating(g, (radius, radius, CAPTURE["height"] * radius), yaw=psi, rgb=look.litter_rgb))
            else:
                litter.append(Blob.floating(g, (radius, 0.8 * radius, 0.02), yaw=psi, rgb=look.litter_rgb))
        if name == "two_litter":
            litter.append(Blob.floating(g + 0.35 * y_t[:2] + 0.05 * x_t[:2], (0.09, 0.035, 0.035), yaw=psi + 0.3,
                                        rgb=look.litter_rgb))
        occluders = []
        if name == "occluded_part":  # a grey float 0.35 m in front of the rope's middle, between it and the camera
            mid = 0.5 * (a1 + a2) - [0.0, 0.0, 0.3]
            cam_o = T[:3, 3]
            c = cam_o + 0.55 * (mid - cam_o)
            occluders.append(Blob(tuple(c), (0.12, 0.12, 0.12), 0.0, (120.0, 130.0, 125.0)))
        glare = []
        if name == "glare":
            glare = [(fu * cam.s.width, fv * cam.s.height, r) for fu, fv, r in glare_spots]
            on_rope = rope_points(a1, a2, L, n=101, swing=swing)
            for frac, r in glare_on_rope:  # on the rope's image: it is washed out there
                u, v, _ = cam._project(on_rope[int(frac * 100)][None], T)[0]
                glare.append((u, v, r))
        show_rope = name != "occluded_full_litter"
        frame = cam.render(T, a1, a2, L, litter=litter, background="water", rng=rng,
                           swing=swing, t=t0 + tk, show_rope=show_rope, occluders=occluders, glare=glare,
                           rope_rgb=look.rope_rgb, water_rgb=look.water_rgb, ripple=look.ripple)
        labels = cam.last_labels
        # the share of the rope in view, relative to what the camera sees of it in the nominal pose
        # (looking along the rope, nothing in the way): ~40 % of the rope, the part near robot 2 is
        # out of view at 45° down
        nominal = cam.rope_in_view(cam.camera_pose(robot1_position(a1), psi), a1, a2, L, swing=swing)
        seen = cam.rope_in_view(T, a1, a2, L, swing=swing, labels=labels) if show_rope else 0.0
        in_view = min(seen / nominal, 1.0) if nominal > 0 else 0.0
        truth = true_shape(a1, a2, L, swing=swing, psi=plane_yaw(a1, a2, swing))
        frame.a2 = frame.a2 + gps  # what the estimator is told: robot 2's GPS
        samples.append(Sample(frame, truth, in_view, float(np.mean(labels == 2)), labels))
    return Sequence(name, L, samples)


def render_all(n_frames: int = 12, seed: int = 0, names=SEQUENCES) -> list[Sequence]:
    cams: dict = {}
    return [render_sequence(n, n_frames, seed, cams) for n in names]


@dataclass
class SequenceScore:
    name: str
    frames: int = 0
    with_rope: int = 0  # any of the rope in view
    half_in_view: int = 0  # at least half of the rope in view
    flagged: int = 0  # not ok, endpoints only or low quality
    good_but_wrong: int = 0
    good_half: int = 0  # good estimates among the frames with at least half of the rope in view
    psi_err: list = field(default_factory=list)  # [deg] of the good estimates
    a_err: list = field(default_factory=list)  # [%]
    ms: list = field(default_factory=list)

    @property
    def good_share(self) -> float:
        """Share of the frames with at least half of the rope in view that gave a good estimate."""
        return self.good_half / self.half_in_view if self.half_in_view else float("nan")

    def line(self) -> str:
        gs = self.good_share
        p95 = lambda v: f"{np.percentile(v, 95):6.2f}" if v else "   n/a"  # noqa: E731
        return (f"{self.name:<22} frames {self.frames:3d}  rope {self.with_rope:3d}  half {self.half_in_view:3d}  "
                f"flagged {self.flagged:3d}  good-but-wrong {self.good_but_wrong:2d}  "
                f"good/half {'  n/a' if math.isnan(gs) else f'{100 * gs:5.1f}'} %  "
                f"psi p95 {p95(self.psi_err)} deg  a p95 {p95(self.a_err)} %")


def is_good(est) -> bool:
    """An estimate the servo acts on: ok, from rope points, not flagged as low quality."""
    return bool(est.ok) and not est.endpoints_only and not getattr(est, "low_quality", False)


def score_one(sc: SequenceScore, est, sample: Sample) -> None:
    sc.frames += 1
    has_rope = sample.rope_in_view > 0.0
    sc.with_rope += has_rope
    half = sample.rope_in_view >= 0.5
    sc.half_in_view += half
    sc.ms.append(float(est.ms))
    good = is_good(est)
    if not good:
        sc.flagged += 1
        return
    sc.good_half += half
    if not has_rope:
        sc.good_but_wrong += 1
        return
    dpsi = math.degrees(abs(float(wrap_angle(est.psi - sample.truth["psi"]))))
    da = 100.0 * abs(est.a / sample.truth["a"] - 1.0)
    if not (dpsi <= WRONG_PSI_DEG and da <= 100.0 * WRONG_A):
        sc.good_but_wrong += 1
    sc.psi_err.append(dpsi)
    sc.a_err.append(da)


def score(make_pipeline: Callable[[float], object], sequences: list[Sequence]) -> list[SequenceScore]:
    """Run a fresh pipeline (`make_pipeline(rope_length)`) over each sequence in order; one score each."""
    out = []
    for seq in sequences:
        pipe = make_pipeline(seq.rope_length)
        sc = SequenceScore(seq.name)
        for s in seq.samples:
            score_one(sc, pipe.process(s.frame), s)
        out.append(sc)
    return out


__all__ = ["SEQUENCES", "Sample", "Sequence", "SequenceScore", "render_sequence", "render_all", "score",
           "score_one", "is_good", "radius_for_share", "image_share"]
