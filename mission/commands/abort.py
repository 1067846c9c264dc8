"""``mission abort --config ground.yaml [--reason TEXT]``: make both robots hold where they are.

The abort is re-sent every 0.5 s until both robots confirm (aborted, passive, finished or not
flying the mission). Exit codes: 0 both confirmed; 3 a robot did not confirm within
abort_timeout_s (named: pilots take over on the RC); 2 bad config."""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="ground config (YAML with a link: section)")
    parser.add_argument("--reason", default="operator abort", help="shown in the robots' logs and status")
    parser.add_argument("--timeout", type=float, default=None, help="seconds to wait for both confirmations "
                        "(default: abort_timeout_s of the config)")


def run(args: argparse.Namespace) -> int:
    from mission import ground

    async def operation(link, signer, config) -> int:
        timeout = args.timeout if args.timeout is not None else config.abort_timeout_s
        states = await ground.abort(link, signer, args.reason, timeout)
        print("abort confirmed: " + ", ".join(f"robot{r} {st.state}" for r, st in sorted(states.items())))
        return 0

    return ground.run_ground_command(args.config, "abort", operation)
