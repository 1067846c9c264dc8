"""``mission simulate SCENARIO``: the whole mission in closed loop on this machine.

    mission simulate config/scenarios/water_channel.yaml --out out/sim         # the real stack, real time
    mission simulate SCENARIO --fast --out out/sim                              # in-process, faster
    mission simulate SCENARIO --fast --no-camera                                # fastest single flight
    mission simulate SCENARIO --fast --sweep w=0,1.0,1.5 --runs 6 --seed 1      # the ablation table
    mission simulate SCENARIO --fast --servo on,off --runs 6                    # what the servo buys
    mission simulate river --fast --replan on,off --runs 50 --workers 2         # what re-planning buys
    mission simulate river --fast --replan on,off --runs 50 --workers 2 --backend dask   # on Dask
    mission simulate SCENARIO --fast --event 6:rc_switch:robot1                 # the pilot takes over

One flight writes to ``--out DIR``: summary.json, sim.mcap (world truth + both runner cores' logs)
and the figures (trajectories_3d.png, trajectories_top.png, shape.png, hook.png); it prints the
summary's headline and exits 0 when the litter was caught, 1 otherwise (missed, aborted, or the
robots never got ready; the reason is printed). A sweep (``--sweep``, or two values of ``--servo`` or
``--replan``) prints the table of successes, failures and success rates with their Wilson 95 %
intervals (and writes ablation.json and the figure campaign.png to ``--out`` when given); it exits 0.
``--workers K`` flies a sweep's runs on K processes (``--backend dask``: on Dask's local cluster, or
on a running Dask scheduler with ``--dask-scheduler ADDRESS``); the results are the same for a seed
whatever K and the backend are (mission/sim/campaign.py).

Without ``--fast`` the field stack runs as separate processes on loopback in real time
(`mission.sim.realtime`: world with two MAVLink mock PX4s, both `mission run` runners over Zenoh, the
ground commands here); with ``--fast`` the same planner, runner cores, estimator and servo run in
this process on simulated time (`mission.sim.fast`), ~20x faster than real time without the camera.

Rehearsal = field: both modes fly the team's own configs, ``--robot1 ROBOT1.yaml --robot2 ROBOT2.yaml
--ground GROUND.yaml`` (default: the shipped field configs config/robot1.yaml, robot2.yaml,
ground.yaml): their limits, transit, servo and perception settings, unrelaxed. The real-time mode
replaces only what a simulation must (autopilot URLs, link endpoints and key, log folders, robot 1's
camera source, the runners' own take-off) and prints each replacement.

The world, the disturbances and the faults come from the scenario's ``simulation:`` section
(mission/sim/settings.py documents every key); the flags override some of them.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from mission.exitcodes import EXIT_FAILED, EXIT_OK

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario YAML (with an optional simulation: section), or the name of "
                                         "a shipped one (water_channel, grass_straight, grass_semicircle)")
    cfg = parser.add_argument_group("the team's configs to rehearse (default: the shipped field configs)")
    cfg.add_argument("--robot1", type=Path, default=None, metavar="ROBOT1.yaml",
                     help="robot 1's config as flown in the field (default: config/robot1.yaml)")
    cfg.add_argument("--robot2", type=Path, default=None, metavar="ROBOT2.yaml",
                     help="robot 2's config as flown in the field (default: config/robot2.yaml)")
    cfg.add_argument("--ground", type=Path, default=None, metavar="GROUND.yaml",
                     help="the ground computer's config (default: config/ground.yaml)")
    parser.add_argument("--fast", action="store_true",
                        help="in-process simulation, faster than real time (Monte Carlo); "
                             "without it: the real stack as separate processes, in real time")
    parser.add_argument("--out", type=Path, default=None, help="directory for summary.json, sim.mcap and figures")
    parser.add_argument("--sweep", default=None, metavar="w=V1,V2,...",
                        help="ablation: randomised runs for each planner weight w (implies --fast)")
    parser.add_argument("--servo", default=None, metavar="on,off",
                        help="shape servo on, off, or both (a comparison table); default on")
    parser.add_argument("--replan", default=None, metavar="on,off",
                        help="fast: track the litter from robot 1's view and re-aim the hook in flight; on, off, "
                             "or both (a comparison table); default off")
    parser.add_argument("--runs", type=int, default=6, help="randomised runs per configuration (default 6)")
    parser.add_argument("--workers", type=int, default=1, metavar="K",
                        help="a sweep's runs on K worker processes (default 1); results do not depend on K")
    parser.add_argument("--backend", choices=("process", "dask"), default="process",
                        help="where a sweep's runs fly: process (this machine's cores) or dask (Dask's "
                             "distributed scheduler: the campaign extra)")
    parser.add_argument("--dask-scheduler", default=None, metavar="ADDRESS",
                        help="with --backend dask: a running scheduler (e.g. tcp://10.0.0.5:8786) instead of a "
                             "local cluster of --workers processes")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's simulation.seed)")
    parser.add_argument("--no-camera", action="store_true",
                        help="exact-model rope estimate with noise instead of rendering + perception (fast)")
    parser.add_argument("--camera", action="store_true", help="force the synthetic camera on in a sweep")
    parser.add_argument("--event", action="append", default=[], metavar="AT:KIND:ROBOT",
                        help="scripted fault at plan time AT s: rc_switch or kill, robot1 or robot2 (repeatable)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    parser.add_argument("--foxglove", type=int, default=None, metavar="PORT",
                        help="real time: a live view for Foxglove (WebSocket on ws://127.0.0.1:PORT, e.g. 8765)")


def _progress_enabled(args) -> bool:
    return not args.no_progress and sys.stderr.isatty() or getattr(args, "force_progress", False)


def run(args: argparse.Namespace) -> int:
    from mission.outputs import writable_dir
    from planner.validate import InputError

    if args.out is not None:
        writable_dir(args.out, "--out")          # before hours of flight (and the imports), not after
    from mission.sim.ablation import (DEFAULT_LITTER_RADIUS, format_table, parse_servo, parse_sweep, run_ablation,
                                      table, to_json)
    from mission.sim.fast import FastOptions, run_fast
    from mission.sim.report import Progress, write_all
    from mission.sim.settings import parse_event_flag, parse_simulation
    from planner.scenario import load_scenario
    from planner.shape import plan_scenario

    from mission.config import RobotConfig
    from mission.shipped import resolve_scenario
    from mission.sim.fast import field_options
    from mission.sim.realtime import RealtimeOptions, field_config_paths

    if args.runs < 1:
        raise InputError(f"must be >= 1, got {args.runs}", "--runs")
    if args.workers < 1:
        raise InputError(f"must be >= 1, got {args.workers}", "--workers")
    if args.dask_scheduler is not None and args.backend != "dask":
        raise InputError("needs --backend dask", "--dask-scheduler")
    if args.backend == "dask":
        from mission.sim.campaign import dask_available
        if not dask_available():
            raise InputError("needs Dask's distributed scheduler: pip install 'litter-rope[campaign]'", "--backend")
    comparing = bool(args.sweep or (args.servo and "," in args.servo) or (args.replan and "," in args.replan))
    if args.foxglove is not None and (args.fast or comparing):
        raise InputError("is an option of the real-time mode (a live view of the flying stack)", "--foxglove")
    args.scenario = str(resolve_scenario(args.scenario))
    robot_paths, ground_path = field_config_paths(RealtimeOptions(robot_configs={1: args.robot1, 2: args.robot2},
                                                                  ground_config=args.ground))
    robot_cfgs = [RobotConfig.load(robot_paths[i]) for i in (1, 2)]
    field = field_options(robot_cfgs)
    if args.fast or comparing:          # the ground's re-planning settings (mission start --replan's)
        from mission.ground import GroundConfig
        field["replan_settings"] = GroundConfig.load(ground_path).replan
    args.robot_paths, args.ground_path = robot_paths, ground_path
    print(f"rehearsing with the team's configs: robot1 {robot_paths[1]}, robot2 {robot_paths[2]}"
          + ("" if args.fast or comparing else f", ground {ground_path}"))
    scenario = load_scenario(args.scenario)
    settings = parse_simulation(scenario.simulation, scenario.source)       # errors name simulation.* keys
    if args.seed is not None:
        if args.seed < 0:
            raise InputError(f"must be >= 0, got {args.seed}", "--seed")
        settings = settings.with_(seed=args.seed)
    events = tuple(parse_event_flag(e) for e in args.event)
    servo = parse_servo(args.servo) if args.servo else [True]
    replan = parse_servo(args.replan, "--replan") if args.replan else [False]
    sweep = parse_sweep(args.sweep)[1] if args.sweep else None

    # -- ablation ----------------------------------------------------------------------------------
    if sweep is not None or len(servo) > 1 or len(replan) > 1:
        weights = sweep if sweep is not None else [scenario.weights.w]
        camera = bool(args.camera) and not args.no_camera
        total = len(weights) * len(servo) * len(replan) * args.runs
        bar = Progress(total, "ablation", enabled=_progress_enabled(args))

        def progress(done, _total, note):
            bar.update(done, note)

        try:
            results = run_ablation(scenario, plan_scenario, weights, servo, args.runs, settings.seed,
                                   camera=camera, progress=progress,
                                   base_options=FastOptions(extra_events=events, **field), replan=replan,
                                   workers=args.workers, backend=args.backend, scheduler=args.dask_scheduler)
        finally:
            bar.close()
        rows = table(results)
        radius = settings.litter.sweep_radius if settings.litter.sweep_radius is not None else (
            settings.litter.randomize_radius or DEFAULT_LITTER_RADIUS)
        wall = sum(r.wall_time for r in results)
        sim = sum(r.sim_time for r in results)
        print(f"{scenario.source}: {args.runs} randomised runs per configuration, seeds {settings.seed}.."
              f"{settings.seed + args.runs - 1}, litter within {radius:g} m of its prior, camera "
              f"{'on' if camera else 'off'}; {len(results)} flights, {sim / max(wall, 1e-9):.0f}x real time each "
              f"on average, {args.workers} {args.backend} worker{'s' if args.workers > 1 else ''}")
        print(format_table(rows, show_servo=len(servo) > 1 or not servo[0],
                           show_replan=len(replan) > 1 or replan[0]))
        if args.out is not None:
            from mission.sim.campaign import summarize as summarize_campaign
            from mission.sim.campaign import write_figure

            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "ablation.json").write_text(json.dumps(to_json(results, rows), indent=2) + "\n")
            fig = write_figure(summarize_campaign(results), args.out / "campaign.png",
                               f"{Path(str(scenario.source)).stem}: {args.runs} runs per setting")
            print(f"wrote {args.out / 'ablation.json'} and {fig}")
        return EXIT_OK

    # -- one flight ----------------------------------------------------------------------------------
    if not args.fast:
        return _run_realtime(args, scenario, settings, events)
    camera = None if not args.no_camera else False
    plan = plan_scenario(scenario)
    bar = Progress(plan.duration + settings.duration_margin, "simulate", enabled=_progress_enabled(args))
    opts = FastOptions(camera=camera, servo=servo[0], replan=replan[0], extra_events=events,
                       keep_logs=args.out is not None,
                       progress=lambda done, total, note: bar.update(done, note), **field)
    try:
        rec = run_fast(scenario, plan, settings, opts)
    finally:
        bar.close()
    o = robot_cfgs[0].world_origin          # for the Map panel (sim.mcap's geographic fixes)
    rec.meta["world_origin"] = [o.lat_deg, o.lon_deg, o.alt_m]
    out = args.out
    if out is not None:
        summary = write_all(rec, out, figures=not args.no_figures, robot_logs=rec.meta.get("robot_logs"))
    else:
        from mission.sim.report import summarize
        summary = summarize(rec)
    _print_headline(summary, rec, out)
    return EXIT_OK if summary["outcome"] == "captured" else EXIT_FAILED


def _run_realtime(args, scenario, settings, events) -> int:
    """The default mode: the field stack as separate processes in real time (mission.sim.realtime)."""
    import tempfile

    from mission.exitcodes import EXIT_INTERRUPTED
    from mission.sim.realtime import RealtimeOptions, run_realtime
    from planner.validate import InputError

    if args.foxglove is not None and not 0 <= args.foxglove <= 65535:
        raise InputError(f"must be a port 0..65535, got {args.foxglove}", "--foxglove")
    if args.no_camera or args.seed is not None or args.servo or args.replan or args.workers != 1:
        raise InputError("--no-camera, --seed, --servo, --replan and --workers are options of --fast; in real time the "
                         "scenario's simulation: section sets the camera and the seed", "--fast")
    out = args.out
    tmp = None
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="litter-simulate-")
        out = Path(tmp.name)
    try:
        opts = RealtimeOptions(events=events, progress=_progress_enabled(args), figures=not args.no_figures,
                               robot_configs=args.robot_paths, ground_config=args.ground_path,
                               foxglove_port=args.foxglove)
        summary = run_realtime(args.scenario, out, opts, on_replaced=_print_replaced)
        _print_headline(summary, None, args.out)
        for why in summary.get("failures") or []:
            print(f"  FAILURE: {why}")
    finally:
        if tmp is not None:
            tmp.cleanup()
    if summary.get("interrupted"):
        return EXIT_INTERRUPTED
    return EXIT_OK if summary.get("outcome") == "captured" else EXIT_FAILED


def _print_replaced(lines: list[str]) -> None:
    """What the simulation changed in the team's configs (and nothing else)."""
    print("replaced for the simulation (everything else is the team's):")
    for line in lines:
        print(f"  {line}")
    sys.stdout.flush()


def _print_headline(summary: dict, rec, out: Path | None) -> None:
    f = lambda v, fmt: "n/a" if v is None else format(v, fmt)
    cap = summary["captured"]
    print(f"{summary['scenario']}: {str(summary['outcome']).upper()}"
          + (f" (litter caught at t = {summary['captured_at']:.1f} s)" if cap and summary.get("captured_at") is not None else ""))
    print(f"  hook tracking  rms {f(summary['hook_tracking']['rms'], '.3f')} m, max {f(summary['hook_tracking']['max'], '.3f')} m")
    se = summary["shape_error"]
    print(f"  shape error    a {f(se['a_rms'], '.3f')} 1/m, d {f(se['d_rms'], '.3f')} m, psi {f(se['psi_rms_deg'], '.2f')} deg (rms)")
    ee = summary.get("estimate_error") or {}
    if ee.get("a_rms") is not None:
        rel = ee.get("a_rel_rms")
        print(f"  estimate error a {f(ee['a_rms'], '.3f')} 1/m" + (f" ({100 * rel:.1f} % of the mean a)" if rel is not None else "")
              + f", psi {f(ee.get('psi_rms_deg'), '.2f')} deg (rms, against the true rope)")
    print(f"  correction     max {f(summary['correction']['max'], '.3f')} m;  min separation {f(summary['min_separation'], '.2f')} m;"
          f"  max roll {f(summary['max_roll_deg'], '.1f')} deg;  max tension {f(summary['tension']['max'], '.2f')} N")
    for a in summary["aborts"]:
        print(f"  STOP at t = {a['t']:.2f} s ({a['robot'] or 'ground'}): {a['reason']}")
    wall = rec.meta.get("wall_time") if rec is not None else None
    if wall:
        print(f"  simulated {rec.meta['sim_time']:.1f} s in {wall:.1f} s ({rec.meta['sim_time'] / wall:.0f}x real time)")
    if out is not None:
        print(f"  wrote {out}/summary.json, sim.mcap and figures")
