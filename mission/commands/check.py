"""`mission check`: the preflight of the real rig, run on each robot's Pi before `mission run`.

    mission check config/robot1.yaml [config/robot2.yaml] [--ground config/ground.yaml] [--plan plan.json]
    mission check --ground config/ground.yaml          # on the ground computer

For each robot config it reads what the safety case depends on and prints a PASS/WARN/FAIL/SKIP
table with the fix for each line (decisions: `mission.preflight`, pure):

- the autopilot answers at `autopilot_url` (MAVSDK); its PX4 parameters (`preflight.SAFETY_PARAMS`,
  read one by one with MAVSDK's param plugin, `mavsdk.asyncio.plugins.param.ParamAsync`, with the
  type PX4 gives each: `get_param_int` for INT32, `get_param_float` for REAL32); MAV_SYS_ID against
  the robot number and the other robot's; the TELEM link behind a serial URL; GPS fix against
  `limits.gps_fix_min`; the EKF origin (GPS_GLOBAL_ORIGIN) against `world_origin`; the battery;
- the camera opens and delivers its configured rate (robot 1); free space in `log_dir`; the link
  key's mode; the Zenoh link to the other nodes (peer and ground, seen by their liveliness tokens);
  the kernel clock's NTP state (adjtimex); with `--plan`, the plan against this robot's limits.

Given two robot configs (both Pis' files, or the -sim ones with two `mission autopilot`s) it also
checks that their MAV_SYS_IDs differ. Exit: 0 nothing failed (WARNs printed), 1 a check failed,
2 bad input (config or plan file named), 3 an autopilot did not answer in time (named).
Run it before `mission run`: the runner holds the serial port and the link's listen port.
"""
from __future__ import annotations

import argparse
import asyncio
import contextlib
import ctypes
import ctypes.util
import logging
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from mission import preflight as pf
from planner.validate import InputError

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("configs", nargs="*", metavar="ROBOT.yaml", help="robot config(s) to check (one or both)")
    parser.add_argument("--ground", metavar="GROUND.yaml",
                        help="also (or only) check the ground computer: its key, TLS key, link and clock")
    parser.add_argument("--plan", help="also check this plan (mission plan's JSON) against each robot's limits")
    parser.add_argument("--timeout", default="10", help="seconds to wait for each autopilot (default 10)")
    parser.add_argument("--link-wait", default="3", help="seconds to wait for the other nodes on the link (default 3)")
    parser.add_argument("--camera-seconds", default="2", help="seconds of camera frames to count (default 2)")
    parser.add_argument("--no-link", action="store_true", help="skip the Zenoh link check")
    parser.add_argument("--strict", action="store_true", help="exit 1 on a WARN too")


def _seconds(text: str, key: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"must be a number of seconds, got {text!r}", key) from None
    if not (math.isfinite(value) and 0 < value <= 600):
        raise InputError(f"must be in (0, 600] s, got {value:g}", key)
    return value


@dataclass
class AutopilotReading:
    """What `read_autopilot` got (None: not received)."""

    answered: bool = False
    open_error: str = ""      # MAVSDK could not open the connection (no such device, port busy)
    heartbeat_sysid: Optional[int] = None
    params: dict[str, Optional[float]] = field(default_factory=dict)
    fix_type: Optional[int] = None
    satellites: Optional[int] = None
    battery_percent: Optional[float] = None
    origin: Optional[object] = None   # mission.frames.GeoPoint
    clock_offset_s: Optional[float] = None   # this computer's clock - the autopilot's SYSTEM_TIME


async def _poll(get, ok, timeout: float):
    """The first value of `await get()` for which ok(value), or None after `timeout` s."""
    deadline = time.monotonic() + timeout
    while True:
        with contextlib.suppress(Exception):
            value = await get()
            if ok(value):
                return value
        if time.monotonic() > deadline:
            return None
        await asyncio.sleep(0.1)


async def read_autopilot(url: str, timeout: float) -> AutopilotReading:
    """Connect MAVSDK to `url` and read the parameters and telemetry the preflight checks."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from mission.frames import GeoPoint
    from mission.sim.params import INT32, PX4_PARAMS
    from mission.vehicle import route_mavsdk_log

    route_mavsdk_log()
    out = AutopilotReading()
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        try:
            await sdk.add_any_connection(url)
        except Exception as exc:   # MavsdkConnectionError: a missing or busy serial device, a bad address
            out.open_error = str(exc) or type(exc).__name__
            return out
        system = await sdk.first_autopilot(timeout_s=timeout)
        if system is None:
            return out
        out.answered = True
        param, tel = ParamAsync(system), TelemetryAsync(system)
        try:
            with contextlib.suppress(Exception):
                out.heartbeat_sysid = int(await system.get_system_id())
            timeouts = 0
            for name in pf.SAFETY_PARAMS:
                value = None
                if timeouts < 3:   # an autopilot that answers no parameter request: not 27 timeouts
                    is_int = PX4_PARAMS[name].type == INT32
                    try:
                        value = await (param.get_param_int(name) if is_int else param.get_param_float(name))
                        timeouts = 0
                    except Exception as exc:   # ParamError: DOES_NOT_EXIST, TIMEOUT, WRONG_TYPE
                        log.debug("%s: %s: %s", url, name, exc)
                        timeouts += "TIMEOUT" in str(exc)
                out.params[name] = value
            gps = await _poll(tel.gps_info, lambda g: g.num_satellites > 0 or int(g.fix_type) > 1, 3.0)
            if gps is not None:
                out.fix_type, out.satellites = int(gps.fix_type), int(gps.num_satellites)
            bat = await _poll(tel.battery, lambda b: math.isfinite(b.remaining_percent), 3.0)
            out.battery_percent = None if bat is None else float(bat.remaining_percent)
            origin = await _poll(tel.get_gps_global_origin, lambda o: math.isfinite(o.latitude_deg), 3.0)
            if origin is not None:
                out.origin = GeoPoint(origin.latitude_deg, origin.longitude_deg, origin.altitude_m)
            out.clock_offset_s = await _clock_offset(tel)
        finally:
            param.destroy()
            tel.destroy()
    return out


async def _clock_offset(tel, samples: int = 3, timeout: float = 3.5) -> Optional[float]:
    """The smallest (this computer's time at arrival - SYSTEM_TIME.time_unix_usec) over a few samples
    (PX4 sends it at 1 Hz from its GPS-set clock; 0 before it knows the time): transport and
    scheduling only ever delay a sample, so the least delayed one is the best estimate (NTP's
    minimum-delay filter). The subscription task is cancelled before the plugin is destroyed (an
    `async for` hangs after destroy: DESIGN §6)."""
    offsets: list[float] = []

    async def collect():
        async for us in tel.subscribe_unix_epoch_time():
            if us > 0:
                offsets.append(time.time() - us * 1e-6)
            if len(offsets) >= samples:
                return

    task = asyncio.create_task(collect())
    await asyncio.wait({task}, timeout=timeout)
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError, Exception):
        await task
    return min(offsets) if offsets else None


def autopilot_checks(cfg, reading: AutopilotReading, timeout: float) -> list[pf.Check]:
    from mission.frames import geodetic_to_ned

    who = f"robot{cfg.robot}"
    if reading.open_error:
        device = cfg.autopilot_url.split("://", 1)[-1].split(":", 1)[0]
        return [pf.Check(f"{who} autopilot", pf.FAIL, f"{cfg.autopilot_url}: cannot open it ({reading.open_error})",
                         f"is {device} there and free (`mission run` holds it while it runs)? check autopilot_url")]
    if not reading.answered:
        return [pf.Check(f"{who} autopilot", pf.FAIL, f"{cfg.autopilot_url}: no answer in {timeout:g} s",
                         "power the Pixhawk; check the cable, autopilot_url and its baud (SER_TEL2_BAUD)")]
    out = [pf.Check(f"{who} autopilot", pf.PASS, f"{cfg.autopilot_url}: sysid {reading.heartbeat_sysid}")]
    out += pf.check_params(reading.params, who)
    out += pf.check_telem(cfg.robot, cfg.autopilot_url, reading.params)
    out.append(pf.check_gps(cfg.robot, reading.fix_type, cfg.limits.gps_fix_min, reading.satellites))
    dist = None
    if reading.origin is not None:
        dist = float(np.linalg.norm(geodetic_to_ned(reading.origin, cfg.world_origin)[:2]))
    out.append(pf.check_origin(cfg.robot, dist))
    out.append(pf.check_battery(cfg.robot, reading.battery_percent, cfg.limits.battery_min_percent))
    out.append(pf.check_clock_offset(cfg.robot, reading.clock_offset_s, cfg.limits.clock_skew_max))
    return out


# -- the Pi -------------------------------------------------------------------------------------------
def camera_check(cfg, seconds: float) -> pf.Check:
    cam = cfg.camera
    if cam.source in ("none", "synthetic"):
        return pf.check_camera(cfg.robot, cam.source, None, seconds, None)
    if cam.source == "recorded":   # the recording opens and its frames decode (for `seconds` at most)
        try:
            from perception.sources.recorded import RecordedSource
            source = RecordedSource(cam.recording)
            frames, t0 = 0, time.monotonic()
            try:
                for _ in source:
                    frames += 1
                    if time.monotonic() - t0 > seconds:
                        break
            finally:
                source.close()
        except Exception as exc:
            return pf.check_camera(cfg.robot, "recorded", None, seconds, None, f"{cam.recording}: {exc}")
        return pf.check_camera(cfg.robot, "recorded", frames, seconds, None)
    try:   # realsense: open it as the runner does and count the frames it delivers
        from perception.sources.realsense import RealSenseSource
        eye = (np.eye(4), np.zeros(3), np.zeros(3))
        source = RealSenseSource(cfg.perception, lambda _t: eye)
        source.start()
    except Exception as exc:   # RealSenseUnavailable, missing pyrealsense2
        return pf.check_camera(cfg.robot, "realsense", None, seconds, None, str(exc))
    frames, t0 = 0, time.monotonic()
    try:
        while time.monotonic() - t0 < seconds:
            frames += source.read() is not None
    finally:
        source.stop()
    return pf.check_camera(cfg.robot, "realsense", frames, time.monotonic() - t0, float(cfg.perception.realsense.fps))


def log_dir_check(robot: int, path: Path) -> pf.Check:
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if existing.exists() and not existing.is_dir():
        return pf.check_log_dir(robot, str(path), False, None, f"{existing} is not a folder")
    writable = os.access(existing, os.W_OK | os.X_OK)
    try:
        free = shutil.disk_usage(existing).free
    except OSError:
        free = None
    err = "" if writable else ("not writable by this user" if existing == path else
                               f"does not exist and {existing} is not writable by this user")
    return pf.check_log_dir(robot, str(path), writable, free, err)


def key_check(who: str, key_file: Optional[Path], generated: bool = False) -> pf.Check:
    from mission.link.auth import KeyFileError, parse_key

    if key_file is None:
        return pf.check_key_file(who, None, None)
    if generated and not key_file.exists():
        return pf.Check(f"{who} link key", pf.SKIP, f"{key_file}: generated on first use (link.generate_key, simulation)")
    try:
        mode = key_file.stat().st_mode
        parse_key(key_file.read_text(), str(key_file))
    except FileNotFoundError:
        return pf.check_key_file(who, str(key_file), None, f"{key_file}: not found")
    except (OSError, UnicodeDecodeError, KeyFileError) as exc:
        return pf.check_key_file(who, str(key_file), None, str(getattr(exc, "strerror", None) or exc))
    return pf.check_key_file(who, str(key_file), mode)


def tls_key_check(who: str, path: Path) -> pf.Check:
    """The link's TLS private key: present and readable by this user only."""
    try:
        mode = path.stat().st_mode
    except OSError as exc:
        return pf.Check(f"{who} TLS key", pf.FAIL, f"{path}: {exc.strerror or exc}",
                        "make the certificates with scripts/make-link-certs.sh and copy this node's")
    if mode & 0o077:
        return pf.Check(f"{who} TLS key", pf.FAIL, f"{path}: mode {mode & 0o777:o}, readable by others",
                        f"chmod 600 {path}")
    return pf.Check(f"{who} TLS key", pf.PASS, f"{path}: mode {mode & 0o777:o}")


class _Timex(ctypes.Structure):
    """struct timex of adjtimex(2) (Linux, 64-bit longs): the fields read here come first."""

    _fields_ = [("modes", ctypes.c_uint), ("offset", ctypes.c_long), ("freq", ctypes.c_long),
                ("maxerror", ctypes.c_long), ("esterror", ctypes.c_long), ("status", ctypes.c_int),
                ("_rest", ctypes.c_byte * 160)]


def read_clock() -> tuple[Optional[bool], Optional[float]]:
    """(synchronised, estimated error s) from the kernel's NTP state (adjtimex with modes 0, read only);
    (None, None) where it cannot be read. TIME_ERROR (5) or STA_UNSYNC (0x40): not synchronised."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        tx = _Timex()
        state = libc.adjtimex(ctypes.byref(tx))
    except (OSError, AttributeError):
        return None, None
    if state < 0:
        return None, None
    synced = state != 5 and not tx.status & 0x40
    return synced, tx.esterror * 1e-6


def plan_check(cfg, plan_path: str) -> pf.Check:
    """The plan against this robot's limits with the runner's own rules (mission/plan_rules.py)."""
    from mission.plan_rules import PlanArrays
    from mission.safety import SafetySupervisor
    from planner.plan import Plan

    try:
        plan = Plan.load(plan_path)
        arrays = PlanArrays.of(plan)
    except (InputError, AttributeError, KeyError, TypeError, ValueError) as exc:
        return pf.check_plan(cfg.robot, [], str(exc))
    refusals = SafetySupervisor(cfg.limits).check_plan(arrays, cfg.robot, cfg.core_settings().rope_constants)
    return pf.check_plan(cfg.robot, [str(r) for r in refusals])


async def link_checks(nodes, wait_s: float) -> list[pf.Check]:
    """Open every given node's link at once (`nodes`: (name, LinkSettings)), so that nodes checked
    together on one machine see each other, and wait for the others' liveliness tokens."""
    from mission.link.session import Link

    out: list[pf.Check] = []
    async with contextlib.AsyncExitStack() as stack:
        links = {}
        for who, settings in nodes:
            try:
                links[who] = await stack.enter_async_context(Link(settings, who))
            except Exception as exc:   # LinkError (endpoints, TLS files), KeyFileError
                out.append(pf.check_link(who, [], str(exc)))
        deadline = time.monotonic() + wait_s
        for who, link in links.items():
            others = {"robot1", "robot2", "ground"} - {who}
            missing = await link.wait_alive(others, max(0.0, deadline - time.monotonic()))
            out.append(pf.check_link(who, missing, waited_s=wait_s))
    return out


# -- the command ----------------------------------------------------------------------------------
async def _check(args, cfgs, ground) -> tuple[list[pf.Check], bool]:
    from mission.safety import SafetyLimits

    timeout = _seconds(args.timeout, "--timeout")
    link_wait = _seconds(args.link_wait, "--link-wait")
    cam_s = _seconds(args.camera_seconds, "--camera-seconds")
    checks: list[pf.Check] = []
    readings = {}
    timed_out = False
    for cfg in cfgs:
        print(f"robot{cfg.robot}: reading the autopilot at {cfg.autopilot_url} ...", flush=True)
    got = await asyncio.gather(*(read_autopilot(cfg.autopilot_url, timeout) for cfg in cfgs))   # side by side
    for cfg, reading in zip(cfgs, got):
        readings[cfg.robot] = reading
        timed_out |= not reading.answered and not reading.open_error
        checks += autopilot_checks(cfg, reading, timeout)
    sysids = {r: int(x.params["MAV_SYS_ID"]) for r, x in readings.items() if x.params.get("MAV_SYS_ID") is not None}
    for cfg in cfgs:
        reading = readings[cfg.robot]
        if reading.answered:
            checks.append(pf.check_sysid(cfg.robot, sysids.get(cfg.robot), reading.heartbeat_sysid,
                                         {r: s for r, s in sysids.items() if r != cfg.robot} or None))
    for cfg in cfgs:
        who = f"robot{cfg.robot}"
        if cfg.camera.source != "none":
            checks.append(await asyncio.to_thread(camera_check, cfg, cam_s))
        checks.append(log_dir_check(cfg.robot, cfg.log_dir))
        checks.append(key_check(who, cfg.link.key_file, cfg.link.generate_key))
        if cfg.link.tls is not None and cfg.link.tls.key is not None:
            checks.append(tls_key_check(who, cfg.link.tls.key))
        if args.plan:
            checks.append(plan_check(cfg, args.plan))
    nodes = [(f"robot{c.robot}", c.link) for c in cfgs]
    if ground is not None:
        nodes.append(("ground", ground.link))
        checks.append(key_check("ground", ground.link.key_file, ground.link.generate_key))
        if ground.link.tls is not None and ground.link.tls.key is not None:
            checks.append(tls_key_check("ground", ground.link.tls.key))
    synced, err = read_clock()
    skew = min((c.limits.clock_skew_max for c in cfgs), default=SafetyLimits.__dataclass_fields__["clock_skew_max"].default)
    checks.append(pf.check_clock("this computer", synced, err, skew))
    if not args.no_link:
        checks += await link_checks(nodes, link_wait)
    return checks, timed_out


def run(args: argparse.Namespace) -> int:
    from mission.config import RobotConfig

    from mission.ground import GroundConfig

    if not args.configs and not args.ground:
        raise InputError("give a robot config (ROBOT.yaml) and/or --ground GROUND.yaml", "ROBOT.yaml")
    cfgs = [RobotConfig.load(p) for p in args.configs]
    ground = GroundConfig.load(args.ground) if args.ground else None
    robots = [c.robot for c in cfgs]
    if len(set(robots)) != len(robots):
        raise InputError(f"two configs for robot{robots[0]}: give each robot's config once", "ROBOT.yaml")
    if args.plan and not Path(args.plan).is_file():
        raise InputError(f"file not found: {args.plan}", "--plan")
    checks, timed_out = asyncio.run(_check(args, cfgs, ground))
    print(pf.table(checks))
    print(pf.summary(checks))
    code = pf.exit_code(checks, timed_out)
    if code == pf.EXIT_OK and args.strict and any(c.status == pf.WARN for c in checks):
        code = pf.EXIT_FAILED
    return code
