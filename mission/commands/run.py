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
import sys
from typing import Optional

from mission.exitcodes import ExitCode, runner_exit_code

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", help="robot config (config/robot1.yaml, robot2.yaml, *-sim.yaml)")
    parser.add_argument("--connect-timeout", type=float, default=60.0,
                        help="seconds to wait for the autopilot's first heartbeat (default 60)")
    parser.add_argument("--stop-after", type=float, default=None, metavar="S",
                        help="stop cleanly after S seconds (simulation, benchmarks)")


def run(args: argparse.Namespace) -> int:
    from mission.config import RobotConfig
    from planner.validate import InputError

    if not args.connect_timeout > 0:
        raise InputError(f"must be > 0 s, got {args.connect_timeout:g}", "--connect-timeout")
    if args.stop_after is not None and not args.stop_after > 0:
        raise InputError(f"must be > 0 s, got {args.stop_after:g}", "--stop-after")
    cfg = RobotConfig.load(args.config)
    return run_runner(cfg, "mission run", connect_timeout=args.connect_timeout, stop_after=args.stop_after)


def run_runner(cfg, prog: str, *, perception=None, connect_timeout: float = 60.0,
               stop_after: Optional[float] = None) -> int:
    """The runner's process shell, for the field (``mission run``) and the real-time simulation
    (``mission.sim.sim_runner``, which injects `perception`): run `mission.runner.Runner` until SIGINT,
    SIGTERM or `stop_after` s, print one summary line, return the exit code
    (`mission.exitcodes.runner_exit_code`; 1 when the runner raised, 2 bad input such as a key file)."""
    from mission.outputs import writable_dir
    from mission.runner import Runner
    from planner.validate import InputError

    try:
        writable_dir(cfg.log_dir, "log_dir", source=cfg.source)   # before the autopilot: exit 2 naming it
    except InputError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT

    received: list[str] = []
    # a file-size limit must end in an error the runner handles (HOLD, abort, reason), not in the
    # default SIGXFSZ action, which kills the process without a word
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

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
        if stop_after is not None:
            loop.call_later(stop_after, stop.set)
        try:
            return await Runner(cfg, perception=perception, connect_timeout=connect_timeout).run(stop)
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
                # the clean stop is done: a late Ctrl-C must not turn the exit into a traceback
                signal.signal(sig, lambda signum, frame: received.append(signal.Signals(signum).name))

    try:
        summary = asyncio.run(main())
    except InputError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except Exception as exc:
        log.exception("the runner failed")
        print(f"{prog}: FAILED: {exc}", file=sys.stderr)
        return ExitCode.FAILED
    j = summary.jitter
    jit = (f"jitter p50 {j['p50_ms']:.2f} ms, p99 {j['p99_ms']:.2f} ms, max {j['max_ms']:.2f} ms"
           if j["n"] else "no ticks")
    print(f"{prog}: robot{cfg.robot} stopped in state {summary.state} ({summary.stop_text}); "
          f"{summary.ticks} ticks, {jit}; flight log {summary.log_path}", flush=True)
    return runner_exit_code(summary.stop_cause, received[0] if received else None)
