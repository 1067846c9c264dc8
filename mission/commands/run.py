"""``mission run ROBOT.yaml``: the onboard mission runner of one robot (on its Raspberry Pi).

Connects to the autopilot (``autopilot_url``), joins the Zenoh link, waits for a plan (it gets the
latest one even when started after the push), and follows the ground's prepare / start / abort
(mission.runner). Stop it with Ctrl-C (SIGINT) or SIGTERM: a robot commanding offboard is put in
HOLD first and its peer is told, then everything is closed and the flight log finished.

Exit codes: 0 stopped by SIGTERM or --stop-after; 130 stopped by SIGINT (Ctrl-C); 2 bad config or key
file (the key is named); 3 the autopilot did not answer within --connect-timeout; 1 the runner failed.
"""
from __future__ import annotations

import argparse
import asyncio
import logging
import signal

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="robot config (config/robot1.yaml, robot2.yaml, *-sim.yaml)")
    parser.add_argument("--connect-timeout", type=float, default=60.0,
                        help="seconds to wait for the autopilot's first heartbeat (default 60)")
    parser.add_argument("--stop-after", type=float, default=None, metavar="S",
                        help="stop cleanly after S seconds (simulation, benchmarks)")


def run(args: argparse.Namespace) -> int:
    from mission.cli import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_TIMEOUT
    from mission.config import RobotConfig
    from mission.runner import Runner
    from planner.validate import InputError

    if not args.connect_timeout > 0:
        raise InputError(f"must be > 0 s, got {args.connect_timeout:g}", "--connect-timeout")
    if args.stop_after is not None and not args.stop_after > 0:
        raise InputError(f"must be > 0 s, got {args.stop_after:g}", "--stop-after")
    cfg = RobotConfig.load(args.config)
    from mission.outputs import writable_dir
    writable_dir(cfg.log_dir, "log_dir", source=cfg.source)   # before the autopilot: exit 2 naming it
    received: list[str] = []

    async def main():
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()

        def on_signal(name: str) -> None:
            if not received:
                log.warning("%s received: stopping (HOLD if commanding)", name)
            received.append(name)
            stop.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal, sig.name)
        if args.stop_after is not None:
            loop.call_later(args.stop_after, stop.set)
        runner = Runner(cfg, connect_timeout=args.connect_timeout)
        try:
            return runner, await runner.run(stop)
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)

    try:
        runner, summary = asyncio.run(main())
    except InputError:
        raise
    except Exception as exc:
        log.exception("the runner failed")
        print(f"mission run: FAILED: {exc}")
        return EXIT_FAILED
    j = summary.jitter
    jit = (f"jitter p50 {j['p50_ms']:.2f} ms, p99 {j['p99_ms']:.2f} ms, max {j['max_ms']:.2f} ms"
           if j["n"] else "no ticks")
    print(f"mission run: robot{cfg.robot} stopped in state {summary.state} ({summary.stop_cause}); "
          f"{summary.ticks} ticks, {jit}; flight log {summary.log_path}")
    if summary.stop_cause.startswith("autopilot:"):
        return EXIT_TIMEOUT
    if received and received[0] == "SIGINT":
        return EXIT_INTERRUPTED
    return EXIT_OK
