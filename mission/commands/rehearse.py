"""``mission rehearse SCENARIO PLAN.json``: the simulated rig for a hand rehearsal of the field procedure.

    mission plan config/scenarios/water_channel.yaml -o out/rehearsal/plan.json
    mission rehearse config/scenarios/water_channel.yaml out/rehearsal/plan.json     # until Ctrl-C

runs, in the foreground, the real-time simulation's world (`mission.sim.world_process`): two mock
PX4s speaking MAVLink on the ports of the robot configs' ``autopilot_url`` (default
config/robot1-sim.yaml: udp 14541, config/robot2-sim.yaml: 14542), each with its home (EKF origin)
on the ground right below ITS robot's start pose of the plan — as the pilots place the drones — in
the configs' ``world_origin``, coupled by the rope, with the scenario's wind, GPS and litter. Then,
in other terminals, exactly the field procedure with the -sim configs (README, "Hand rehearsal"):
``mission run config/robot1-sim.yaml``, ``mission run config/robot2-sim.yaml``, ``mission push``,
``mission start``, ``mission status``, ``mission abort`` with config/ground-sim.yaml.

It prints where each autopilot is and what to run next. The ground truth is written to
``--record`` (default: world.npz next to the plan). Exit codes: 0 after SIGTERM, 130 after Ctrl-C,
2 bad input (a config's autopilot_url that is not udpin://, different world origins, a plan that
is not this scenario's: named), 1 the world failed.
"""
from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from pathlib import Path

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="the scenario YAML the plan was made from (its simulation: section)")
    parser.add_argument("plan", help="the plan (mission plan SCENARIO -o PLAN.json) you will push")
    parser.add_argument("--robot1", type=Path, default=None, help="robot 1's config (default config/robot1-sim.yaml)")
    parser.add_argument("--robot2", type=Path, default=None, help="robot 2's config (default config/robot2-sim.yaml)")
    parser.add_argument("--record", type=Path, default=None, help="ground-truth record (.npz; default next to the plan)")


def world_config(scenario: Path, plan: Path, robots: dict[int, Path], record: Path, listen_port: int) -> dict:
    """The world process's config (`mission.sim.world_process.WorldConfig`) for a hand rehearsal."""
    import yaml

    r1 = yaml.safe_load(robots[1].read_text()) or {}
    link = r1.get("link") or {}
    key = Path(str(link.get("key_file", "link.key"))).expanduser()
    key = key if key.is_absolute() else (robots[1].resolve().parent / key)
    return {"scenario": str(scenario.resolve()), "plan": str(plan.resolve()),
            "robots": {f"robot{i}": str(p.resolve()) for i, p in robots.items()},
            "link": {"prefix": link.get("prefix", "litter"), "listen": [f"tcp/127.0.0.1:{listen_port}"],
                     "connect": [], "key_file": str(key), "generate_key": bool(link.get("generate_key", False))},
            "truth_rate_hz": 10, "record": str(record.resolve())}


def run(args: argparse.Namespace) -> int:
    import tempfile

    import yaml

    from mission.cli import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
    from mission.outputs import writable_file
    from mission.ports import free_ports
    from mission.shipped import shipped
    from mission.sim.world_process import WorldConfig, WorldProcess
    from planner.validate import InputError, read_input

    scenario, plan = Path(args.scenario), Path(args.plan)
    read_input(scenario)
    read_input(plan)
    robots = {i: Path(getattr(args, f"robot{i}") or shipped(f"robot{i}-sim.yaml")) for i in (1, 2)}
    record = writable_file(args.record or plan.with_name("world.npz"), "--record")
    with tempfile.TemporaryDirectory(prefix="litter-rehearse-") as tmp:
        path = Path(tmp) / "world.yaml"
        path.write_text(yaml.safe_dump(world_config(scenario, plan, robots, record, free_ports(1)[0])))
        world = WorldProcess(WorldConfig.load(path))
        _check_plan(world, scenario)
        _announce(world, robots, plan)
        stop = threading.Event()
        received: list[int] = []

        def on_signal(signum, _frame) -> None:
            received.append(signum)
            stop.set()

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            world.run(stop)
        except InputError:
            raise
        except Exception:
            log.exception("the simulated world failed")
            return EXIT_FAILED
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    print(f"stopped; ground truth written to {record}")
    return EXIT_INTERRUPTED if received and received[0] == signal.SIGINT else EXIT_OK


def _check_plan(world, scenario: Path) -> None:
    """The plan must be this scenario's (its rope): else the robots would fly a rope the world has not."""
    from planner.validate import InputError

    L = getattr(world.plan, "rope_length", None)
    if L is not None and abs(float(L) - float(world.scenario.rope.length)) > 1e-9:
        raise InputError(f"plans a {L:g} m rope, the scenario has {world.scenario.rope.length:g} m", source=scenario)


def _announce(world, robots: dict[int, Path], plan: Path) -> None:
    ground = shipped_ground()
    for i, r in enumerate(("robot1", "robot2"), 1):
        ap, home = world.aps[r], world.tf[r].ekf_origin
        print(f"{r}: mock PX4 on udp 127.0.0.1:{ap.port} (autopilot_url of {robots[i]}), home "
              f"{home.lat_deg:.7f},{home.lon_deg:.7f},{home.alt_m:.2f} below its start pose")
    print("now, each in its own terminal:")
    for i in (1, 2):
        print(f"  mission run {robots[i]}")
    print(f"  mission status --config {ground}      # watch")
    print(f"  mission push {plan} --config {ground}")
    print(f"  mission start --config {ground}      # once status shows both in HOLD in the air")
    print("Ctrl-C here stops the simulated robots.")
    sys.stdout.flush()


def shipped_ground() -> Path:
    from mission.shipped import shipped

    return shipped("ground-sim.yaml")
