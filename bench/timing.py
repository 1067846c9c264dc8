"""How the benchmarks print a set of measured times: one line of p50, p99, max and the count."""
from __future__ import annotations

import numpy as np


def ms_summary(values_ms) -> str:
    """'p50 … ms  p99 … ms  max … ms  (n=…)' of times in milliseconds."""
    a = np.asarray(values_ms)
    return f"p50 {np.percentile(a, 50):.3f} ms  p99 {np.percentile(a, 99):.3f} ms  max {a.max():.3f} ms  (n={a.size})"
