"""`mission check`'s decisions, as pure functions of what was read (no I/O): one `Check` per line of
the preflight table, each PASS, WARN, FAIL or SKIP with the fix to apply.

The shell that reads the rig (MAVSDK telemetry and param plugin, the camera, the file system, the
Zenoh link, the kernel clock) is `mission/commands/check.py`. What each rule protects (the safety
case of README "Safety" and docs/px4-setup.md):

- The pilot always wins: a mapped flight-mode switch with a manual/position mode on it, RC input
  not disabled, sticks that take over (COM_RC_OVERRIDE), RC loss not ignored in Offboard.
- A dead runner is stopped by PX4: COM_OF_LOSS_T short, COM_OBL_RC_ACT a mode that stops the
  vehicle where it is (never Return: a lone robot climbing to RTL_RETURN_ALT drags the rope and the
  other robot; never Terminate/Disarm: it falls).
- Failsafes that fly Return (NAV_RCL_ACT, NAV_DLL_ACT, GF_ACTION, COM_LOW_BAT_ACT) are WARN: PX4
  ships NAV_RCL_ACT = 2 (Return) and the team decides; Terminate / Disarm are FAIL.
- The two vehicles are told apart (MAV_SYS_ID distinct), the Pi's TELEM link is what its
  `autopilot_url` says, GPS is fused and its fix meets `limits.gps_fix_min`.

Statuses: FAIL = do not fly; WARN = fly only if the team accepts it (the fix says what to change);
SKIP = does not apply to this rig (e.g. the TELEM checks on a UDP link). `exit_code` maps them to the
README's codes.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Iterable, Mapping, Optional, Sequence

from mission.exitcodes import EXIT_FAILED, EXIT_OK, EXIT_TIMEOUT
from mission.observation import GPS_FIX_TYPES

PASS, WARN, FAIL, SKIP = "PASS", "WARN", "FAIL", "SKIP"
_ORDER = {PASS: 0, SKIP: 0, WARN: 1, FAIL: 2}

#: exit codes (mission.exitcodes): 0 nothing failed, 1 a check failed, 3 an autopilot did not answer

#: the parameters `check_params` reads (the shell asks the autopilot for exactly these)
SAFETY_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_OVERRIDE", "COM_RC_IN_MODE", "COM_RCL_EXCEPT",
                 "NAV_RCL_ACT", "NAV_DLL_ACT", "GF_ACTION", "COM_LOW_BAT_ACT", "RC_MAP_FLTMODE",
                 "COM_FLTMODE1", "COM_FLTMODE2", "COM_FLTMODE3", "COM_FLTMODE4", "COM_FLTMODE5", "COM_FLTMODE6",
                 "RC_MAP_OFFB_SW", "MAV_SYS_ID", "EKF2_GPS_CTRL", "GPS_1_CONFIG", "RTL_RETURN_ALT",
                 "MAV_0_CONFIG", "MAV_0_MODE", "MAV_1_CONFIG", "MAV_1_MODE", "SER_TEL1_BAUD", "SER_TEL2_BAUD")

#: the longest offboard-loss timeout the safety case accepts [s] (README: PX4 holds a vehicle whose
#: setpoints stop within COM_OF_LOSS_T, 1 s by default)
MAX_OFFBOARD_LOSS_S = 1.0
#: EKF origin further than this from world_origin [m]: WARN (PX4's projection error grows with the
#: distance, ~0.2 %); further than the FAIL distance: a wrong site or a typo in world_origin
ORIGIN_WARN_M, ORIGIN_FAIL_M = 100.0, 5000.0
#: free space in log_dir [bytes]: FAIL below, WARN below the second (a run writes ~10-50 MB)
LOG_FREE_FAIL, LOG_FREE_WARN = 200 * 2**20, 2 * 2**30
#: a camera delivering less than this share of its configured rate: FAIL (WARN below the second)
CAMERA_FAIL_SHARE, CAMERA_WARN_SHARE = 0.5, 0.9

_FLTMODE_NAMES = {-1: "unassigned", 0: "Manual", 1: "Altitude", 2: "Position", 3: "Mission", 4: "Hold", 5: "Return",
                  6: "Acro", 7: "Offboard", 8: "Stabilized", 10: "Takeoff", 11: "Land"}
_PILOT_MODES = {0, 1, 2, 8}  # modes in which the pilot flies with the sticks
_OBL = {0: "Position mode", 1: "Altitude mode", 2: "Stabilized", 3: "Return mode", 4: "Land mode", 5: "Hold mode",
        6: "Terminate", 7: "Disarm"}
_NAV_ACT = {0: "disabled", 1: "Hold mode", 2: "Return mode", 3: "Land mode", 4: "Terminate", 5: "Terminate",
            6: "Disarm"}
_GF_ACT = {0: "none", 1: "warning", 2: "Hold mode", 3: "Return mode", 4: "Terminate", 5: "Land mode"}
_SERIAL_PORTS = {101: ("TELEM 1", "SER_TEL1_BAUD"), 102: ("TELEM 2", "SER_TEL2_BAUD")}
_MAV_MODES = {0: "Normal", 1: "Custom", 2: "Onboard", 3: "OSD", 4: "Magic", 5: "Config", 7: "Minimal",
              8: "External Vision", 10: "Gimbal", 11: "Onboard Low Bandwidth", 12: "uAvionix", 13: "Low Bandwidth"}


@dataclass(frozen=True)
class Check:
    """One line of the table: what (`name`, e.g. "robot1 COM_OBL_RC_ACT"), the verdict, what was seen
    (`detail`) and what to do about it (`fix`, empty for PASS)."""

    name: str
    status: str
    detail: str
    fix: str = ""

    def __post_init__(self) -> None:
        if self.status not in _ORDER:
            raise ValueError(f"status must be PASS, WARN, FAIL or SKIP, got {self.status!r}")


Values = Mapping[str, Optional[float]]


def _v(values: Values, name: str) -> Optional[int]:
    v = values.get(name)
    return None if v is None else int(v)


def _missing(who: str, name: str) -> Check:
    return Check(f"{who} {name}".strip(), FAIL, "not read from the autopilot",
                 f"check the PX4 version (v1.14 or later names it {name}) and the link, then run again")


# -- PX4 parameters -------------------------------------------------------------------------------
def check_params(values: Values, who: str = "") -> list[Check]:
    """The safety parameters (`SAFETY_PARAMS`; None = could not be read). `who` prefixes each name."""
    p = (who + " ") if who else ""
    out: list[Check] = []

    def need(name: str) -> Optional[int]:
        if values.get(name) is None:
            out.append(_missing(who, name))
            return None
        return _v(values, name)

    t = values.get("COM_OF_LOSS_T")
    if t is None:
        need("COM_OF_LOSS_T")
    elif t > MAX_OFFBOARD_LOSS_S + 1e-6 or t <= 0:
        out.append(Check(p + "COM_OF_LOSS_T", FAIL, f"{t:g} s: PX4 flies on a dead runner's last setpoint that long",
                         f"set COM_OF_LOSS_T to 0.5-{MAX_OFFBOARD_LOSS_S:g} s (PX4 default 1.0)"))
    else:
        out.append(Check(p + "COM_OF_LOSS_T", PASS, f"{t:g} s"))

    a = need("COM_OBL_RC_ACT")
    if a is not None:
        what = _OBL.get(a, f"value {a}")
        if a in (0, 1, 4, 5):
            out.append(Check(p + "COM_OBL_RC_ACT", PASS, f"{a} = {what} on offboard loss"
                             + (" (PX4 default; the runner reports it as 'left OFFBOARD')" if a == 0 else "")))
        else:
            why = {3: "climbs to RTL_RETURN_ALT alone, dragging the rope and the other robot",
                   2: "needs the pilot on the sticks at once", 6: "cuts the motors: it falls",
                   7: "cuts the motors: it falls"}.get(a, "not a PX4 value")
            out.append(Check(p + "COM_OBL_RC_ACT", FAIL, f"{a} = {what} on offboard loss: {why}",
                             "set COM_OBL_RC_ACT to 0 (Position mode, PX4 default) or 5 (Hold mode)"))

    ov = need("COM_RC_OVERRIDE")
    if ov is not None:
        if not ov & 1:
            out.append(Check(p + "COM_RC_OVERRIDE", FAIL, f"{ov}: sticks do not take over in Hold (after an abort)",
                             "set COM_RC_OVERRIDE to 3 (bit 0 auto modes + bit 1 offboard)"))
        elif not ov & 2:
            out.append(Check(p + "COM_RC_OVERRIDE", WARN, f"{ov} (PX4 default): sticks do not end OFFBOARD; the "
                             "pilot takes over with the mode switch only", "set COM_RC_OVERRIDE to 3"))
        elif ov & 4:
            out.append(Check(p + "COM_RC_OVERRIDE", WARN, f"{ov}: the throttle stick is ignored for the take-over",
                             "set COM_RC_OVERRIDE to 3"))
        else:
            out.append(Check(p + "COM_RC_OVERRIDE", PASS, f"{ov}: sticks take over from auto modes and OFFBOARD"))

    im = need("COM_RC_IN_MODE")
    if im is not None:
        if im in (1, 4):
            what = "joystick only: the RC is ignored" if im == 1 else "stick input disabled"
            out.append(Check(p + "COM_RC_IN_MODE", FAIL, f"{im} = {what}: the pilot cannot take over",
                             "set COM_RC_IN_MODE to 0 (RC only) or 3 (PX4 default)"))
        else:
            out.append(Check(p + "COM_RC_IN_MODE", PASS, f"{im}: RC transmitter accepted"))

    out.extend(_mode_switch(values, p, need))

    ex = need("COM_RCL_EXCEPT")
    if ex is not None:
        if ex & 4:
            out.append(Check(p + "COM_RCL_EXCEPT", FAIL, f"{ex}: RC loss is ignored in OFFBOARD: the runner flies on "
                             "with no pilot", "clear bit 2 (Offboard) of COM_RCL_EXCEPT (PX4 default 0)"))
        else:
            out.append(Check(p + "COM_RCL_EXCEPT", PASS, f"{ex}: RC loss is a failsafe in OFFBOARD"))

    rtl = values.get("RTL_RETURN_ALT")
    rtl_txt = f"climbs to RTL_RETURN_ALT {rtl:g} m" if rtl is not None else "climbs to RTL_RETURN_ALT"
    for name, table in (("NAV_RCL_ACT", _NAV_ACT), ("NAV_DLL_ACT", _NAV_ACT), ("GF_ACTION", _GF_ACT)):
        v = need(name)
        if v is None:
            continue
        what = table.get(v, f"value {v}")
        if what in ("Terminate", "Disarm"):
            out.append(Check(p + name, FAIL, f"{v} = {what}: the vehicle falls", f"set {name} to Hold or Land mode"))
        elif what == "Return mode":
            out.append(Check(p + name, WARN, f"{v} = Return: a lone robot {rtl_txt}, dragging the rope"
                             + (" (PX4 default)" if name == "NAV_RCL_ACT" else ""),
                             f"set {name} to " + ("1 (Hold) or 3 (Land)" if name != "GF_ACTION" else "2 (Hold) or 5 (Land)")))
        else:
            out.append(Check(p + name, PASS, f"{v} = {what}"))

    bat = need("COM_LOW_BAT_ACT")
    if bat is not None:
        if bat == 3:
            out.append(Check(p + "COM_LOW_BAT_ACT", WARN, "3 = Return at critical battery: a lone robot climbs with the "
                             "rope", "set COM_LOW_BAT_ACT to 0 (warning; the runner aborts at battery_min_percent) or 2"))
        else:
            out.append(Check(p + "COM_LOW_BAT_ACT", PASS, f"{bat}"))

    g = need("EKF2_GPS_CTRL")
    if g is not None:
        if not g & 1:
            out.append(Check(p + "EKF2_GPS_CTRL", FAIL, f"{g}: GPS position not fused: no global position, no offboard",
                             "set EKF2_GPS_CTRL to 7 (PX4 default)"))
        else:
            out.append(Check(p + "EKF2_GPS_CTRL", PASS, f"{g}: GPS position fused"))
    gc = need("GPS_1_CONFIG")
    if gc is not None:
        if gc == 0:
            out.append(Check(p + "GPS_1_CONFIG", FAIL, "0: no GPS driver runs", "set GPS_1_CONFIG to the receiver's "
                             "port (201 = GPS 1, PX4 default) and reboot"))
        else:
            out.append(Check(p + "GPS_1_CONFIG", PASS, f"{gc}" + (" (GPS 1)" if gc == 201 else "")))
    return out


def _mode_switch(values: Values, p: str, need) -> list[Check]:
    ch = need("RC_MAP_FLTMODE")
    if ch is None:
        return []
    if ch == 0:
        return [Check(p + "RC_MAP_FLTMODE", FAIL, "0: no flight mode switch: the pilot cannot switch out of OFFBOARD",
                      "map the mode switch channel in QGroundControl (Radio / Flight Modes)")]
    slots = {i: _v(values, f"COM_FLTMODE{i}") for i in range(1, 7)}
    pilot = [f"{i}={_FLTMODE_NAMES.get(m, m)}" for i, m in slots.items() if m in _PILOT_MODES]
    if not pilot:
        seen = ", ".join(f"{i}={_FLTMODE_NAMES.get(m, m)}" for i, m in slots.items() if m is not None)
        return [Check(p + "RC_MAP_FLTMODE", FAIL, f"channel {ch}, but no slot flies Position/Altitude/Manual ({seen})",
                      "put Position mode on a mode-switch slot (COM_FLTMODE1..6 = 2)")]
    out = [Check(p + "RC_MAP_FLTMODE", PASS, f"channel {ch}, take-over slots {', '.join(pilot)}")]
    if values.get("RC_MAP_OFFB_SW") is not None and _v(values, "RC_MAP_OFFB_SW"):
        out.append(Check(p + "RC_MAP_OFFB_SW", WARN, f"channel {_v(values, 'RC_MAP_OFFB_SW')}: an offboard switch "
                         "overrides the mode switch's choice; leaving OFFBOARD lands in an unpredictable mode",
                         "set RC_MAP_OFFB_SW to 0; the runner asks for OFFBOARD itself"))
    return out


def check_sysid(robot: int, sysid: Optional[int], heartbeat_sysid: Optional[int] = None,
                others: Mapping[int, int] | None = None) -> Check:
    """MAV_SYS_ID of `robot` (None: not read). `others`: robot -> MAV_SYS_ID of the other robots
    checked in the same run. The convention (docs/px4-setup.md): MAV_SYS_ID = robot number."""
    name = f"robot{robot} MAV_SYS_ID"
    if sysid is None:
        return Check(name, FAIL, "not read from the autopilot", "check the link and run again")
    same = [r for r, s in (others or {}).items() if r != robot and s == sysid]
    if same:
        return Check(name, FAIL, f"{sysid}, the same as robot{same[0]}'s: QGroundControl and MAVLink routing cannot "
                     "tell the vehicles apart", f"set MAV_SYS_ID to {robot} on robot{robot} (and reboot PX4)")
    if heartbeat_sysid is not None and heartbeat_sysid != sysid:
        return Check(name, WARN, f"{sysid}, but the heartbeat says {heartbeat_sysid}: set but PX4 not rebooted",
                     "reboot PX4")
    if sysid == robot:
        return Check(name, PASS, f"{sysid}" + (" (distinct from the other robot)" if others else ""))
    if sysid == 1 and robot != 1:
        return Check(name, FAIL, "1 = PX4's default, which robot1 uses", f"set MAV_SYS_ID to {robot} and reboot PX4")
    if others:
        return Check(name, PASS, f"{sysid} (distinct from the other robot)")
    return Check(name, WARN, f"{sysid}: cannot tell from here that the other robot's differs",
                 f"set MAV_SYS_ID to {robot} (the convention), or check both robots in one run")


_SERIAL_URL = re.compile(r"^serial://(?P<dev>/[^:\s]+)(:(?P<baud>\d+))?$")


def check_telem(robot: int, url: str, values: Values) -> list[Check]:
    """The Pi's MAVLink link: the PX4 instance on a TELEM port at the URL's baud, Onboard mode."""
    name = f"robot{robot} TELEM link"
    m = _SERIAL_URL.match(url)
    if not m:
        return [Check(name, SKIP, f"{url}: not a serial link (simulation or a network link)")]
    baud = int(m["baud"]) if m["baud"] else None
    instances = []
    for i in (0, 1):
        cfg = values.get(f"MAV_{i}_CONFIG")
        if cfg is not None and int(cfg) in _SERIAL_PORTS:
            port, baud_param = _SERIAL_PORTS[int(cfg)]
            instances.append((i, port, baud_param, values.get(baud_param), values.get(f"MAV_{i}_MODE")))
    matching = [x for x in instances if baud is None or (x[3] is not None and int(x[3]) == baud)]
    if not matching:
        seen = ", ".join(f"MAV_{i}_CONFIG={port} at {int(b) if b is not None else '?'} baud" for i, port, _, b, _ in instances)
        return [Check(name, FAIL, f"{url}: no PX4 MAVLink instance on a TELEM port at {baud} baud ({seen or 'none'})",
                      "wire the Pi to TELEM 2; set MAV_1_CONFIG = 102 (TELEM 2), SER_TEL2_BAUD = 921600, "
                      "MAV_1_MODE = 2 (Onboard); reboot PX4")]
    i, port, baud_param, b, mode = (sorted(matching, key=lambda x: x[1] != "TELEM 2"))[0]
    out = [Check(name, PASS if port == "TELEM 2" else WARN,
                 f"MAVLink instance {i} on {port} at {int(b)} baud ({baud_param})",
                 "" if port == "TELEM 2" else "use TELEM 2 for the Pi; TELEM 1 is the telemetry radio's (QGroundControl)")]
    if mode is None:
        out.append(_missing(f"robot{robot}", f"MAV_{i}_MODE"))
    elif int(mode) == 2:
        out.append(Check(f"robot{robot} MAV_{i}_MODE", PASS, "2 = Onboard"))
    else:
        out.append(Check(f"robot{robot} MAV_{i}_MODE", WARN, f"{int(mode)} = {_MAV_MODES.get(int(mode), '?')}: "
                         "position at 1 Hz until the runner asks for its rates", f"set MAV_{i}_MODE to 2 (Onboard)"))
    return out


# -- telemetry ------------------------------------------------------------------------------------
def check_gps(robot: int, fix_type: Optional[int], minimum: int, satellites: Optional[int] = None) -> Check:
    names = {v: k for k, v in GPS_FIX_TYPES.items()}
    name = f"robot{robot} GPS fix"
    if fix_type is None:
        return Check(name, FAIL, "no GPS_RAW_INT from the autopilot", "check the GPS cable and GPS_1_CONFIG")
    seen = f"{names.get(fix_type, fix_type)}" + (f", {satellites} satellites" if satellites is not None else "")
    if fix_type < minimum:
        return Check(name, FAIL, f"{seen}, below limits.gps_fix_min {names.get(minimum, minimum)}",
                     "wait for the fix (RTK: the base and its corrections link), or lower gps_fix_min knowingly")
    return Check(name, PASS, seen)


def check_origin(robot: int, distance_m: Optional[float]) -> Check:
    """Horizontal distance (m) of the EKF origin (GPS_GLOBAL_ORIGIN) from the config's world_origin."""
    name = f"robot{robot} EKF origin"
    if distance_m is None:
        return Check(name, FAIL, "no EKF origin yet (GPS_GLOBAL_ORIGIN)", "wait for a GPS fix on the ground, or reboot PX4")
    if distance_m > ORIGIN_FAIL_M:
        return Check(name, FAIL, f"{distance_m / 1000:.1f} km from world_origin: another site or a typo",
                     "set world_origin to the surveyed RTK base of this site")
    if distance_m > ORIGIN_WARN_M:
        return Check(name, WARN, f"{distance_m:.0f} m from world_origin", "reboot PX4 at the site so its origin is near")
    return Check(name, PASS, f"{distance_m:.1f} m from world_origin")


def check_battery(robot: int, percent: Optional[float], minimum: float) -> Check:
    name = f"robot{robot} battery"
    if percent is None or not math.isfinite(percent):
        return Check(name, FAIL, "no battery status from the autopilot", "check the power module (BAT1_*)")
    if percent < minimum:
        return Check(name, FAIL, f"{percent:.0f} %, below limits.battery_min_percent {minimum:g}", "charge or swap it")
    if percent < minimum + 20:
        return Check(name, WARN, f"{percent:.0f} %, less than 20 % above battery_min_percent {minimum:g}: a short run",
                     "fly a fresh battery")
    return Check(name, PASS, f"{percent:.0f} %")


# -- the Pi -----------------------------------------------------------------------------------------
def check_camera(robot: int, source: str, frames: Optional[int], seconds: float, rate_hz: Optional[float],
                 error: str = "") -> Check:
    """`frames` read in `seconds` from `source` configured at `rate_hz` (None for a recording)."""
    name = f"robot{robot} camera"
    if source == "none":
        return Check(name, SKIP, "no camera on this robot (camera.source: none)")
    if error:
        fix = ("install it: pip install 'litter-rope[realsense]' (on the Pi: librealsense with its Python wrapper)"
               if "not installed" in error else "plug the RealSense into a USB 3 port; check camera.source")
        return Check(name, FAIL, f"{source}: {error}", fix)
    if source == "synthetic":
        return Check(name, SKIP, "synthetic camera (simulation)")
    if not frames:
        return Check(name, FAIL, f"{source}: no frame in {seconds:.1f} s", "check the camera and its cable")
    if rate_hz is None:
        return Check(name, PASS, f"{source}: {frames} frames")
    got = frames / seconds
    status = FAIL if got < CAMERA_FAIL_SHARE * rate_hz else WARN if got < CAMERA_WARN_SHARE * rate_hz else PASS
    return Check(name, status, f"{source}: {got:.1f} frames/s of {rate_hz:g} configured",
                 "" if status == PASS else "use a USB 3 port and cable; lower perception.realsense.fps knowingly")


def check_log_dir(robot: int, path: str, writable: bool, free_bytes: Optional[int], error: str = "") -> Check:
    name = f"robot{robot} log_dir"
    if error or not writable:
        return Check(name, FAIL, f"{path}: {error or 'not writable'}",
                     f"create it writable for this user (mkdir -p {path}) or set log_dir")
    if free_bytes is None:
        return Check(name, WARN, f"{path}: free space unknown", "")
    free = f"{free_bytes / 2**30:.1f} GiB free"
    if free_bytes < LOG_FREE_FAIL:
        return Check(name, FAIL, f"{path}: {free}", "free space: copy off and delete old flight logs")
    if free_bytes < LOG_FREE_WARN:
        return Check(name, WARN, f"{path}: {free}", "copy off and delete old flight logs")
    return Check(name, PASS, f"{path}: {free}")


def check_key_file(who: str, path: Optional[str], mode: Optional[int], error: str = "") -> Check:
    """The link's HMAC key: `mode` its st_mode permission bits (None: missing), `error` why it cannot be used."""
    name = f"{who} link key"
    if path is None:
        return Check(name, FAIL, "no link.key_file configured", "set link.key_file; copy the same key to all three nodes")
    if error:
        return Check(name, FAIL, error, f"openssl rand -hex 32 > {path}; chmod 600 {path} (the same file on all nodes)")
    if mode is not None and mode & 0o077:
        return Check(name, FAIL, f"{path}: mode {mode & 0o777:o}, readable by others: anyone with it can command the "
                     "robots", f"chmod 600 {path}")
    return Check(name, PASS, f"{path}: mode {(mode or 0) & 0o777:o}")


def check_link(who: str, missing: Iterable[str], error: str = "", waited_s: float = 0.0) -> Check:
    """The Zenoh link: which of the other nodes were seen within `waited_s`."""
    name = f"{who} link"
    if error:
        fix = ("see the key line above" if "key" in error.lower() else
               "check link.listen / link.connect and the TLS files (and that `mission run` is not running here)")
        return Check(name, FAIL, error, fix)
    missing = sorted(missing)
    if missing:
        return Check(name, WARN, f"{', '.join(missing)} not seen in {waited_s:.0f} s",
                     "start them (mission run / mission check / mission status) and check again; check the network")
    return Check(name, PASS, "peer and ground on the link")


def check_clock(who: str, synced: Optional[bool], error_s: Optional[float], skew_max: float) -> Check:
    """The system clock: kernel NTP state and its estimated error [s] against limits.clock_skew_max
    (two robots each within skew_max/2 of true time agree within skew_max)."""
    name = f"{who} clock"
    if synced is None:
        return Check(name, WARN, "synchronisation state unknown", "run chrony or systemd-timesyncd (NTP or GPS time)")
    if not synced:  # WARN, not FAIL: `mission start` measures the robots' disagreement and refuses it
        return Check(name, WARN, "not synchronised (NTP): the robots' clocks may drift apart; start is refused "
                     f"when they disagree by more than clock_skew_max {skew_max:g} s",
                     "start chrony / systemd-timesyncd (or GPS time) and wait for sync")
    if error_s is not None and error_s > skew_max / 2:
        return Check(name, WARN, f"synchronised, estimated error {error_s * 1000:.0f} ms > half of clock_skew_max",
                     "use a closer NTP server or GPS time (chrony + PPS)")
    return Check(name, PASS, "synchronised" + (f", estimated error {error_s * 1000:.1f} ms" if error_s is not None else ""))


def check_clock_offset(robot: int, offset_s: Optional[float], skew_max: float) -> Check:
    """This computer's clock minus the autopilot's GPS time (SYSTEM_TIME), s (None: none received).
    Each robot within skew_max/2 of GPS time keeps the two within limits.clock_skew_max."""
    name = f"robot{robot} clock vs GPS"
    if offset_s is None:
        return Check(name, WARN, "no GPS time from the autopilot (SYSTEM_TIME) yet", "wait for a GPS fix, check again")
    txt = f"this computer is {offset_s * 1000:+.0f} ms from the autopilot's GPS time"
    if abs(offset_s) > skew_max:
        return Check(name, FAIL, f"{txt}: start is refused beyond clock_skew_max {skew_max:g} s",
                     "synchronise the Pi (chrony with the GPS / NTP) and check again")
    if abs(offset_s) > skew_max / 2:
        return Check(name, WARN, f"{txt}, more than half of clock_skew_max {skew_max:g} s", "synchronise the Pi (chrony)")
    return Check(name, PASS, txt)


def check_plan(robot: int, reasons: Sequence[str], error: str = "") -> Check:
    """The plan against this robot's limits (the runner's own check: geofence, separation)."""
    name = f"robot{robot} plan"
    if error:
        return Check(name, FAIL, error, "plan it again (mission plan) and pass that file")
    if reasons:
        return Check(name, FAIL, "; ".join(reasons), "fix the scenario or limits.geofence / min_separation, plan again")
    return Check(name, PASS, "inside the geofence, separation kept (every plan rule the runner applies)")


# -- the verdict ----------------------------------------------------------------------------------
def exit_code(checks: Sequence[Check], timed_out: bool = False) -> int:
    if timed_out:
        return EXIT_TIMEOUT
    return EXIT_FAILED if any(c.status == FAIL for c in checks) else EXIT_OK


def summary(checks: Sequence[Check]) -> str:
    n = {s: sum(c.status == s for c in checks) for s in (PASS, WARN, FAIL, SKIP)}
    return f"{n[PASS]} PASS, {n[WARN]} WARN, {n[FAIL]} FAIL, {n[SKIP]} SKIP"


def table(checks: Sequence[Check], width: int = 100) -> str:
    """The checks as a fixed-width table (STATUS  NAME  DETAIL, the fix indented below), `width` columns."""
    name_w = min(max((len(c.name) for c in checks), default=4), 28)
    lines = []
    indent = 6 + name_w + 2
    for c in checks:
        lines.extend(_wrap(f"{c.status:<4}  {c.name:<{name_w}}  ", c.detail, indent, width))
        if c.fix:
            lines.extend(_wrap(" " * indent + "fix: ", c.fix, indent + 5, width))
    return "\n".join(lines)


def _wrap(head: str, text: str, indent: int, width: int) -> list[str]:
    room = max(width - indent - 1, 10)   # a word longer than a line (a long path) is cut
    words = [w[i:i + room] for w in text.split() for i in range(0, len(w), room)]
    lines, line = [], head
    for w in words:
        if len(line) + len(w) + 1 > width and line.strip() and len(line) > len(head):
            lines.append(line.rstrip())
            line = " " * indent
        line += w + " "
    lines.append(line.rstrip())
    return lines


__all__ = ["Check", "PASS", "WARN", "FAIL", "SKIP", "SAFETY_PARAMS", "check_params", "check_sysid", "check_telem",
           "check_gps", "check_origin", "check_battery", "check_camera", "check_log_dir", "check_key_file",
           "check_link", "check_clock", "check_clock_offset", "check_plan", "exit_code", "summary", "table"]
