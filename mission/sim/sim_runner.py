"""A robot's runner in the real-time simulation: ``mission run`` with robot 1's camera simulated.

    python -m mission.sim.sim_runner ROBOT.yaml --scenario S --truth-connect tcp/127.0.0.1:PORT

The real `mission.runner.Runner` (MAVSDK to the world process's mock autopilot, Zenoh link to the
ground and the peer), exactly as ``mission run ROBOT.yaml`` runs it, with one difference: the leader's
perception is `mission.sim.camera_feed.SimPerception` — frames rendered from the world process's truth
(or the exact-model estimate when the scenario's camera is off), through the Runner's ``perception``
injection point. A follower is run unchanged. The truth subscription opens its own Zenoh session that
only connects (to `--truth-connect`, the world process's endpoint): it never listens, so it cannot
collide with the runner's own link endpoints.

Stopping and exit codes are those of ``mission run`` (the same shell, `mission.commands.run.run_runner`):
SIGINT/SIGTERM -> HOLD if commanding, tell the peer, close everything; 0 after SIGTERM, 130 after
SIGINT, 2 bad config, 3 autopilot silent, 1 failure.
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import sys

log = logging.getLogger(__name__)


def build_perception(cfg, scenario_path: str, truth_connect: list[str]):
    """The leader's simulated perception for robot config `cfg` and the scenario's camera settings."""
    from mission.sim.camera_feed import SimPerception
    from mission.sim.settings import parse_simulation
    from planner.scenario import load_scenario

    scenario = load_scenario(scenario_path)
    sim = parse_simulation(scenario.simulation, scenario_path)
    link = dataclasses.replace(cfg.link, listen=(), connect=tuple(truth_connect), open_delay_ms=0)
    # the estimator where the robot config puts it (`camera.worker`), as `mission run` does in the field
    return SimPerception(link.to_zenoh_config(), cfg.link.prefix, sim, cfg.perception, scenario.rope.length,
                         scenario.rope.mass, scenario.rope.attach_offset, worker=cfg.camera.worker)


def main(argv=None) -> int:
    from mission.commands.run import run_runner
    from mission.config import RobotConfig
    from mission.exitcodes import ExitCode
    from planner.validate import InputError

    parser = argparse.ArgumentParser(prog="python -m mission.sim.sim_runner", description=__doc__.split("\n")[0])
    parser.add_argument("config", help="robot config (YAML)")
    parser.add_argument("--scenario", required=True, help="scenario YAML (its simulation.camera section)")
    parser.add_argument("--truth-connect", action="append", required=True, metavar="ENDPOINT",
                        help="Zenoh endpoint of the world process (tcp/127.0.0.1:PORT)")
    parser.add_argument("--connect-timeout", type=float, default=60.0)
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        cfg = RobotConfig.load(args.config)
        from mission.outputs import writable_dir
        writable_dir(cfg.log_dir, "log_dir", source=cfg.source)
        perception = build_perception(cfg, args.scenario, args.truth_connect) if cfg.role == "leader" else None
    except InputError as exc:
        print(f"sim runner: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    return run_runner(cfg, "sim runner", perception=perception, connect_timeout=args.connect_timeout)


if __name__ == "__main__":
    sys.exit(main())
