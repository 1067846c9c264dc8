"""``mission push PLAN.json --config ground.yaml``: sign the plan, publish it (served to robots
that join later too) and wait until both robots have answered for its digest. A robot answers once
its runner has checked the plan against its own limits (geofence, separation, validity): it
accepts it, or rejects it with the reasons.

Exit codes: 0 both accepted; 1 a robot rejected the plan (each named with its reasons: nothing
can start until both hold it), or link failure; 2 bad plan file / config / key file; 3 a robot did
not answer within ack_timeout_s (named, with the likely cause)."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from planner.validate import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("plan", help="plan file written by mission plan (JSON, litter-plan/1)")
    parser.add_argument("--config", required=True, help="ground config (YAML with a link: section)")
    parser.add_argument("--timeout", type=float, default=None, help="seconds to wait for both robots' answers "
                        "(default: ack_timeout_s of the config)")


def load_plan_dict(path: str | Path) -> dict:
    """The plan as the dict to send, validated by planner.plan.Plan when that module is present."""
    path = Path(path)
    try:
        from planner.plan import Plan
    except ImportError:  # pragma: no cover - before planner/plan.py exists
        Plan = None
    if Plan is not None:
        return Plan.load(path).to_dict()
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError("file not found", source=path) from None
    except (OSError, ValueError) as exc:
        raise InputError(f"not a JSON plan file: {exc}", source=path) from None
    if not isinstance(data, dict) or data.get("format") != "litter-plan/1":
        raise InputError("not a litter-plan/1 file", "format", path)
    return data


def run(args: argparse.Namespace) -> int:
    from mission import ground

    plan = load_plan_dict(args.plan)

    async def operation(link, signer, config) -> int:
        timeout = args.timeout if args.timeout is not None else config.ack_timeout_s
        result = await ground.push_plan(link, plan, signer, timeout)
        acks = ", ".join(f"robot{r} in {s:.2f} s" for r, s in sorted(result.ack_s.items()))
        print(f"plan {result.digest} (counter {result.counter}) acknowledged by {acks}")
        return 0

    return ground.run_ground_command(args.config, "push", operation)
