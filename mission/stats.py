"""Small summaries shared by the flight-log report (mission.logreport) and the simulation's report
(mission.sim.report): statistics that ignore missing samples, and values made JSON-safe."""
from __future__ import annotations

import math
from typing import Any

import numpy as np


def rms(x: Any) -> float:
    """Root mean square of the finite samples of `x`; NaN when there are none."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def finite_max(x: Any) -> float:
    """Largest finite sample of `x`; NaN when there are none."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.max(x)) if x.size else float("nan")


def json_safe(v: Any) -> Any:
    """`v` with NaN/inf -> None, numpy scalars and arrays -> Python, floats rounded to 6 digits."""
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return None if not math.isfinite(float(v)) else round(float(v), 6)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.ndarray):
        return json_safe(v.tolist())
    return v
