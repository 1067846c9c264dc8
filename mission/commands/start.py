"""``mission start --config ground.yaml [--lead S]``: prepare both robots (offboard, fly to the
plan's start pose), wait until both are ready, then start both at t0 = now + lead.

Exit codes: 0 both executing; 1 a robot aborted, went passive, or the robots hold different plans
(no start is sent); 3 a robot did not become ready / did not start in time (named, with its state
and what to do); 2 bad config."""
from __future__ import annotations

import argparse
import datetime


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="ground config (YAML with a link: section)")
    parser.add_argument("--lead", type=float, default=None, help="seconds between the start command and t0 "
                        "(default: start_lead_s of the config)")
    parser.add_argument("--timeout", type=float, default=None, help="seconds to wait until both are ready "
                        "(default: ready_timeout_s of the config)")


def run(args: argparse.Namespace) -> int:
    from mission import ground
    from planner.validate import InputError

    if args.lead is not None and not 0.5 <= args.lead <= 600:
        raise InputError(f"must be between 0.5 and 600 s, got {args.lead:g}", "--lead")

    async def operation(link, signer, config) -> int:
        lead = args.lead if args.lead is not None else config.start_lead_s
        timeout = args.timeout if args.timeout is not None else config.ready_timeout_s
        t0 = await ground.start(link, signer, lead, timeout, confirm_timeout=config.start_confirm_timeout_s)
        when = datetime.datetime.fromtimestamp(t0, datetime.timezone.utc).strftime("%H:%M:%S.%f")[:-3]
        print(f"both robots executing since t0 = {t0:.3f} ({when} UTC)")
        return 0

    return ground.run_ground_command(args.config, "start", operation)
