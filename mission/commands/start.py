"""``mission start --config ground.yaml [--plan DIGEST] [--lead S] [--replan PLAN.json]``: prepare both
robots (offboard, fly to the plan's start pose), wait until both are ready, then start both at
t0 = now + lead.

`--replan PLAN.json` (the plan file both robots hold): once both execute, re-plan in flight until the
plan's end or Ctrl-C — robot 1's litter tracks in, amendments out (mission.ground_replan), each
printed with both robots' votes; without tracks nothing is sent.

`--plan` names the plan the operator means (its digest as `mission push` printed it, or its first
8+ hex digits): nothing is sent unless both robots hold that plan. Without it, the plan both robots
hold is started, and its digest is printed first.

Returns as soon as a robot refuses (prepare or start, with its reason) or aborts; once prepare was
sent, any failure (or Ctrl-C) sends abort to both robots first.

Exit codes: 0 both executing; 1 a robot refused, aborted, went passive, or the robots hold different
plans (or not the one named); 3 a robot did not become ready / did not start in time (named, with
its state and what to do); 2 bad config or --plan."""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="ground config (YAML with a link: section)")
    parser.add_argument("--lead", type=float, default=None, help="seconds between the start command and t0 "
                        "(default: start_lead_s of the config)")
    parser.add_argument("--timeout", type=float, default=None, help="seconds to wait until both are ready "
                        "(default: ready_timeout_s of the config)")
    parser.add_argument("--plan", default=None, metavar="DIGEST", help="the digest of the plan to start (as "
                        "mission push printed it; 8 or more leading hex digits suffice)")
    parser.add_argument("--replan", default=None, metavar="PLAN.json", help="re-plan in flight on robot 1's "
                        "litter tracks until the plan ends (the plan file both robots hold)")


def run(args: argparse.Namespace) -> int:
    from mission import ground
    from planner.validate import InputError

    if args.lead is not None and not 0.5 <= args.lead <= 600:
        raise InputError(f"must be between 0.5 and 600 s, got {args.lead:g}", "--lead")
    plan = args.plan.lower() if args.plan is not None else None
    if plan is not None and not (8 <= len(plan) <= 64 and all(c in "0123456789abcdef" for c in plan)):
        raise InputError(f"must be a plan digest (8 to 64 hex digits), got {args.plan!r}", "--plan")

    flown = None
    if args.replan is not None:
        from planner.plan import Plan

        flown = Plan.load(args.replan)
        digest = flown.digest()
        if plan is not None and not digest.startswith(plan):
            raise InputError(f"the plan file is plan {digest[:12]}, --plan names {plan}", "--replan")
        plan = digest

    async def operation(link, signer, config) -> int:
        lead = args.lead if args.lead is not None else config.start_lead_s
        timeout = args.timeout if args.timeout is not None else config.ready_timeout_s
        t0 = await ground.start(link, signer, lead, timeout, confirm_timeout=config.start_confirm_timeout_s,
                                plan=plan, announce=lambda text: print(text, flush=True))
        print(f"both robots executing since t0 = {t0:.3f} ({ground.clock_time(t0)})")
        if flown is not None:
            await _replan(link, flown, plan, t0, config.replan)
        return 0

    return ground.run_ground_command(args.config, "start", operation)


async def _replan(link, plan, digest: str, t0: float, settings) -> None:
    """Re-plan in flight until the plan's end (+2 s), printing what was sent and the votes."""
    import asyncio
    import time

    from mission.ground_replan import GroundReplanner, replan_in_flight

    stop = asyncio.Event()
    replanner = GroundReplanner(plan, digest, t0, settings)
    print(f"re-planning in flight on robot 1's litter tracks until t0 + {plan.duration:.0f} s", flush=True)
    task = asyncio.ensure_future(replan_in_flight(link, replanner, stop))
    try:
        await asyncio.sleep(max(t0 + float(plan.duration) + 2.0 - time.time(), 0.0))
    finally:
        stop.set()
        sent = await task
    for s in sent:
        a = s.amendment
        votes = ", ".join(f"robot{r} {'yes' if v[0] else 'no'} after {v[1] * 1e3:.0f} ms" for r, v in sorted(s.votes.items()))
        print(f"amendment {a.digest()[:12]} at {s.t - t0:.2f} s: shift ({a.shift[0]:+.2f}, {a.shift[1]:+.2f}) m, "
              f"switch at {a.switch_time:.2f} s, catch at {a.catch_time:.2f} s; {votes or 'no votes'}; "
              f"{'flown' if s.flown else 'not flown'}")
    if not sent:
        print("no amendment sent: " + (str(replanner.last_refusal) if replanner.last_refusal else "no litter tracks"))
