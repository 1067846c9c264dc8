"""PX4's parameters as the mock autopilot serves them, and as `mission check` reads them: one table.

Pure code (no I/O). `PX4_PARAMS` lists the parameters the project's safety case depends on with
PX4's own names, MAVLink types and defaults (PX4 v1.15; read from PX4's parameter definitions:
src/modules/commander/commander_params.c, src/modules/navigator/{navigator,rtl,geofence}_params.c,
src/modules/rc_update/params.c, src/lib/battery/battery_params.c, src/modules/mavlink/module.yaml,
src/modules/mavlink/mavlink_main.cpp (MAV_SYS_ID), Tools/serial/generate_config.py (SER_TELn_BAUD),
src/drivers/gps/module.yaml, src/modules/ekf2/module.yaml). Notable defaults, often assumed wrong:

- COM_OBL_RC_ACT = 0: on offboard loss PX4 switches to **Position mode**, not Hold (5).
- COM_RC_OVERRIDE = 1: sticks take over from auto modes (bit 0) but **not from Offboard** (bit 1).
- COM_RC_IN_MODE = 3 "RC or Joystick, keep first"; 4 disables all stick input.
- NAV_RCL_ACT = 2: RC loss flies **Return** (climbs to RTL_RETURN_ALT = 60 m first).
- MAV_1_CONFIG = 0: no MAVLink on TELEM 2 until it is set (102); its MAV_1_MODE = 2 (Onboard).
- RC_MAP_FLTMODE = 0: no mode switch until QGroundControl's radio / flight-mode setup maps one.

Wire encoding (PX4's MAVLink parameter protocol, src/modules/mavlink/mavlink_parameters.cpp): every
value travels in PARAM_VALUE/PARAM_SET's float field; PX4 has only INT32 and REAL32 parameters and
copies an int32's **bytes** into that float ("bytewise" encoding, MAV_PARAM_TYPE_INT32 = 6; REAL32 =
9). MAVSDK decodes PX4's values bytewise (MAVSDK src/mavsdk/core/mavlink_parameter_client.cpp:
`Conversion::Bitwise` unless the autopilot is ArduPilot), its `get_param_int` accepts int8/16/32 and
`get_param_float` only REAL32, so an int sent as REAL32 is MAVSDK's WRONG_TYPE, as on PX4. PX4
ignores a PARAM_SET whose type differs from the parameter's ("param types mismatch") and answers
PARAM_REQUEST_LIST with `_HASH_CHECK` (index 65535, type UINT32) first, then every parameter.
Limitation: Python's float conversion quiets a signalling-NaN bit pattern, so int32 values between
2139095041 and 2143289343 (and -8388607 .. -4194305) would not survive the float field; no
parameter here takes such values.
"""
from __future__ import annotations

import dataclasses
import math
import struct
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping

from mission.sim.px4 import Px4Params

#: MAV_PARAM_TYPE values PX4 uses
INT32, REAL32, UINT32 = 6, 9, 5
HASH_CHECK = "_HASH_CHECK"

#: COM_OBL_RC_ACT value -> the mode the mock's failsafe flies (MAVSDK flight-mode names). 6
#: (Terminate) and 7 (Disarm) cut the motors on PX4; the mock does not model a fall and descends
#: (LAND) instead — `mission check` reports both as FAIL long before that matters.
OBL_MODES: dict[int, str] = {0: "POSCTL", 1: "ALTCTL", 2: "STABILIZED", 3: "RETURN_TO_LAUNCH", 4: "LAND",
                             5: "HOLD", 6: "LAND", 7: "LAND"}
#: COM_LOW_BAT_ACT value -> `Px4Params.low_battery_action` (1 is not a PX4 value any more)
LOW_BAT_ACTIONS: dict[int, str] = {0: "WARN", 2: "LAND", 3: "RETURN_TO_LAUNCH"}


@dataclass(frozen=True)
class ParamSpec:
    """One PX4 parameter: name, MAV_PARAM_TYPE (INT32 or REAL32), PX4's default, PX4's range, what it
    means (PX4's short description), and the `Px4Params` field it drives in the mock (or None)."""

    name: str
    type: int
    default: float
    min: float
    max: float
    meaning: str
    field: str | None = None
    to_field: Callable[[float], Any] = float
    from_field: Callable[[Any], float] = float

    def __post_init__(self) -> None:
        if self.type not in (INT32, REAL32):
            raise ValueError(f"{self.name}: PX4 parameters are INT32 or REAL32, got type {self.type}")
        if len(self.name) > 16:
            raise ValueError(f"{self.name}: PX4 parameter names have at most 16 characters")

    def check(self, value: float, strict: bool = True) -> float | int:
        """`value` in this parameter's type; ValueError when not finite or (strict) outside PX4's range."""
        if not math.isfinite(value):
            raise ValueError(f"{self.name}: must be finite, got {value}")
        if self.type == INT32:
            if value != int(value):
                raise ValueError(f"{self.name}: is an INT32 parameter, got {value}")
            value = int(value)
        if strict and not self.min <= value <= self.max:
            raise ValueError(f"{self.name}: must be in [{self.min:g}, {self.max:g}], got {value:g}")
        return value if self.type == INT32 else float(struct.unpack("<f", struct.pack("<f", value))[0])


def _mode_to_obl(mode: str) -> float:
    values = {m: v for v, m in reversed(OBL_MODES.items())}  # LAND -> 4, not 6/7
    if mode not in values:
        raise ValueError(f"COM_OBL_RC_ACT has no value for an offboard-loss mode {mode!r} "
                         f"(PX4 offers {', '.join(sorted(values))})")
    return values[mode]


def _obl_to_mode(value: float) -> str:
    return OBL_MODES[int(value)]


def _bat_to_action(value: float) -> str:
    if int(value) not in LOW_BAT_ACTIONS:
        raise ValueError(f"COM_LOW_BAT_ACT: must be one of {sorted(LOW_BAT_ACTIONS)}, got {value:g}")
    return LOW_BAT_ACTIONS[int(value)]


def _action_to_bat(action: str) -> float:
    return {a: v for v, a in LOW_BAT_ACTIONS.items()}[action]


def _p(name, type_, default, lo, hi, meaning, field=None, to_field=float, from_field=float) -> ParamSpec:
    return ParamSpec(name, type_, default, lo, hi, meaning, field, to_field, from_field)


#: The parameters served and checked, by name (PX4 v1.15 defaults).
PX4_PARAMS: dict[str, ParamSpec] = {s.name: s for s in sorted([
    # commander_params.c
    _p("COM_OF_LOSS_T", REAL32, 1.0, 0.0, 60.0, "offboard loss timeout [s]", "offboard_loss_timeout_s"),
    _p("COM_OBL_RC_ACT", INT32, 0, 0, 7, "offboard loss action: 0 Position, 1 Altitude, 2 Stabilized, 3 Return, "
       "4 Land, 5 Hold, 6 Terminate, 7 Disarm", "offboard_loss_mode", _obl_to_mode, _mode_to_obl),
    _p("COM_RC_OVERRIDE", INT32, 1, 0, 7, "stick override: bit 0 auto modes, bit 1 offboard, bit 2 ignore throttle"),
    _p("COM_RC_IN_MODE", INT32, 3, 0, 4, "manual control input: 0 RC only, 1 joystick only, 2 RC and joystick "
       "with fallback, 3 RC or joystick keep first, 4 stick input disabled"),
    _p("COM_RC_LOSS_T", REAL32, 0.5, 0.0, 35.0, "RC loss timeout [s]"),
    _p("COM_RCL_EXCEPT", INT32, 0, 0, 31, "modes where RC loss is ignored: bit 0 Mission, 1 Hold/auto, 2 Offboard"),
    _p("COM_DL_LOSS_T", INT32, 10, 5, 300, "GCS link loss timeout [s]"),
    _p("NAV_DLL_ACT", INT32, 0, 0, 6, "GCS link loss action: 0 disabled, 1 Hold, 2 Return, 3 Land, 5 Terminate, "
       "6 Disarm"),
    _p("NAV_RCL_ACT", INT32, 2, 1, 6, "RC loss action: 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm"),
    _p("COM_LOW_BAT_ACT", INT32, 0, 0, 3, "battery failsafe: 0 warning, 2 Land, 3 Return at critical, land at "
       "emergency", "low_battery_action", _bat_to_action, _action_to_bat),
    _p("COM_DISARM_LAND", REAL32, 2.0, -1.0, 20.0, "auto-disarm after landing [s]", "disarm_after_land_s"),
    _p("COM_DISARM_PRFLT", REAL32, 10.0, -1.0, 60.0, "auto-disarm when not taking off [s]", "disarm_preflight_s"),
    *[_p(f"COM_FLTMODE{i}", INT32, -1, -1, 13, f"flight mode of slot {i} of the mode switch: -1 unassigned, "
         "0 Manual, 1 Altitude, 2 Position, 3 Mission, 4 Hold, 5 Return, 6 Acro, 7 Offboard, 8 Stabilized, "
         "10 Takeoff, 11 Land") for i in range(1, 7)],
    # rc_update/params.c
    _p("RC_MAP_FLTMODE", INT32, 0, 0, 18, "RC channel of the flight mode switch (0 unassigned)"),
    _p("RC_MAP_OFFB_SW", INT32, 0, 0, 18, "RC channel of the offboard switch (0 unassigned)"),
    _p("RC_MAP_KILL_SW", INT32, 0, 0, 18, "RC channel of the emergency kill switch (0 unassigned)"),
    # navigator
    _p("MIS_TAKEOFF_ALT", REAL32, 2.5, 0.0, 1000.0, "takeoff altitude above home [m]", "takeoff_altitude_m"),
    _p("RTL_RETURN_ALT", REAL32, 60.0, 0.0, 150.0, "Return mode altitude above home [m]", "rtl_altitude_m"),
    _p("GF_ACTION", INT32, 2, 0, 5, "PX4 geofence breach action: 0 none, 1 warning, 2 Hold, 3 Return, "
       "4 Terminate, 5 Land"),
    # mc_pos_control
    _p("MPC_TKO_SPEED", REAL32, 1.5, 0.6, 5.0, "takeoff climb speed [m/s]", "takeoff_speed"),
    _p("MPC_LAND_SPEED", REAL32, 0.7, 0.6, 5.0, "landing descent speed [m/s]", "land_speed"),
    # battery
    _p("BAT_LOW_THR", REAL32, 0.15, 0.12, 0.5, "low battery threshold [fraction]", "battery_low"),
    _p("BAT_CRIT_THR", REAL32, 0.07, 0.05, 0.5, "critical battery threshold [fraction]", "battery_critical"),
    _p("BAT_EMERGEN_THR", REAL32, 0.05, 0.03, 0.5, "emergency battery threshold [fraction]", "battery_emergency"),
    # mavlink
    _p("MAV_SYS_ID", INT32, 1, 1, 250, "MAVLink system id"),
    _p("MAV_0_CONFIG", INT32, 101, 0, 1000, "serial port of MAVLink instance 0 (101 TELEM 1, 102 TELEM 2, 0 off)"),
    _p("MAV_0_MODE", INT32, 0, 0, 13, "MAVLink mode of instance 0: 0 Normal, 1 Custom, 2 Onboard, ..."),
    _p("MAV_0_RATE", INT32, 1200, 0, 10_000_000, "max. sending rate of instance 0 [B/s] (0: baud/20)"),
    _p("MAV_1_CONFIG", INT32, 0, 0, 1000, "serial port of MAVLink instance 1 (101 TELEM 1, 102 TELEM 2, 0 off)"),
    _p("MAV_1_MODE", INT32, 2, 0, 13, "MAVLink mode of instance 1: 0 Normal, 1 Custom, 2 Onboard, ..."),
    _p("MAV_1_RATE", INT32, 0, 0, 10_000_000, "max. sending rate of instance 1 [B/s] (0: baud/20)"),
    _p("SER_TEL1_BAUD", INT32, 57600, 0, 3_000_000, "TELEM 1 baud rate"),
    _p("SER_TEL2_BAUD", INT32, 921600, 0, 3_000_000, "TELEM 2 baud rate"),
    # gps, ekf2
    _p("GPS_1_CONFIG", INT32, 201, 0, 1000, "serial port of GPS 1 (201 GPS 1, 0 off)"),
    _p("EKF2_GPS_CTRL", INT32, 7, 0, 15, "GNSS fusion: bit 0 lon/lat, bit 1 altitude, bit 2 3-D velocity, "
       "bit 3 dual-antenna heading"),
], key=lambda s: s.name)}

#: what QGroundControl's mandatory radio and flight-mode setup writes on every flyable vehicle: a
#: mode switch with Position mode on it (the mock models a pilot with such a switch). Not PX4 defaults.
RADIO_SETUP: dict[str, float] = {"RC_MAP_FLTMODE": 5, "COM_FLTMODE1": 2, "COM_FLTMODE4": 1, "COM_FLTMODE6": 4}


def rc_switch_unavailable(table: "ParamTable") -> str:
    """Why the pilot's RC mode switch would do nothing on this vehicle ("" when it works): no switch
    channel mapped (RC_MAP_FLTMODE 0) or the RC ignored (COM_RC_IN_MODE 1 joystick only, 4 disabled)."""
    if table["COM_RC_IN_MODE"] in (1, 4):
        return f"RC input ignored (COM_RC_IN_MODE {table['COM_RC_IN_MODE']})"
    if table["RC_MAP_FLTMODE"] == 0:
        return "no flight mode switch (RC_MAP_FLTMODE 0)"
    return ""


def px4_default_params(base: Px4Params | None = None) -> Px4Params:
    """`base` (default Px4Params()) flying PX4's defaults for every modelled parameter (e.g. offboard
    loss: 1 s, then Position mode; RTL at 60 m)."""
    return ParamTable().px4_params(base)


def encode(value: float | int, mav_type: int) -> float:
    """The float that carries `value` in PARAM_VALUE / PARAM_SET (PX4's bytewise encoding for ints)."""
    if mav_type == REAL32:
        return float(value)
    fmt = {INT32: "<i", UINT32: "<I"}[mav_type]
    return struct.unpack("<f", struct.pack(fmt, int(value)))[0]


def decode(raw: float, mav_type: int) -> float | int:
    """The value a PARAM_VALUE / PARAM_SET float carries (inverse of `encode`)."""
    if mav_type == REAL32:
        return float(raw)
    fmt = {INT32: "<i", UINT32: "<I"}[mav_type]
    return struct.unpack(fmt, struct.pack("<f", raw))[0]


class ParamTable:
    """The values of `PX4_PARAMS` on one vehicle: PX4's defaults, overridden by `values`.

    Indices are positions in name order (PX4 numbers its used parameters in its sorted order).
    `set` refuses values outside PX4's documented range (PX4 itself stores them and QGroundControl
    warns); the mock then answers with the value it kept, as PX4 does for a refused write.
    """

    def __init__(self, values: Mapping[str, float] | None = None):
        self._values: dict[str, float | int] = {n: s.check(s.default) for n, s in PX4_PARAMS.items()}
        for name, value in (values or {}).items():
            self.set(name, value)

    @classmethod
    def for_mock(cls, px4_params: Px4Params, sysid: int, extra: Mapping[str, float] | None = None) -> "ParamTable":
        """What a mock vehicle serves: PX4's defaults + `RADIO_SETUP`, MAV_SYS_ID = sysid, and the
        modelled parameters as `px4_params` flies them (so the table never disagrees with the mock)."""
        table = cls({**RADIO_SETUP, "MAV_SYS_ID": sysid})
        for spec in PX4_PARAMS.values():  # what the mock flies, even outside PX4's documented range
            if spec.field is not None:
                table._values[spec.name] = spec.check(spec.from_field(getattr(px4_params, spec.field)), strict=False)
        table.update((extra or {}).items())
        return table

    # -- queries ----------------------------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        return list(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __contains__(self, name: object) -> bool:
        return name in self._values

    def __getitem__(self, name: str) -> float | int:
        return self._values[name]

    def as_dict(self) -> dict[str, float | int]:
        return dict(self._values)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def name_at(self, index: int) -> str | None:
        names = self.names
        return names[index] if 0 <= index < len(names) else None

    def wire(self, name: str) -> tuple[float, int]:
        """(PARAM_VALUE.param_value, param_type) for one parameter."""
        spec = PX4_PARAMS[name]
        return encode(self._values[name], spec.type), spec.type

    def px4_params(self, base: Px4Params | None = None) -> Px4Params:
        """`base` (default Px4Params()) with every modelled field taken from this table."""
        changes = {s.field: s.to_field(self._values[s.name]) for s in PX4_PARAMS.values() if s.field is not None}
        return dataclasses.replace(base or Px4Params(), **changes)

    # -- changes ----------------------------------------------------------------------------------
    def set(self, name: str, value: float) -> float | int:
        """Set one parameter (KeyError: unknown; ValueError: outside PX4's range). Returns the stored value."""
        spec = PX4_PARAMS[name]
        stored = spec.check(value)
        if spec.field is not None:
            spec.to_field(stored)  # a value the mock cannot fly (e.g. COM_LOW_BAT_ACT 1) is refused here
        self._values[name] = stored
        return stored

    def set_from_wire(self, name: str, raw: float, mav_type: int) -> bool:
        """A PARAM_SET as PX4 handles it: True if applied; False when the type is not the parameter's
        (PX4 logs "param types mismatch" and answers nothing). KeyError / ValueError as `set`."""
        spec = PX4_PARAMS[name]
        if mav_type != spec.type:
            return False
        self.set(name, decode(raw, mav_type))
        return True

    def update(self, values: Iterable[tuple[str, float]]) -> None:
        for name, value in values:
            self.set(name, value)


__all__ = ["PX4_PARAMS", "ParamSpec", "ParamTable", "RADIO_SETUP", "OBL_MODES", "LOW_BAT_ACTIONS",
           "rc_switch_unavailable", "px4_default_params",
           "INT32", "REAL32", "UINT32", "HASH_CHECK", "encode", "decode"]
