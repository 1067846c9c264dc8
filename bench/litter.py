"""Benchmark of the floating litter: what detecting it adds to robot 1's camera frame, how well it is
located, and what tracking it costs, on one core (OMP_NUM_THREADS=1, cv2.setNumThreads(1)).

Frames: 640x480 renders of the simulator's camera (perception.sources.synthetic) at 30 Hz, the rope
moving, processed in order by the rope estimator (perception.pipeline: after the first frame it
segments only its rope's region); each frame then by the litter detector (perception.litter):

- ``none``        no litter (the usual frame: the detector's cost when there is nothing);
- ``near``        a piece within 0.3 m of the hook (it shows in the estimator's not-rope blobs);
- ``away``        a piece 0.6 m from the rope (outside the estimator's region: the detector's own
                  coarse search finds it);
- ``two``         both.

Prints the detector's cost per frame p50/p95 [ms] (wall clock and the thread's CPU time) next to the
rope estimator's, the pieces found of those in view and the false detections (fp), the location error against the truth p50/p95/max [cm] with depth and with the ray
meeting the water (depth off), the share of the truth inside the reported 99 % ellipse, and the
tracker's update cost [µs] with 1, 3 and 10 pieces. Target (issue 15): detection adds <= 10 % to the
rope estimator's p50 on frames with litter, ~0 without. Run: ``OMP_NUM_THREADS=1 .venv/bin/python
bench/litter.py`` (``make bench`` runs it with the others); takes ~30 s quiet.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from mission.litter_tracker import LitterObservation, LitterTracker  # noqa: E402
from perception.litter import LitterDetectorSettings, detector_for  # noqa: E402
from perception.pipeline import RopePipeline  # noqa: E402
from perception.settings import PerceptionSettings  # noqa: E402
from perception.sources.synthetic import SyntheticCamera, attachments_for, robot1_position  # noqa: E402
from planner.frames import tool_y_axis  # noqa: E402

cv2.setNumThreads(1)
L = 2.8
N_FRAMES = 60          # per scene kind and sequence (2 s at 30 Hz)
N_SEQUENCES = 2


def pct(v, q):
    return float(np.percentile(v, q)) if len(v) else math.nan


KINDS = ("none", "near", "away", "two")


def in_view(cam, T, p, radius: float = 0.05) -> bool:
    """Whether any of the piece (a sphere of `radius` [m] on the water at `p`) projects into the image."""
    u, v, z = cam._project(np.array([[p[0], p[1], 0.02]]), T)[0]
    r = radius * cam.s.fx / z if z > 0 else 0.0
    return bool(z > 0 and -r <= u < cam.s.width + r and -r <= v < cam.s.height + r)


def sequence(cam, kind: str, seed: int):
    """(frame, truths (K, 2) of the pieces in view) of one sequence: the hook drifting, the rope turning."""
    rng = np.random.default_rng([seed, KINDS.index(kind)])
    psi0, hook0 = rng.uniform(-math.pi, math.pi), np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), 0.08])
    drift = rng.uniform(-0.2, 0.2, 2)
    for k in range(N_FRAMES):
        t = k / 30.0
        psi = psi0 + 0.1 * t
        hook = hook0 + [*(0.1 * t * np.array([math.cos(psi), math.sin(psi)])), 0.0]
        a1, a2 = attachments_for(hook, 1.5, psi, L)
        x_t, y_t = np.array([math.cos(psi), math.sin(psi)]), tool_y_axis(psi)[:2]
        pieces = []
        if kind in ("near", "two"):
            pieces.append(hook[:2] + 0.2 * x_t - 0.1 * y_t + drift * t)
        if kind in ("away", "two"):
            pieces.append(hook[:2] - 0.6 * x_t - 0.5 * y_t + drift * t)
        T = cam.camera_pose(robot1_position(a1), psi)
        frame = cam.render(T, a1, a2, L, litter=[np.array([*p, 0.0]) for p in pieces], rng=rng, t=t)
        frame.t = t
        yield frame, np.array([p for p in pieces if in_view(cam, T, p)]).reshape(-1, 2)


def main() -> None:
    t_start = time.perf_counter()
    ps = PerceptionSettings()
    cam = SyntheticCamera(ps)
    with_depth = detector_for(ps)
    ray = detector_for(ps.replace(litter=LitterDetectorSettings(use_depth=False)))
    print(f"litter benchmark: 640x480, one core (OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, "
          f"cv2 threads {cv2.getNumThreads()}), {N_SEQUENCES} sequences x {N_FRAMES} frames per kind")
    print(f"\n{'kind':<6} {'estimator p50/p95 ms':>21} {'detector p50/p95 ms':>20} {'CPU p50':>8} "
          f"{'found':>7} {'fp':>4} {'depth err p50/p95/max cm':>25} {'in 99 %':>8}")
    ray_err: list[float] = []
    ray_in: list[bool] = []
    for kind in KINDS:
        est_ms, det_ms, det_cpu, errs, inside = [], [], [], [], []
        found = expected = false_pos = 0
        for seed in range(N_SEQUENCES):
            pipe = RopePipeline(ps)
            for frame, truths in sequence(cam, kind, seed):
                t0 = time.perf_counter()
                pipe.process(frame)
                t1 = time.perf_counter()
                c0 = time.thread_time()
                dets = with_depth.detect(frame, pipe.debug)
                c1 = time.thread_time()
                t2 = time.perf_counter()
                est_ms.append((t1 - t0) * 1e3)
                det_ms.append((t2 - t1) * 1e3)
                det_cpu.append((c1 - c0) * 1e3)
                expected += len(truths)
                for d in dets:
                    k = int(np.argmin(np.linalg.norm(truths - d.xy, axis=1))) if len(truths) else -1
                    if k < 0:
                        false_pos += 1
                        continue
                    e = d.xy - truths[k]
                    errs.append(float(np.linalg.norm(e)) * 100)
                    inside.append(float(e @ np.linalg.solve(d.cov, e)) <= 9.21)
                found += min(len(dets), len(truths))
                false_pos += max(len(dets) - len(truths), 0) if len(truths) else 0
                if kind == "two":
                    for d in (ray.detect(frame, pipe.debug) if len(truths) else ()):
                        k = int(np.argmin(np.linalg.norm(truths - d.xy, axis=1)))
                        e = d.xy - truths[k]
                        ray_err.append(float(np.linalg.norm(e)) * 100)
                        ray_in.append(float(e @ np.linalg.solve(d.cov, e)) <= 9.21)
        share = f"{found}/{expected}"
        err = (f"{pct(errs, 50):6.1f}/{pct(errs, 95):5.1f}/{max(errs):5.1f}" if errs else "-")
        ins = f"{100 * np.mean(inside):5.0f} %" if inside else "-"
        print(f"{kind:<6} {pct(est_ms, 50):10.2f}/{pct(est_ms, 95):6.2f}   {pct(det_ms, 50):9.3f}/{pct(det_ms, 95):6.3f}"
              f" {pct(det_cpu, 50):8.3f} {share:>7} {false_pos:>4} {err:>25} {ins:>8}")
    print(f"\nray meeting the water (depth off), kind 'two': error p50/p95/max {pct(ray_err, 50):.1f}/"
          f"{pct(ray_err, 95):.1f}/{max(ray_err):.1f} cm, in 99 % ellipse {100 * np.mean(ray_in):.0f} %")

    print("\ntracker update (one frame of observations), µs per call:")
    rng = np.random.default_rng(0)
    for n in (1, 3, 10):
        priors = [(rng.uniform(-5, 5, 2), 0.5) for _ in range(n)]
        tracker = LitterTracker(priors, t0=0.0)
        pos = np.array([p for p, _ in priors])
        times = []
        for k in range(1, 301):
            t = k / 30.0
            obs = [LitterObservation(t, p + 0.2 * t + rng.normal(0, 0.02, 2), np.eye(2) * 4e-4) for p in pos]
            c0 = time.perf_counter()
            tracker.update(obs, t)
            times.append((time.perf_counter() - c0) * 1e6)
        print(f"  {n:2d} pieces: p50 {pct(times, 50):7.1f} µs  p95 {pct(times, 95):7.1f} µs")
    print(f"\nbenchmark took {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
