"""Benchmark: how much faster than real time `mission simulate --fast` flies a mission.

Measured: simulated seconds (take-off, transit, the plan, the margin) per wall-clock second for the
paper's water channel and grass scenarios (config/scenarios), with
  (a) the exact-model rope estimate with noise (``--no-camera``: the Monte Carlo setting), and
  (b) the synthetic camera (320x240 ray-traced RGB-D) + the rope pipeline at 30 Hz, water channel only,
plus the wall time of a small ablation (water channel, w = 0 and 1.0, 2 runs each).

Run:  OMP_NUM_THREADS=1 .venv/bin/python bench/sim_fast.py        (about a minute)
Target: (a) >= 20x real time on this machine. The best of 3 runs is printed (the machine is shared).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mission.sim.ablation import run_ablation  # noqa: E402
from mission.sim.fast import FastOptions, run_fast  # noqa: E402
from planner.scenario import load_scenario  # noqa: E402
from planner.shape import plan_scenario  # noqa: E402


def speed(path: Path, camera: bool, repeats: int) -> tuple[float, float, str]:
    sc = load_scenario(path)
    plan = plan_scenario(sc)
    best, sim, outcome = float("inf"), 0.0, ""
    for _ in range(repeats):
        t = time.perf_counter()
        rec = run_fast(sc, plan, options=FastOptions(camera=camera))
        best = min(best, time.perf_counter() - t)
        sim, outcome = rec.meta["sim_time"], rec.meta["outcome"]
    return sim, best, outcome


def main() -> None:
    scen = ROOT / "config" / "scenarios"
    print(f"{'scenario':<24} {'estimate':<22} {'simulated':>9} {'wall':>7} {'speed':>8}  outcome")
    for name in ("water_channel", "grass_straight", "grass_semicircle"):
        sim, wall, out = speed(scen / f"{name}.yaml", camera=False, repeats=3)
        print(f"{name:<24} {'exact model + noise':<22} {sim:8.1f}s {wall:6.2f}s {sim / wall:7.1f}x  {out}")
    sim, wall, out = speed(scen / "water_channel.yaml", camera=True, repeats=1)
    print(f"{'water_channel':<24} {'camera 320x240 30 Hz':<22} {sim:8.1f}s {wall:6.2f}s {sim / wall:7.1f}x  {out}")
    sc = load_scenario(scen / "water_channel.yaml")
    t = time.perf_counter()
    res = run_ablation(sc, plan_scenario, [0.0, 1.0], [True], runs=2, seed=1)
    wall = time.perf_counter() - t
    print(f"ablation water_channel w=0,1 x 2 runs: {len(res)} flights in {wall:.1f} s "
          f"({wall / len(res):.2f} s per flight, planning included)")


if __name__ == "__main__":
    main()
