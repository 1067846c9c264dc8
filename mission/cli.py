"""The ``mission`` command: one entry point, one module per sub-command.

Each sub-command lives in ``mission/commands/<name>.py`` and provides

    add_arguments(parser: argparse.ArgumentParser) -> None
    run(args: argparse.Namespace) -> int          # the process exit code

Only the module of the chosen sub-command is imported, so ``mission status`` on a Raspberry Pi does
not pay for importing open3d or CasADi, and ``mission --help`` answers at once.

Exit codes shared by all sub-commands: `mission.exitcodes` (0 success, 1 failed, 2 bad input,
3 timeout, 130 Ctrl-C).
"""
from __future__ import annotations

import sys

from mission.exitcodes import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_TIMEOUT

__all__ = ["COMMANDS", "main", "EXIT_OK", "EXIT_FAILED", "EXIT_BAD_INPUT", "EXIT_TIMEOUT", "EXIT_INTERRUPTED"]

#: name -> one-line help. The module is ``mission.commands.<name>``.
COMMANDS: dict[str, str] = {
    "plan": "plan the rope shape and both robot trajectories for a scenario (ground)",
    "push": "sign and send a plan to both robots, wait for their acknowledgements (ground)",
    "start": "prepare both robots and start the plan at a common time t0 (ground)",
    "abort": "make both robots hold where they are (ground)",
    "status": "live table of both robots: state, position, link, GPS, battery (ground)",
    "run": "the onboard mission runner of one robot (Raspberry Pi)",
    "estimate": "rope parabola from recorded RGB-D frames (.npz), one JSON line per frame",
    "record": "record RGB-D frames with poses to a .npz file",
    "check": "preflight of the rig: autopilot, PX4 parameters, GPS, battery, camera, disk, key, link, clock",
    "autopilot": "a PX4-free MAVLink mock autopilot on loopback (tests, simulation)",
    "simulate": "the whole mission in closed loop on this machine",
    "rehearse": "two simulated PX4s at a plan's start poses, for a hand rehearsal of the field procedure",
    "log": "summarise and plot flight logs (.mcap) of mission run",
    "config": "the keys of robot, ground and scenario files: type, default, range, unit, meaning",
}


def _usage() -> str:
    width = max(len(n) for n in COMMANDS)
    lines = ["usage: mission COMMAND [options]   (mission COMMAND --help for its options)", "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, text in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return EXIT_OK if argv else EXIT_BAD_INPUT
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"mission: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return EXIT_BAD_INPUT
    import argparse
    import importlib
    import logging

    module = importlib.import_module(f"mission.commands.{name}")
    parser = argparse.ArgumentParser(prog=f"mission {name}", description=COMMANDS[name])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    from planner.validate import InputError

    try:
        return int(module.run(args) or 0)
    except InputError as exc:
        print(f"mission {name}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"mission {name}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
