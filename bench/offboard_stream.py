"""How long setpoints keep reaching the autopilot after the pilot's RC switch (issue 13, measured at
the mock autopilot; prints figures, no pass/fail).

The pilot switches to POSCTL 0.5 s after OFFBOARD began, while a 0.44 m/s velocity feed-forward is
being streamed; the runner-like loop calls the setpoint once per 20 ms until its telemetry shows the
switch. Two clients:
1. MAVSDK's Offboard plugin used directly (as the runner did before): MAVSDK re-sends the last
   setpoint every 50 ms and ignores non-OFFBOARD heartbeats for 3 s after `offboard.start()`
   (mavlink/MAVSDK src/mavsdk/plugins/offboard/offboard_impl.cpp, `process_heartbeat`).
2. `mission.vehicle.Vehicle`: the stream closes as soon as the flight mode leaves OFFBOARD.

    .venv/bin/python bench/offboard_stream.py [--runs 3]
"""
from __future__ import annotations

import argparse
import asyncio
import math
import socket
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mission.frames import GeoPoint  # noqa: E402
from mission.ports import free_port  # noqa: E402
from mission.sim.autopilot import MockAutopilot  # noqa: E402
from mission.vehicle import StreamClosed, Vehicle  # noqa: E402

HOME = GeoPoint(37.41, -5.99, 30.0)
VEL = (0.0, 0.44, 0.0)


async def _hover(ap: MockAutopilot) -> None:
    ap.pilot_takeoff(1.0)
    while -ap.true_position_ned()[2] < 0.9:
        await asyncio.sleep(0.05)


async def raw_mavsdk(ap: MockAutopilot) -> float:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{ap.port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        tel, off = TelemetryAsync(system), OffboardAsync(system)
        try:
            await _hover(ap)
            p = ap.true_position_ned()
            sp = (PositionNedYaw(*p.tolist(), 0.0), VelocityNedYaw(*VEL, 0.0))
            for _ in range(25):
                await off.set_position_velocity_ned(*sp)
                await asyncio.sleep(0.05)
            await off.start()
            while (await tel.flight_mode()).name != "OFFBOARD":
                await asyncio.sleep(0.01)
            await asyncio.sleep(0.5)
            ap.rc_mode_switch("POSCTL")
            t = time.monotonic()
            while (await tel.flight_mode()).name == "OFFBOARD":
                await off.set_position_velocity_ned(*sp)
                await asyncio.sleep(0.02)
            await asyncio.sleep(5.0)
            return ap.last_setpoint_time - t
        finally:
            tel.destroy()
            off.destroy()


async def vehicle(ap: MockAutopilot) -> float:
    async with Vehicle(f"udpin://127.0.0.1:{ap.port}") as v:
        await v.connect(10.0)
        await _hover(ap)
        p = v.state().position_ned.copy()
        for _ in range(25):
            await v.set_setpoint(p, VEL, 0.0)
            await asyncio.sleep(0.05)
        await v.start_offboard()
        await v.wait_for(lambda s: s.flight_mode == "OFFBOARD", 2.0, "OFFBOARD")
        await asyncio.sleep(0.5)
        ap.rc_mode_switch("POSCTL")
        t = time.monotonic()
        while v.state().flight_mode == "OFFBOARD":
            try:
                await v.set_setpoint(p, VEL, 0.0)
            except StreamClosed:
                break
            await asyncio.sleep(0.02)
        await asyncio.sleep(5.0)
        return ap.last_setpoint_time - t


async def main(runs: int) -> None:
    for name, client in (("MAVSDK Offboard plugin directly", raw_mavsdk), ("mission.vehicle.Vehicle", vehicle)):
        delays = []
        for _ in range(runs):
            with MockAutopilot(free_port(socket.SOCK_DGRAM), HOME) as ap:
                delays.append(await client(ap))
        print(f"{name}: last setpoint at the autopilot after the RC switch: "
              + ", ".join(f"{d * 1e3:.0f} ms" for d in delays) + f" (max {max(delays) * 1e3:.0f} ms; "
              f"PX4's heartbeat period is 1000 ms)")
        assert all(math.isfinite(d) for d in delays)


if __name__ == "__main__":
    ap_ = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap_.add_argument("--runs", type=int, default=3)
    asyncio.run(main(ap_.parse_args().runs))
