"""How the benchmarks time and print: one line of p50, p99, max and the count; a command timed as a
whole process from the outside (as a user runs it)."""
from __future__ import annotations

import os
import resource
import statistics
import subprocess
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def ms_summary(values_ms) -> str:
    """'p50 … ms  p99 … ms  max … ms  (n=…)' of times in milliseconds."""
    a = np.asarray(values_ms)
    return f"p50 {np.percentile(a, 50):.3f} ms  p99 {np.percentile(a, 99):.3f} ms  max {a.max():.3f} ms  (n={a.size})"


def time_process(argv: list[str], repeats: int, warmup: bool = True, **env) -> tuple[float, float, float]:
    """(median wall, min wall, median CPU user+sys) [s] of running `argv` as a new process from the
    repository, `env` added to the environment."""
    # as a user runs it: byte-compiled modules cached (this workplace sets PYTHONDONTWRITEBYTECODE,
    # which makes every run compile every module again), after one warm-up run
    full = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    full.update(PYTHONPATH=str(ROOT), **env)
    if warmup:
        subprocess.run(argv, cwd=ROOT, env=full, check=True, stdout=subprocess.DEVNULL)
    walls, cpus = [], []
    for _ in range(repeats):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(argv, cwd=ROOT, env=full, check=True, stdout=subprocess.DEVNULL)
        walls.append(time.perf_counter() - t0)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return statistics.median(walls), min(walls), statistics.median(cpus)
