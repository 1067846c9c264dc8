"""Benchmark of the flight log's cost in the runner's 50 Hz loop (prints measured figures; no pass/fail).

What one tick logs, as robot 1 does while executing: a telemetry record every tick and a rope
estimate every other tick (the camera's rate), written by `mission.flightlog.FlightLog` to a file
in a temporary folder; once with the JSON records only, once with the Foxglove mirror
(`mission.foxglove_scene.FoxgloveMirror`: /tf at <= 20 Hz, the camera mount at 1 Hz, fixes at 5 Hz,
the rope estimate at <= 10 Hz). µs per tick, median of 5 runs of 2000 ticks.

    .venv/bin/python bench/flightlog.py
"""
from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # the repo, before bench/ (bench/planner.py)

from mission.flightlog import FlightLog  # noqa: E402
from mission.foxglove_scene import FoxgloveMirror  # noqa: E402
from mission.frames import GeoPoint  # noqa: E402
from perception.settings import PerceptionSettings  # noqa: E402

TICKS = 2000


def per_tick_us(folder: str, mirror) -> float:
    with FlightLog(folder, prefix="bench", mirror=mirror) as log:
        t0 = time.perf_counter()
        for k in range(TICKS):
            t = 1.8e9 + 0.02 * k
            log.log("telemetry", t, {"position": [0.01 * k, 0.7, 2.0], "velocity": [0.5, 0.0, 0.0], "yaw": 0.1,
                                     "flight_mode": "OFFBOARD", "armed": True, "in_air": True, "gps_fix_type": 6})
            if k % 2 == 0:
                log.log("estimate", t, {"t": t, "a": 1.0, "b": 1.5, "c": 0.0, "psi": 0.0, "ok": True, "n_points": 120})
        return (time.perf_counter() - t0) / TICKS * 1e6


def main() -> int:
    origin = GeoPoint(37.4125, -6.0011, 10.0)
    plain, fox = [], []
    with tempfile.TemporaryDirectory() as folder:
        for _ in range(5):
            plain.append(per_tick_us(folder, None))
            m = FoxgloveMirror(1, origin, T_body_camera=PerceptionSettings().T_body_camera)
            m.on_record("peer", 0.0, {"position": [0.0, -0.7, 2.0]})
            fox.append(per_tick_us(folder, m))
        size = {f: os.path.getsize(os.path.join(folder, f)) for f in os.listdir(folder)}
    print(f"flight log per 50 Hz tick: JSON only {statistics.median(plain):.0f} µs, "
          f"with Foxglove's schemas {statistics.median(fox):.0f} µs (median of 5 x {TICKS} ticks; "
          f"{min(size.values()) / 1e3:.0f}-{max(size.values()) / 1e3:.0f} kB a file)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
