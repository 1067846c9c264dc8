"""Benchmark: campaign throughput, fast-simulation runs per minute on this machine with 1 and 2 workers.

The shipped river (config/scenarios/river.yaml) without the camera, re-planning on, the litter drawn
within its sweep radius of the prior: `mission simulate river --fast --replan on --runs N --workers K`
as mission.sim.campaign runs it (planning once, then N flights), on K worker processes, and on Dask's
local cluster when the campaign extra is installed. The results must not depend on K (checked here too).

Run:  OMP_NUM_THREADS=1 .venv/bin/python bench/campaign.py [RUNS]        (RUNS per setting, default 4)
Target: 2 workers >= 1.7x the runs per minute of 1 on an otherwise idle 2-core machine.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mission.sim.ablation import run_ablation  # noqa: E402
from mission.sim.campaign import dask_available  # noqa: E402
from mission.sim.fast import FastOptions, field_options  # noqa: E402
from planner.scenario import load_scenario  # noqa: E402
from planner.shape import plan_scenario  # noqa: E402


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 4
    sc = load_scenario(ROOT / "config" / "scenarios" / "river.yaml")
    opts = FastOptions(**field_options())
    t = time.perf_counter()
    plan_scenario(sc)
    plan_s = time.perf_counter() - t
    print(f"river, {runs} runs, re-planning on, no camera (planning once: {plan_s:.2f} s)")
    print(f"{'backend':<10} {'workers':>7} {'wall':>8} {'runs/min':>9} {'x real time':>12}  same results")
    reference = None
    cases = [("process", 1), ("process", 2)] + ([("dask", 2)] if dask_available() else [])
    for backend, k in cases:
        t = time.perf_counter()
        res = run_ablation(sc, plan_scenario, [sc.weights.w], [True], runs, seed=0, replan=[True], workers=k,
                           backend=backend, base_options=opts)
        wall = time.perf_counter() - t
        key = [{f: v for f, v in dataclasses.asdict(r).items() if f != "wall_time"} for r in res]
        reference = reference or key
        sim = sum(r.sim_time for r in res)
        print(f"{backend:<10} {k:>7} {wall:7.1f}s {60 * runs / wall:9.1f} {sim / wall:11.1f}x  {key == reference}")


if __name__ == "__main__":
    main()
