"""Benchmark of the rope estimator, one core: the project's pipeline vs the straightforward baseline.

Both run on the same rendered 640x480 frames (grass; water with red litter; litter right under the
hook; and the hard set of perception.sources.hard_set: litter of the rope's colour of 1-10 % of the
image at the rope's lowest point, two pieces, the rope partly or fully hidden, partly out of view,
glare, the camera yawed, an independent 3.0 m rope, a thick rope), in one run, single-threaded (OMP_NUM_THREADS=1, cv2.setNumThreads(1)). The frames are short
sequences at 30 Hz (the rope moves and turns), processed in order as a camera delivers them: the
project's pipeline warm-starts each frame's anchor fit from the previous frame's (the count is printed).

- project  perception.pipeline.RopePipeline with the default settings (segmentation stride 4), the
           same with stride 2 (the default before issue 14's speed work) and without regions of
           interest (the whole image every frame);
- baseline the textbook version (DESIGN.md §5): HSV mask (two hue ranges, whole image), whole-image
           deprojection then the mask,
           open3d voxel grid, open3d generic RANSAC plane (no gate, no line constraint), and a CasADi
           IPOPT solver of the same weighted, length-banded fit built for every frame.

Prints per-stage and total p50/p95 [ms], the speed-up, the accuracy of each against the truth (the
servo's shape of the true attachments: a error %, ψ error °, frames captured by litter), and per
hard-set sequence: frames with the rope, frames flagged, frames reported good but wrong (|ψ error| >
5° or a error > 20 %). Targets (issue 14): project ≤ 2 ms p95 on this machine, ≥ 10x faster than the
baseline, no hard-set frame good but wrong. Run: ``OMP_NUM_THREADS=1 .venv/bin/python bench/perception.py``
(``make bench`` runs it with the others). Takes about a minute: every variant and the baseline run
on each frame in turn, the whole set of sequences REPEAT times.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import dataclasses  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import casadi as ca  # noqa: E402
import cv2  # noqa: E402
import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402

from perception.pipeline import RopePipeline  # noqa: E402
from perception.sources import hard_set  # noqa: E402
from perception.plane import yaw_roll  # noqa: E402
from perception.settings import PerceptionSettings, SegmentationSettings  # noqa: E402
from perception.sources.synthetic import SyntheticCamera, robot1_position, true_shape  # noqa: E402
from planner.frames import tool_y_axis, world_to_parabola, wrap_angle  # noqa: E402

cv2.setNumThreads(1)
L = 2.8
N_SEQUENCES = 4  # per scene kind
N_PER_SEQUENCE = 15  # frames per sequence (0.5 s at 30 Hz)
REPEAT = 3  # the project's pipeline runs the whole set of sequences this often (the statistics need samples)
N_HARD = 10  # frames per hard-set sequence
STRIDE = SegmentationSettings().stride
DEFAULT = f"project (stride {STRIDE})"  # the default settings: the verdict's variant


def render_frames():
    """Short sequences at camera rate (30 Hz), as a camera delivers them: the hook drifts, the rope
    turns, the robots' distance and robot 2's height change, the rope swings; litter floats in place
    (water) or stays right under the moving hook. Timestamps jump by 100 s between sequences (the
    estimator's warm start is dropped there)."""
    cam = SyntheticCamera()
    rng = np.random.default_rng(2024)
    frames = []
    dt = 1.0 / 30.0
    for kind in ("grass", "water_litter", "litter_under"):
        for _ in range(N_SEQUENCES):
            t0 = 100.0 * (len(frames) // N_PER_SEQUENCE + 1)
            d0, d_rate = rng.uniform(1.3, 1.8), rng.uniform(-0.3, 0.3)  # [m], [m/s]
            psi0, psi_rate = rng.uniform(-math.pi, math.pi), math.radians(rng.uniform(-15, 15))  # [rad], [rad/s]
            hook0 = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), 0.10])
            heading, speed = rng.uniform(-math.pi, math.pi), rng.uniform(0.0, 0.5)  # hook drift [m/s]
            drift = speed * np.array([math.cos(heading), math.sin(heading), 0.0])
            dz0, dz_rate = rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1)  # robot 2 higher or lower
            swing_amp, swing_phase = math.radians(rng.uniform(0, 8)), rng.uniform(0, 2 * math.pi)
            x0, y0 = np.array([math.cos(psi0), math.sin(psi0), 0.0]), tool_y_axis(psi0)
            g0 = hook0 * [1, 1, 0]
            if kind == "water_litter":
                fixed = [g0 + rng.uniform(-1.5, 1.5) * x0 + rng.uniform(-1, 1) * d0 * y0 for _ in range(6)]
            under = [rng.normal(0, 0.04, 2) for _ in range(3)] if kind == "litter_under" else []
            motion = hard_set.Motion(d0, d_rate, psi0, psi_rate, hook0, drift, dz0, dz_rate, swing_amp, swing_phase)
            for k in range(N_PER_SEQUENCE):
                tk = k * dt
                _, psi, hook, a1, a2, swing = motion.at(tk, L)
                x_t, y_t = np.array([math.cos(psi), math.sin(psi), 0.0]), tool_y_axis(psi)
                g = hook * [1, 1, 0]
                if kind == "water_litter":
                    litter = fixed
                else:
                    litter = [g + o[0] * x_t + o[1] * y_t for o in under]
                f = cam.render(cam.camera_pose(robot1_position(a1), psi), a1, a2, L, litter=litter,
                               background="grass" if kind == "grass" else "water", rng=rng, swing=swing,
                               t=t0 + tk)
                frames.append((kind, f, true_shape(a1, a2, L, swing=swing, psi=hard_set.plane_yaw(a1, a2, swing)), L, None))
    for seq in hard_set.render_all(N_HARD, seed=11):
        for sample in seq.samples:
            frames.append((seq.name, sample.frame, sample.truth, seq.rope_length, sample))
    return frames


def textbook_red_mask(rgb, seg):
    """The usual HSV red test at full resolution: two hue ranges (red wraps at 0/180), OR-ed. (The
    project's perception.segment.red_mask tests one range after a red/blue swap, on a stride and a region.)"""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    low = cv2.inRange(hsv, (0, seg.sat_min, seg.val_min), (seg.hue_low_max, 255, 255))
    high = cv2.inRange(hsv, (seg.hue_high_min, seg.sat_min, seg.val_min), (180, 255, 255))
    return cv2.bitwise_or(low, high)


class Baseline:
    """The straightforward pipeline, stage by stage (no gate, generic RANSAC, solver built per frame)."""

    def __init__(self, settings: PerceptionSettings):
        self.s = settings
        self.stage_ms: dict[str, float] = {}

    def process(self, frame, L=L):
        s, clock, st = self.s, time.perf_counter, {}
        c0 = clock()
        mask = textbook_red_mask(frame.rgb, s.segmentation)  # full resolution
        c1 = clock()
        h, w = frame.depth.shape
        u, v = np.meshgrid(np.arange(w), np.arange(h))
        z = frame.depth.astype(np.float64) * frame.depth_scale
        K = frame.K
        cloud = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], -1)  # every pixel
        sel = (mask > 0) & (z > s.depth_min) & (z < s.depth_max)
        pts_c = cloud[sel]
        c2 = clock()
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts_c)).voxel_down_sample(s.voxel_size)
        pcd.transform(frame.T_world_camera)
        pts = np.asarray(pcd.points)
        c3 = clock()
        both = np.vstack([pts, frame.a1[None], frame.a2[None]])
        o3d.utility.random.seed(0)
        psi, rope = float("nan"), both
        if len(both) >= 3:  # (a frame without red points: A1 and A2 alone define no plane)
            model, inl = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(both)).segment_plane(s.gate.plane_tol, 3, 1000)
            try:
                _, psi, _roll = yaw_roll(np.array(model[:3]), frame.a1, frame.a2)
            except ValueError:  # a horizontal plane (the water): no yaw at all
                psi = float("nan")
            rope = both[np.asarray(inl, int)]
        c4 = clock()
        a = b = c = float("nan")
        if math.isfinite(psi):
            P = world_to_parabola(rope, frame.a1, psi)
            y_b, z_b = world_to_parabola(frame.a2[None], frame.a1, psi)[0, 1:]
            y = np.r_[0.0, P[:, 1], y_b]
            zz = np.r_[0.0, P[:, 2], z_b]
            wt = np.r_[s.weights.w_m, np.full(len(P), s.weights.w_d), s.weights.w_p]
            x = ca.MX.sym("x", 3)
            obj = ca.sum1(ca.DM(wt) * (x[0] * ca.DM(y) ** 2 + x[1] * ca.DM(y) + x[2] - ca.DM(zz)) ** 2)
            F = lambda q: q * ca.sqrt(1 + q**2) + ca.asinh(q)  # noqa: E731
            g = (F(x[1]) - F(x[1] + 2 * x[0] * y_b)) / (4 * x[0])
            solver = ca.nlpsol("fit", "ipopt", {"x": x, "f": obj, "g": g},
                               {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes"})
            r = solver(x0=[1.0, -y_b, 0.0], lbx=[1e-6, -ca.inf, -ca.inf], ubx=[ca.inf] * 3,
                       lbg=s.length_band[0] * L, ubg=s.length_band[1] * L)
            a, b, c = (float(v) for v in np.array(r["x"]).ravel())
        c5 = clock()
        for name, (t0, t1) in zip(("segment", "deproject", "voxel", "plane", "fit"),
                                  ((c0, c1), (c1, c2), (c2, c3), (c3, c4), (c4, c5))):
            st[name] = (t1 - t0) * 1e3
        self.stage_ms = st
        return a, psi, (c5 - c0) * 1e3


class _Tally:
    """One variant's figures over the run: per-frame wall and CPU times [ms], stage times, accuracy rows."""

    def __init__(self):
        self.totals, self.cpu, self.stages, self.rows = [], [], {}, []
        self.warm = self.plane_warm = self.roi = self.retried = 0

    def add(self, ms, cpu_ms, stage_ms, row):
        self.totals.append(ms)
        self.cpu.append(cpu_ms)
        for k, v in stage_ms.items():
            self.stages.setdefault(k, []).append(v)
        if row is not None:
            self.rows.append(row)


def pct(values, q):
    return float(np.percentile(values, q))


def report(name, totals, stages):
    print(f"  {name:<22} total p50 {pct(totals, 50):7.2f} ms   p95 {pct(totals, 95):7.2f} ms")
    for stage, vals in stages.items():
        print(f"      {stage:<12} p50 {pct(vals, 50):7.3f}   p95 {pct(vals, 95):7.3f}")


def accuracy(name, rows):
    a = np.array([abs(r[0]) for r in rows])
    p = np.array([r[1] for r in rows])
    finite = np.isfinite(a) & np.isfinite(p)
    captured = int(np.sum(~finite | (a > 10) | (p > 1.0)))
    af, pf = a[finite], p[finite]
    print(f"  {name:<22} a error p50/p95 {pct(af, 50) if len(af) else float('nan'):6.2f}/"
          f"{pct(af, 95) if len(af) else float('nan'):6.2f} %   psi error p95 "
          f"{pct(pf, 95) if len(pf) else float('nan'):7.3f} deg   captured/failed {captured}/{len(rows)}")


def main() -> None:
    t_start = time.perf_counter()
    load0 = os.getloadavg()[0]
    print(f"rope estimator benchmark: 640x480, one core (OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, "
          f"cv2 threads {cv2.getNumThreads()})")
    frames = render_frames()
    print(f"  rendered {len(frames)} frames (grass, water + litter, litter under the hook; hard set: "
          f"{len(hard_set.SEQUENCES)} sequences of {N_HARD})")
    variants = {
        DEFAULT: RopePipeline(PerceptionSettings(rope_length=L)),
        "project (stride 2)": RopePipeline(PerceptionSettings(rope_length=L, segmentation=SegmentationSettings(stride=2))),
        f"project (stride {STRIDE}, no ROI)": RopePipeline(PerceptionSettings(
            rope_length=L, segmentation=SegmentationSettings(roi_margin_px=0))),
    }
    base = Baseline(PerceptionSettings(rope_length=L))
    runs = {name: _Tally() for name in (*variants, "baseline")}
    # each variant reads its own copy of the images: none finds a frame in the cache because another
    # variant has just read it (a camera's frame arrives fresh in memory)
    copies = {name: [dataclasses.replace(f, rgb=f.rgb.copy(), depth=f.depth.copy()) for _, f, *_ in frames]
              for name in runs}
    for pipe in variants.values():
        for _, f, *_ in frames[:5]:
            pipe.process(f)  # warm-up
    # a pipeline per variant and rope length (the hard set's independent rope is 3.0 m)
    pipes = {(name, length): (pipe if length == L else pipe.with_rope_length(length))
             for name, pipe in variants.items() for length in sorted({f[3] for f in frames})}
    hard_scores = {name: {} for name in variants}
    order = list(runs)
    shuffle = np.random.default_rng(5)
    for rep in range(REPEAT):
        for pipe in pipes.values():
            pipe.reset()  # each pass starts cold, as at camera start
        # in order, a sequence as the camera delivers it; every variant and the baseline on each frame in
        # turn, in a random order, so that a change of the machine's speed during the run (a shared
        # machine) and what the one before leaves in the caches affect all alike
        for i, (kind, _, truth, length, sample) in enumerate(frames):
            if i and kind != frames[i - 1][0]:
                for pipe in pipes.values():
                    pipe.reset()  # a new sequence: a new scene
            for name in shuffle.permutation(order):
                f = copies[name][i]
                c0 = time.thread_time()
                if name == "baseline":
                    a, psi, ms = base.process(f, length)
                    runs[name].add(ms, (time.thread_time() - c0) * 1e3, base.stage_ms,
                                   (100 * (a / truth["a"] - 1) if math.isfinite(a) else float("nan"),
                                    math.degrees(abs(wrap_angle(psi - truth["psi"]))) if math.isfinite(psi) else float("nan"))
                                   if rep == 0 and (sample is None or sample.rope_in_view > 0) else None)
                    continue
                pipe = pipes[(name, length)]
                est = pipe.process(f)
                # accuracy over the frames with a rope and a good estimate (a flagged one is not used)
                acc = (rep == 0 and est.good and (sample is None or sample.rope_in_view > 0))
                runs[name].add(est.ms, (time.thread_time() - c0) * 1e3, pipe.debug.stage_ms,
                               (100 * (est.a / truth["a"] - 1), math.degrees(abs(wrap_angle(est.psi - truth["psi"]))))
                               if acc else None)
                if rep == 0 and sample is not None:
                    hard_set.score_one(hard_scores[name].setdefault(kind, hard_set.SequenceScore(kind)), est, sample)
                anchor, plane, tally = pipe.debug.anchor, pipe.debug.plane, runs[name]
                tally.warm += anchor is not None and anchor.start == "warm"
                tally.plane_warm += plane is not None and plane.warm
                tally.roi += pipe.debug.roi is not None
                tally.retried += pipe.debug.retried_whole
    for name in variants:
        t = runs[name]
        print(f"  {name}: warm-started anchor fit on {t.warm}/{len(t.totals)} frames, plane on {t.plane_warm}; "
              f"a region of interest segmented on {t.roi} (processed again whole: {t.retried})")
    results = {name: (t.totals, t.stages, t.rows, t.cpu) for name, t in runs.items()}

    print("\ntime per frame (wall clock; includes preemption by other processes on a shared machine)")
    for name, (tot, st, _, _) in results.items():
        report(name, tot, st)
    print("\nCPU time of the processing thread per frame (time.thread_time; excludes preemption)")
    for name, (_, _, _, c) in results.items():
        print(f"  {name:<22} p50 {pct(c, 50):7.2f} ms   p95 {pct(c, 95):7.2f} ms")
    b50, b95 = pct(results["baseline"][0], 50), pct(results["baseline"][0], 95)
    for name in variants:
        p50, p95 = pct(results[name][0], 50), pct(results[name][0], 95)
        c50, c95 = pct(results[name][3], 50), pct(results[name][3], 95)
        bc50, bc95 = pct(results["baseline"][3], 50), pct(results["baseline"][3], 95)
        print(f"  speed-up {name} vs baseline: wall p50 {b50 / p50:5.1f}x  p95 {b95 / p95:5.1f}x   "
              f"CPU p50 {bc50 / c50:5.1f}x  p95 {bc95 / c95:5.1f}x")
    print("\naccuracy against the truth (the servo's shape of the true attachments: the parabola of length L); "
          "the project's over its good estimates on frames with the rope")
    for name, (_, _, r, _) in results.items():
        accuracy(name, r)
    for name in variants:
        print(f"\nhard set, {name} (frames with the rope, with at least half of it in view, flagged, good but wrong)")
        for sc in hard_scores[name].values():
            print("  " + sc.line())
        wrong = sum(sc.good_but_wrong for sc in hard_scores[name].values())
        half = sum(sc.half_in_view for sc in hard_scores[name].values())
        good = sum(sc.good_half for sc in hard_scores[name].values())
        print(f"  total: good but wrong {wrong}; good on {good}/{half} frames with at least half of the rope in view "
              f"({100 * good / max(half, 1):.1f} %)")
    load = os.getloadavg()[0]
    print(f"\nbenchmark took {time.perf_counter() - t_start:.0f} s; 1-min load average at the end {load:.1f} "
          f"on {os.cpu_count()} cores (at the start {load0:.1f})")
    # the verdict on the default settings' variant (issue 14's targets)
    name = DEFAULT
    p95 = pct(results[name][0], 95)
    speed50 = pct(results["baseline"][0], 50) / pct(results[name][0], 50)
    speed95 = pct(results["baseline"][0], 95) / p95
    scores = hard_scores[name].values()
    wrong = sum(sc.good_but_wrong for sc in scores)
    half = sum(sc.half_in_view for sc in scores)
    good = sum(sc.good_half for sc in scores)
    psi = np.concatenate([sc.psi_err for sc in scores])
    a = np.concatenate([sc.a_err for sc in scores])
    no_rope_fits = sum(sc.frames - sc.flagged for sc in scores if sc.with_rope == 0)
    checks = {"p95 <= 2 ms": p95 <= 2.0, "speed-up >= 10x": min(speed50, speed95) >= 10.0, "good but wrong 0": wrong == 0,
              "good >= 95 %": good >= 0.95 * half, "no-rope frames flagged": no_rope_fits == 0,
              "psi p95 <= 0.5 deg": pct(psi, 95) <= 0.5, "a p95 <= 5 %": pct(a, 95) <= 5.0}
    quiet = max(load, load0) <= 0.75 * (os.cpu_count() or 1)
    failed = [k for k, ok in checks.items() if not ok]
    print(f"VERDICT {'PASS' if not failed else 'FAIL (' + ', '.join(failed) + ')'}: {name} p95 {p95:.2f} ms "
          f"(p50 {pct(results[name][0], 50):.2f}; CPU p50 {pct(results[name][3], 50):.2f}, p95 "
          f"{pct(results[name][3], 95):.2f}), {min(speed50, speed95):.1f}x the baseline; hard set good but wrong "
          f"{wrong}, good {good}/{half}, psi p95 {pct(psi, 95):.3f} deg, a p95 {pct(a, 95):.2f} %"
          + ("" if quiet else f" -- UNDER LOAD (load {max(load, load0):.1f} on {os.cpu_count()} cores): "
                                "the times are not this machine's; re-measure quiet"))


if __name__ == "__main__":
    main()
