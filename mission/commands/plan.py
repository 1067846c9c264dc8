"""`mission plan SCENARIO.yaml -o PLAN.json [--plots DIR]`: plan the rope shape and both robots' trajectories.

Reads and validates the scenario (planner.scenario), plans it (planner.shape.plan_scenario), writes
the plan atomically (planner.plan.Plan.save) and, with --plots, PNG figures to check it. Infeasible
or bad input exits 2 with the cause and the key, and writes nothing.
"""
from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from mission.exitcodes import EXIT_FAILED, EXIT_OK
from planner.validate import InputError

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, help="scenario YAML file (config/scenarios/*.yaml)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="plan file to write (JSON)")
    parser.add_argument("--plots", type=Path, metavar="DIR", help="also write trajectories.png and timeseries.png here")


def run(args: argparse.Namespace) -> int:
    from planner.scenario import load_scenario
    from planner.shape import plan_scenario

    scenario = load_scenario(args.scenario)
    out: Path = args.output
    if out.exists() and out.is_dir():
        raise InputError("is a directory; give the plan file's name", source=out)
    start = time.perf_counter()
    plan = plan_scenario(scenario)
    elapsed = time.perf_counter() - start
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        digest = plan.save(out)
    except OSError as exc:
        print(f"mission plan: cannot write {out}: {exc.strerror or exc}")
        return EXIT_FAILED
    figures = []
    if args.plots is not None:
        from planner.plots import write_plots

        try:
            figures = write_plots(plan, args.plots)
        except OSError as exc:
            print(f"mission plan: plan written, but cannot write the figures to {args.plots}: {exc.strerror or exc}")
            return EXIT_FAILED
    robots = scenario.robots
    import numpy as np

    speed = max(float(np.linalg.norm(plan.robot(i).velocity, axis=1).max()) for i in (1, 2))
    print(f"plan: {plan.duration:.2f} s at {plan.rate_hz:g} Hz ({plan.n} samples), planned in {elapsed:.2f} s "
          f"[{plan.solver.get('method', '?')}]")
    print(f"  separation d: {plan.d.min():.3f} – {plan.d.max():.3f} m (limits {robots.min_separation:g} – "
          f"{plan.d_max.min():.3f} m)")
    print(f"  max tension {plan.tension.max():.2f} N, max roll {plan.roll_deg.max():.1f}° "
          f"(limit {robots.max_roll_deg:g}°), max robot speed {speed:.2f} m/s")
    low = min(float(plan.robot(i).position[:, 2].min()) for i in (1, 2))
    print(f"  lowest robot height {low:.2f} m (limit {robots.min_height:g} m)")
    print(f"  written: {out} (sha256 {digest[:16]}…)")
    for f in figures:
        print(f"  figure: {f}")
    return EXIT_OK
