"""Benchmark: how much faster than real time `mission simulate --fast` flies a mission.

Measured: simulated seconds (take-off, transit, the plan, the margin) per wall-clock second for the
paper's water channel and grass scenarios and the river (config/scenarios), with
  (a) the exact-model rope estimate with noise (``--no-camera``: the Monte Carlo setting), the river
      also with re-planning in flight (robot 1's litter view, the tracker, the ground's replanner), and
  (b) the synthetic camera (320x240 ray-traced RGB-D) + the rope pipeline at 30 Hz, water channel only,
plus the wall time of a small ablation (water channel, w = 0 and 1.0, 2 runs each), and where the
time of one no-camera flight goes (cProfile, the top functions by own time).

Run:  OMP_NUM_THREADS=1 .venv/bin/python bench/sim_fast.py        (about a minute)
Target (issue 15): (a) >= 100x real time, so that a 1000-run campaign of a 30 s mission takes minutes.
The best of 3 runs is printed (the machine is shared).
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


def speed(path: Path, camera: bool, repeats: int, replan: bool = False) -> tuple[float, float, str]:
    sc = load_scenario(path)
    plan = plan_scenario(sc)
    best, sim, outcome = float("inf"), 0.0, ""
    for _ in range(repeats):
        t = time.perf_counter()
        rec = run_fast(sc, plan, options=FastOptions(camera=camera, replan=replan))
        best = min(best, time.perf_counter() - t)
        sim, outcome = rec.meta["sim_time"], rec.meta["outcome"]
    return sim, best, outcome


def main() -> None:
    scen = ROOT / "config" / "scenarios"
    print(f"{'scenario':<24} {'estimate':<22} {'simulated':>9} {'wall':>7} {'speed':>8}  outcome")
    for name in ("water_channel", "grass_straight", "grass_semicircle", "river"):
        sim, wall, out = speed(scen / f"{name}.yaml", camera=False, repeats=3)
        print(f"{name:<24} {'exact model + noise':<22} {sim:8.1f}s {wall:6.2f}s {sim / wall:7.1f}x  {out}")
    sim, wall, out = speed(scen / "river.yaml", camera=False, repeats=3, replan=True)
    print(f"{'river':<24} {'+ litter view, replan':<22} {sim:8.1f}s {wall:6.2f}s {sim / wall:7.1f}x  {out}")
    sim, wall, out = speed(scen / "water_channel.yaml", camera=True, repeats=1)
    print(f"{'water_channel':<24} {'camera 320x240 30 Hz':<22} {sim:8.1f}s {wall:6.2f}s {sim / wall:7.1f}x  {out}")
    sc = load_scenario(scen / "water_channel.yaml")
    t = time.perf_counter()
    res = run_ablation(sc, plan_scenario, [0.0, 1.0], [True], runs=2, seed=1)
    wall = time.perf_counter() - t
    print(f"ablation water_channel w=0,1 x 2 runs: {len(res)} flights in {wall:.1f} s "
          f"({wall / len(res):.2f} s per flight, planning included)")
    profile(scen / "water_channel.yaml")


def profile(path: Path, top: int = 12) -> None:
    """Where one no-camera flight spends its time (own time per function)."""
    import cProfile
    import pstats

    sc = load_scenario(path)
    plan = plan_scenario(sc)
    prof = cProfile.Profile()
    prof.enable()
    run_fast(sc, plan, options=FastOptions(camera=False))
    prof.disable()
    stats = pstats.Stats(prof)
    total = sum(v[2] for v in stats.stats.values())
    rows = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:top]
    print(f"profile of one {path.stem} flight without the camera ({total:.2f} s of own time under cProfile):")
    for (file, line, name), (_, calls, own, _cum, _) in rows:
        where = f"{Path(file).parent.name}/{Path(file).name}:{line}({name})"
        print(f"  {100 * own / total:5.1f} %  {calls:8d} calls  {where}")


if __name__ == "__main__":
    main()
