"""Benchmark: how fast the `mission` command starts (a field team types it on a Raspberry Pi).

Times, as whole processes from the outside (median and minimum of N runs, wall and CPU):
  python -c pass                     the interpreter alone (the floor)
  mission --help                     the command table (imports nothing of the project's)
  mission status --help              a ground command's options
  mission status (imports)           what `mission status` imports before it opens the link
                                     (mission.ground, the link, the config reader), without a network
Targets: `mission --help` and `mission status` start in under 0.2 s.

Run:  .venv/bin/python bench/startup.py [N]
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import time_process  # noqa: E402

PY = sys.executable
CASES = [
    ("python -c pass", [PY, "-c", "pass"]),
    ("mission --help", [PY, "-m", "mission", "--help"]),
    ("mission status --help", [PY, "-m", "mission", "status", "--help"]),
    ("mission status (imports)", [PY, "-c", "import mission.cli, mission.commands.status, mission.ground, "
                                             "mission.link.session"]),
]


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    print(f"start-up of the mission command, {n} runs each (load average {os.getloadavg()[0]:.1f})")
    print(f"{'':28} {'median':>8} {'min':>8} {'CPU':>8}")
    for name, argv in CASES:
        med, lo, cpu = time_process(argv, n)
        print(f"{name:28} {med * 1e3:6.0f}ms {lo * 1e3:6.0f}ms {cpu * 1e3:6.0f}ms")
    print("target: mission --help and mission status under 200 ms")


if __name__ == "__main__":
    main()
