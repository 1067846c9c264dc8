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
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
CASES = [
    ("python -c pass", [PY, "-c", "pass"]),
    ("mission --help", [PY, "-m", "mission", "--help"]),
    ("mission status --help", [PY, "-m", "mission", "status", "--help"]),
    ("mission status (imports)", [PY, "-c", "import mission.cli, mission.commands.status, mission.ground, "
                                             "mission.link.session"]),
]


def measure(argv: list[str], n: int) -> tuple[float, float, float]:
    # as a user runs it: byte-compiled modules cached (this workplace sets PYTHONDONTWRITEBYTECODE,
    # which makes every run compile every module again), after one warm-up run
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env = {**env, "PYTHONPATH": str(ROOT)}
    subprocess.run(argv, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)   # warm-up
    walls, cpus = [], []
    for _ in range(n):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(argv, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
        walls.append(time.perf_counter() - t0)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return statistics.median(walls), min(walls), statistics.median(cpus)


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    print(f"start-up of the mission command, {n} runs each (load average {os.getloadavg()[0]:.1f})")
    print(f"{'':28} {'median':>8} {'min':>8} {'CPU':>8}")
    for name, argv in CASES:
        med, lo, cpu = measure(argv, n)
        print(f"{name:28} {med * 1e3:6.0f}ms {lo * 1e3:6.0f}ms {cpu * 1e3:6.0f}ms")
    print("target: mission --help and mission status under 200 ms")


if __name__ == "__main__":
    main()
