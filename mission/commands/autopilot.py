"""`mission autopilot`: run one PX4-free mock autopilot until interrupted.

    mission autopilot --port 14540 --home 37.41,-5.99,30 [--sysid 1] [--host 127.0.0.1] [--gps-fix rtk_fixed]
                      [--param COM_OBL_RC_ACT=5 ...]

It sends MAVLink 2 to udp HOST:PORT, where MAVSDK listens (``udpin://HOST:PORT``, e.g. the runner's
``autopilot_url``). SIGINT and SIGTERM stop it cleanly (exit 0 on SIGTERM, 130 on Ctrl-C).
"""
from __future__ import annotations

import argparse
import logging
import signal
import threading

from mission.exitcodes import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
from mission.frames import GeoPoint
from mission.observation import GPS_FIX_TYPES
from planner.validate import InputError

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", required=True, type=str, help="UDP port MAVSDK listens on (udpin://HOST:PORT)")
    parser.add_argument("--home", required=True, help="home and EKF origin 'lat,lon,alt' (degrees, degrees, m AMSL)")
    parser.add_argument("--sysid", default="1", help="MAVLink system id, 1..254 (default 1)")
    parser.add_argument("--host", default="127.0.0.1", help="address to send to (default 127.0.0.1)")
    parser.add_argument("--gps-noise", default="0", help="std. dev. of the reported position noise, m (default 0)")
    parser.add_argument("--gps-fix", default="fix_3d",
                        help="GPS fix type it reports: " + ", ".join(GPS_FIX_TYPES) + " (default fix_3d; "
                             "rtk_float or rtk_fixed to rehearse configs with gps_fix_min: rtk_float)")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="a PX4 parameter it serves (and flies by) other than PX4's default, e.g. "
                             "COM_OBL_RC_ACT=5; repeat for more (names: mission/sim/params.py)")


def _int(text: str, key: str, lo: int, hi: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise InputError(f"must be an integer, got {text!r}", key) from None
    if not lo <= value <= hi:
        raise InputError(f"must be in {lo}..{hi}, got {value}", key)
    return value


def _float(text: str, key: str, lo: float) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"must be a number, got {text!r}", key) from None
    if not value >= lo:
        raise InputError(f"must be >= {lo:g}, got {value}", key)
    return value


def _params(items: list[str]) -> dict[str, float]:
    """--param NAME=VALUE items, each checked against PX4's table (type and range)."""
    from mission.sim.params import PX4_PARAMS, ParamTable

    out: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip().upper()
        if not sep or name not in PX4_PARAMS:
            raise InputError(f"must be NAME=VALUE with NAME one of {', '.join(PX4_PARAMS)}, got {item!r}", "--param")
        try:
            out[name] = float(text)
            ParamTable().set(name, out[name])
        except ValueError as exc:
            raise InputError(f"{item!r}: {exc}", "--param") from None
    return out


def run(args: argparse.Namespace) -> int:
    from mission.sim.autopilot import MockAutopilot

    port = _int(args.port, "--port", 1, 65535)
    sysid = _int(args.sysid, "--sysid", 1, 254)
    home = GeoPoint.parse(args.home, "--home")
    noise = _float(args.gps_noise, "--gps-noise", 0.0)
    if args.gps_fix not in GPS_FIX_TYPES:
        raise InputError(f"must be one of {', '.join(GPS_FIX_TYPES)}, got {args.gps_fix!r}", "--gps-fix")
    fix = GPS_FIX_TYPES[args.gps_fix]
    params = _params(args.param)

    stop = threading.Event()
    received: list[int] = []

    def on_signal(signum, _frame):
        received.append(signum)
        stop.set()

    ap = MockAutopilot(port, home, sysid=sysid, host=args.host, gps_noise_m=noise, gps_fix=fix, params=params)
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            ap.start()
        except OSError as exc:
            raise InputError(f"cannot use address {args.host!r}: {exc.strerror or exc}", "--host") from None
        log.info("mock autopilot sysid %d, home %s, GPS %s%s: sending to udp %s:%d (MAVSDK: udpin://%s:%d)",
                 sysid, home, args.gps_fix, "".join(f", {n}={v:g}" for n, v in params.items()),
                 args.host, port, args.host, port)
        while not stop.wait(0.5) and ap.running:
            pass
        try:
            ap.stop()
        except RuntimeError as exc:
            log.error("%s", exc)
            return EXIT_FAILED
    finally:
        ap.stop() if ap.running else None
        for s, handler in old.items():
            signal.signal(s, handler)
    log.info("mock autopilot stopped")
    return EXIT_INTERRUPTED if received and received[0] == signal.SIGINT else EXIT_OK
