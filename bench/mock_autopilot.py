"""Benchmark of the mock autopilot and the MAVSDK vehicle wrapper (prints measured figures; no pass/fail).

1. Pure PX4 vehicle (`Px4Vehicle.step`, 50 Hz steps): cost per step and the real-time factor the fast
   in-process simulation can reach with it.
2. Real-time mocks (MAVLink + physics threads): CPU used per vehicle, with nobody listening.
3. The runner's side through `mission.vehicle.Vehicle` on one mock: CPU of MAVSDK + its subscriptions
   while streaming setpoints at 50 Hz in OFFBOARD; the cost of one `await set_setpoint()`; the
   latency from `set_setpoint()` to the mock receiving it; an arm command's round trip.

    .venv/bin/python bench/mock_autopilot.py [--seconds 4]
"""
from __future__ import annotations

import argparse
import asyncio
import socket
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mission.frames import GeoPoint  # noqa: E402
from mission.ports import free_port  # noqa: E402
from mission.sim.autopilot import MockAutopilot  # noqa: E402
from mission.sim.dynamics import Setpoint  # noqa: E402
from mission.sim.px4 import Px4Vehicle  # noqa: E402
from mission.vehicle import Vehicle  # noqa: E402
from bench.timing import ms_summary  # noqa: E402

HOME = GeoPoint(37.41, -5.99, 30.0)


def bench_pure(steps: int = 3000) -> None:
    v = Px4Vehicle()
    v.arm()
    v.takeoff(3.0)
    sp = Setpoint(position=np.array([2.0, 1.0, -3.0]), velocity=np.zeros(3), yaw=0.3)
    t0 = time.perf_counter()
    for _ in range(steps):
        v.offboard_setpoint(sp)
        v.step(0.02)
    dt = time.perf_counter() - t0
    print(f"pure Px4Vehicle.step(0.02 s, 4 sub-steps): {dt / steps * 1e6:.1f} us/step "
          f"-> {steps * 0.02 / dt:.0f}x real time for one vehicle")


def bench_mocks(n: int, seconds: float) -> None:
    mocks = [MockAutopilot(free_port(socket.SOCK_DGRAM), HOME, sysid=i + 1) for i in range(n)]
    for m in mocks:
        m.start()
    try:
        time.sleep(0.5)
        c0, w0 = time.process_time(), time.perf_counter()
        time.sleep(seconds)
        cpu = (time.process_time() - c0) / (time.perf_counter() - w0)
    finally:
        for m in mocks:
            m.stop()
    print(f"{n} real-time mock(s), nobody listening: {100 * cpu / n:.1f} % of one core per vehicle")


async def bench_vehicle(seconds: float) -> None:
    with MockAutopilot(free_port(socket.SOCK_DGRAM), HOME) as ap:
        async with Vehicle(f"udpin://127.0.0.1:{ap.port}") as v:
            await v.connect(10.0)
            await v.wait_for(lambda s: s.health.armable, 5.0, "armable")
            t = time.perf_counter()
            await v.arm()
            arm_ms = (time.perf_counter() - t) * 1e3
            ap.pilot_takeoff(2.0)
            await v.wait_for(lambda s: s.in_air, 5.0, "in air")
            p = v.state().position_ned.copy()
            for _ in range(60):  # PX4 (and the mock) enter OFFBOARD after > 1 s of setpoints
                await v.set_setpoint(p, np.zeros(3), 0.0)
                await asyncio.sleep(0.02)
            await v.start_offboard()
            call_ms, latency_ms = [], []
            c0, w0 = time.process_time(), time.perf_counter()
            end = time.monotonic() + seconds
            k = 0
            while time.monotonic() < end:
                k += 1
                target = p + np.array([0.0, 0.0, -0.001 * (k % 100)])
                t_call = time.monotonic()
                await v.set_setpoint(target, np.zeros(3), 0.0)
                call_ms.append((time.monotonic() - t_call) * 1e3)
                while time.monotonic() - t_call < 0.015:  # look for it at the mock for up to 15 ms
                    sp, t_rx = ap.last_setpoint, ap.last_setpoint_time
                    if sp is not None and abs(sp.position[2] - target[2]) < 1e-6 and t_rx >= t_call:
                        latency_ms.append((t_rx - t_call) * 1e3)
                        break
                    await asyncio.sleep(0.0005)
                v.state()
                await asyncio.sleep(max(0.0, 0.02 - (time.monotonic() - t_call)))
            cpu = (time.process_time() - c0) / (time.perf_counter() - w0)
            await v.hold()
    print(f"arm command round trip (COMMAND_LONG -> COMMAND_ACK): {arm_ms:.1f} ms")
    print(f"await Vehicle.set_setpoint(): {ms_summary(call_ms)}")
    print(f"set_setpoint() -> setpoint at the autopilot: {ms_summary(latency_ms)}")
    print(f"Vehicle (MAVSDK + subscriptions) + 1 mock, offboard at 50 Hz: {100 * cpu:.1f} % of one core "
          f"(the mock alone: see above)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=4.0)
    args = ap.parse_args()
    bench_pure()
    bench_mocks(1, args.seconds)
    bench_mocks(2, args.seconds)
    asyncio.run(bench_vehicle(args.seconds))


if __name__ == "__main__":
    main()
