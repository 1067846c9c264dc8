"""Benchmark: time to plan 30, 60, 120 and 240 s of trajectory at 50 Hz.

(a) the project's planner: planner.shape.plan_scenario, the whole pipeline (reference, vectorised
    per-step optimum, CasADi certification, robot trajectories), median of 3 runs;
(b) the straightforward baseline: one CasADi/IPOPT solve per time step of the paper's problem in its own
    variables (planner.shape.PerStepIpopt: solver built once, w_gr and d_max passed as parameters,
    warm-started from the previous step); only the optimisation is timed, the rest of the pipeline is free.

The baseline runs in full for 30, 60 and 120 s; for 240 s it is EXTRAPOLATED from its measured
time per step on the 120 s run (marked "EXTRAPOLATED"). Both solve the same per-step problems and
their separations are compared (max |Δd|).

Scenario: the hook sweeps along y at 0.5 m/s on the water (z = 0) and passes the litter half-way, so
the far ends sit on d_min and the middle has interior optima (the paper's experiments look like
this). A last row plans 120 s circling 1.5 m around the litter, where every step is interior (the
worst case for the certification solve), and one more plans the 120 s sweep with a separation rate
limit of 0.05 m/s (the coupled horizon problem; no baseline).

(c) whole processes: `mission plan` on the 120 s sweep written as a scenario file, next to the
    in-process time, and the per-step baseline as its own process (Python start, CasADi import,
    build, solve, write), both timed from the outside (wall and CPU). `--process` runs only this.

Run:  OMP_NUM_THREADS=1 .venv/bin/python bench/planner.py      (about a minute)
The planner's time is the median of 5 runs (the minimum is printed too: the machine may be shared).
Target: 120 s at 50 Hz in under 0.5 s, at least 20x faster than the baseline, linear in the horizon.
"""
from __future__ import annotations

import copy
import dataclasses
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import time_process  # noqa: E402
from planner.scenario import Scenario  # noqa: E402
from planner.shape import PerStepIpopt, plan_scenario  # noqa: E402

BASE = yaml.safe_load((Path(__file__).resolve().parents[1] / "config/scenarios/grass_straight.yaml").read_text())
RATE = 50.0
SPEED = 0.5


def sweep(duration: float) -> Scenario:
    return Scenario.from_dict(sweep_dict(duration))


def _reference(start: list[float], segment: dict) -> dict:
    """The shipped scenario with its hook reference replaced: one segment from `start`, at RATE."""
    d = copy.deepcopy(BASE)
    d["hook_reference"].update(rate_hz=RATE, start=start, segments=[segment])
    return d


def sweep_dict(duration: float) -> dict:
    """Along y at SPEED on the water, passing the litter half-way."""
    x, y = BASE["litter"][:2]
    return _reference([x, y - SPEED * duration / 2, 0.0], {"line": {"velocity": [0.0, SPEED, 0.0], "duration": duration}})


def circle(duration: float, radius: float = 1.5) -> Scenario:
    x, y = BASE["litter"][:2]
    angle = float(np.degrees(SPEED * duration / radius))
    return Scenario.from_dict(_reference([x + radius, y, 0.0],
                                         {"arc": {"center": [x, y], "speed": SPEED, "angle_deg": angle}}))


def time_planner(scenario: Scenario, repeats: int = 5):
    """(median, minimum) wall time [s] of plan_scenario, and the plan."""
    times, plan = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        plan = plan_scenario(scenario)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times), plan


def time_baseline(plan, steps: slice | None = None):
    w, dmax = plan.w_gr, plan.d_max
    if steps is not None:
        w, dmax = w[steps], dmax[steps]
    t0 = time.perf_counter()
    base = PerStepIpopt(plan.rope_length, plan.hook_length, plan.rope_mass, plan.d_min)
    _, d = base.solve_all(w, dmax)
    return time.perf_counter() - t0, d


#: The baseline as a whole process: start Python, import CasADi and the planner module, build the
#: per-step IPOPT problem, solve every step, write the separations. Its inputs (w_gr, d_max per step)
#: are handed over precomputed: the rest of the pipeline is free for the baseline, as in-process.
BASELINE_PROCESS = """
import json, sys
import numpy as np
from planner.shape import PerStepIpopt
a = json.load(open(sys.argv[1]))
base = PerStepIpopt(a["L"], a["L_hook"], a["m"], a["d_min"])
_, d = base.solve_all(np.asarray(a["w"]), np.asarray(a["d_max"]))
json.dump({"d": np.asarray(d).tolist()}, open(sys.argv[2], "w"))
"""


def whole_process(horizon: float = 120.0, repeats: int = 5) -> None:
    """`mission plan` as a user runs it, next to the in-process time, and the per-step IPOPT baseline
    timed the same way (a whole process). Targets: `mission plan` <= 0.25 s for 120 s at 50 Hz,
    >= 25x faster than the baseline process."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scenario = tmp / "sweep.yaml"
        scenario.write_text(yaml.safe_dump(sweep_dict(horizon)))
        t_in, t_in_min, plan = time_planner(sweep(horizon), repeats)
        wall, wall_min, cpu = time_process([sys.executable, "-m", "mission", "plan", str(scenario),
                                            "-o", str(tmp / "plan.json")], repeats, OMP_NUM_THREADS="1")
        inputs = tmp / "baseline.json"
        inputs.write_text(json.dumps({"L": plan.rope_length, "L_hook": plan.hook_length, "m": plan.rope_mass,
                                      "d_min": plan.d_min, "w": plan.w_gr.tolist(), "d_max": plan.d_max.tolist()}))
        b_wall, b_min, b_cpu = time_process([sys.executable, "-c", BASELINE_PROCESS, str(inputs),
                                             str(tmp / "d.json")], 1, warmup=False, OMP_NUM_THREADS="1")
        d_base = np.asarray(json.loads((tmp / "d.json").read_text())["d"])
    print(f"\nwhole process, {horizon:g} s at {RATE:g} Hz ({plan.n} steps), median of {repeats} (min; CPU user+sys; the baseline once):")
    print(f"  in-process plan_scenario      {t_in:6.3f} s (min {t_in_min:.3f})")
    print(f"  mission plan (process)        {wall:6.3f} s (min {wall_min:.3f}; CPU {cpu:.3f} s)   target <= 0.25 s")
    print(f"  per-step IPOPT (process)      {b_wall:6.3f} s (min {b_min:.3f}; CPU {b_cpu:.3f} s)")
    print(f"  speed-up of mission plan      {b_wall / wall:6.1f}x wall, {b_cpu / cpu:.1f}x CPU   target >= 25x; "
          f"max |Δd| {float(np.max(np.abs(d_base - plan.d))):.1e} m")


def main() -> None:
    plan_scenario(sweep(5.0))  # load CasADi's IPOPT plugin once, outside the measurements
    print(f"planning the rope shape at {RATE:g} Hz (OMP_NUM_THREADS should be 1)")
    print(f"{'horizon':>8} {'steps':>6} | {'planner':>9} {'(min)':>7} {'per step':>9} | {'baseline':>10} "
          f"{'per step':>9} | {'speed-up':>8} | {'max |Δd|':>9} | notes")
    per_step_baseline = None
    for horizon in (30.0, 60.0, 120.0, 240.0):
        t_plan, t_min, plan = time_planner(sweep(horizon))
        n = plan.n
        if horizon <= 120.0:
            t_base, d_base = time_baseline(plan)
            per_step_baseline = t_base / n
            diff = float(np.max(np.abs(d_base - plan.d)))
            note = "baseline run in full"
        else:
            t_base = per_step_baseline * n
            diff = float("nan")
            note = "baseline EXTRAPOLATED from the 120 s run"
        note += f"; {plan.solver['interior_steps']} interior steps, CasADi {plan.solver['casadi_status']}"
        print(f"{horizon:7.0f}s {n:6d} | {t_plan:8.3f}s {t_min:6.3f}s {t_plan / n * 1e6:7.1f}µs | {t_base:9.2f}s "
              f"{t_base / n * 1e3:7.2f}ms | {t_base / t_plan:7.0f}x | {diff:9.1e} | {note}")
    t_plan, t_min, plan = time_planner(circle(120.0))
    t_base, d_base = time_baseline(plan, slice(0, plan.n, 10))
    per = t_base / len(d_base)
    diff = float(np.max(np.abs(d_base - plan.d[::10])))
    print(f"{'120':>7}s {plan.n:6d} | {t_plan:8.3f}s {t_min:6.3f}s {t_plan / plan.n * 1e6:7.1f}µs | {per * plan.n:9.2f}s "
          f"{per * 1e3:7.2f}ms | {per * plan.n / t_plan:7.0f}x | {diff:9.1e} | circling the litter, all "
          f"{plan.solver['interior_steps']} steps interior; baseline EXTRAPOLATED from every 10th step")
    limited = sweep(120.0)
    limited.robots = dataclasses.replace(limited.robots, max_separation_rate=0.05)
    t_plan, t_min, plan = time_planner(limited, repeats=3)
    print(f"{'120':>7}s {plan.n:6d} | {t_plan:8.3f}s {t_min:6.3f}s {t_plan / plan.n * 1e6:7.1f}µs | {'-':>10} {'-':>9} | "
          f"{'-':>8} | {'-':>9} | with max_separation_rate 0.05 m/s: coupled IPOPT solve over "
          f"{plan.solver['window_steps']} steps, {plan.solver['casadi_iterations']} iterations")
    whole_process(120.0)


if __name__ == "__main__":
    if "--process" in sys.argv[1:]:
        plan_scenario(sweep(5.0))
        whole_process(120.0)
    else:
        main()
