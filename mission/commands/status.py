"""``mission status --config ground.yaml [--once]``: a live table of both robots, at most 100 columns
wide: a header line with the plan digest, t0 (UTC) and the plan time (or the time to t0), and the
separation of the robots; a row per robot (link, state, flight mode, world position, age of the
last authenticated message, GPS fix, battery); each robot's last reason below; robot 1's litter
tracks (mission.litter_status: position ± 1-σ, drift, last sighting), when it sends them. Refreshed every
status_period_s until Ctrl-C. Runs alongside push, start and abort (a ground command listens on
no port).

With --once: listen for --wait seconds, print one table and exit 0 if both robots were heard,
3 (timeout) naming the silent ones otherwise."""
from __future__ import annotations

import argparse
import sys
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="ground config (YAML with a link: section)")
    parser.add_argument("--once", action="store_true", help="print one table and exit (for scripts)")
    parser.add_argument("--wait", type=float, default=2.0, help="with --once: seconds to listen first")


def run(args: argparse.Namespace) -> int:
    import asyncio

    from mission import ground
    from mission.exitcodes import EXIT_OK, EXIT_TIMEOUT
    from mission.litter_status import litter_lines

    async def operation(link, signer, config) -> int:
        robots = ground.ROBOTS
        states = {r: link.states(r) for r in robots}
        poses = {r: link.poses(r) for r in robots}
        litter = link.litter_tracks()

        def table() -> str:
            now = time.monotonic()
            ages = {}
            for r in robots:
                a = [x for x in (states[r].age(now), poses[r].age(now)) if x is not None]
                ages[r] = min(a) if a else None
            st = {r: states[r].latest for r in robots}
            ps = {r: poses[r].latest for r in robots}
            rows = ground.status_rows(st, ps, ages, link.alive, robots)
            lines = [ground.status_header(st, ps, time.time(), robots), ground.format_table(rows),
                     *ground.status_reasons(st, robots), *litter_lines(litter.latest, litter.age(now), time.time())]
            refused = link.refusals.totals
            if refused:
                from mission.link.refusals import describe

                lines.append(f"refused: {describe(refused)}"[:ground.STATUS_WIDTH])
            return "\n".join(lines)

        if args.once:
            deadline = time.monotonic() + args.wait
            while time.monotonic() < deadline and not all(states[r].latest and poses[r].latest for r in robots):
                await asyncio.sleep(0.02)
            print(table())
            silent = [r for r in robots if states[r].latest is None and poses[r].latest is None]
            if silent:
                print("mission status: TIMEOUT: nothing heard from " + " and ".join(f"robot{r}" for r in silent)
                      + f" within {args.wait:g} s: " + ground.HINTS[None], file=sys.stderr)
                return EXIT_TIMEOUT
            return EXIT_OK
        tty = sys.stdout.isatty()
        while True:
            text = table()
            if tty:
                sys.stdout.write("\x1b[H\x1b[2J" + time.strftime("%H:%M:%S  ") + f"prefix {link.prefix}\n" + text + "\n")
            else:
                sys.stdout.write(time.strftime("%H:%M:%S\n") + text + "\n\n")
            sys.stdout.flush()
            await asyncio.sleep(config.status_period_s)

    return ground.run_ground_command(args.config, "status", operation)
