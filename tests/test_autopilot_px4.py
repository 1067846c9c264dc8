"""PX4 mode logic (pure) — mode numbers against pymavlink's PX4 table, and PX4's accept/deny/failsafe rules."""
import math

import numpy as np
import pytest
from pymavlink import mavutil

from mission.sim import px4
from mission.sim.dynamics import Setpoint
from mission.sim.px4 import MODES, Px4Params, Px4Vehicle, decode_custom_mode, encode_custom_mode, mode_name

# pymavlink's names for the PX4 modes whose MAVSDK names differ
PYMAVLINK_NAME = {"HOLD": "LOITER", "RETURN_TO_LAUNCH": "RTL", "FOLLOW_ME": "FOLLOWME"}


@pytest.mark.parametrize("name", [n for n in MODES if n != "READY"])
def test_custom_mode_numbers_match_pymavlink_px4_table(name):
    main, sub = MODES[name]
    custom = encode_custom_mode(main, sub)
    assert mavutil.interpret_px4_mode(0, custom) == PYMAVLINK_NAME.get(name, name)
    assert decode_custom_mode(custom) == (main, sub)
    assert mode_name(*decode_custom_mode(custom)) == name
    ref = mavutil.px4_map.get(PYMAVLINK_NAME.get(name, name))
    assert ref is not None and (ref[1], ref[2]) == (main, sub)
    assert px4.base_mode_flags(name, armed=False) == ref[0]
    assert px4.base_mode_flags(name, armed=True) == ref[0] | mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def hover(v: Px4Vehicle, seconds: float, dt: float = 0.05, force=None) -> None:
    for _ in range(int(round(seconds / dt))):
        v.step(dt, force)


def airborne(alt: float = 3.0, params: Px4Params | None = None) -> Px4Vehicle:
    v = Px4Vehicle(params)
    assert v.arm().accepted
    assert v.takeoff(alt).accepted
    hover(v, 6.0)
    assert v.mode == "HOLD"
    return v


def stream(v: Px4Vehicle, sp: Setpoint, seconds: float, dt: float = 0.05) -> None:
    for _ in range(int(round(seconds / dt))):
        v.offboard_setpoint(sp)
        v.step(dt)


def test_takeoff_climbs_to_altitude_then_holds():
    v = Px4Vehicle()
    v.arm()
    v.takeoff(4.0)
    assert v.mode == "TAKEOFF"
    climb = []
    for _ in range(40):
        v.step(0.05)
        climb.append(-v.state().velocity[2])
    assert v.landed_state == px4.TAKING_OFF
    # climbs at MPC_TKO_SPEED (briefly above while catching up with the profile)
    assert max(climb) <= 1.15 * v.params.takeoff_speed
    assert np.median(climb[20:]) == pytest.approx(v.params.takeoff_speed, rel=0.05)
    hover(v, 6.0)
    assert v.mode == "HOLD" and v.landed_state == px4.IN_AIR
    assert v.state().position[2] == pytest.approx(-4.0, abs=0.05)
    assert any("Takeoff" in e.text for e in v.pop_events())


def test_arming_denied_like_px4():
    v = Px4Vehicle()
    v.set_gps_fix(1)
    hover(v, 2.0)
    out = v.arm()
    assert out.result == px4.TEMPORARILY_REJECTED and "position" in out.reason
    assert not v.armed and v.arm_check()
    v.set_gps_fix(6)  # RTK fixed
    hover(v, 0.1)
    v.set_battery(0.05)
    assert not v.arm().accepted
    v.set_battery(0.8)
    v.rc_mode_switch("LAND")
    assert not v.arm().accepted
    v.rc_mode_switch("POSCTL")
    assert v.arm().accepted and v.armed and v.arm_check() == ""


def test_takeoff_denied_when_disarmed_and_disarm_denied_in_air():
    v = Px4Vehicle()
    assert v.takeoff(3.0).result == px4.TEMPORARILY_REJECTED
    v = airborne()
    assert v.disarm().result == px4.DENIED and v.armed
    assert v.disarm(force=True).accepted and not v.armed  # forced: motors stop, it falls
    hover(v, 0.5)
    assert v.state().velocity[2] > 3.0


def test_offboard_needs_a_recent_setpoint_stream():
    v = airborne()
    assert v.set_mode("OFFBOARD").result == px4.TEMPORARILY_REJECTED
    sp = Setpoint(position=np.array([2.0, 1.0, -3.0]), velocity=np.zeros(3), yaw=0.5)
    stream(v, sp, 1.2)
    hover(v, 1.5)  # the stream stopped 1.5 s ago > COM_OF_LOSS_T
    assert v.set_mode("OFFBOARD").result == px4.TEMPORARILY_REJECTED
    stream(v, sp, 1.2)
    assert v.set_mode("OFFBOARD").accepted
    stream(v, sp, 12.0)
    assert v.mode == "OFFBOARD"
    assert v.state().position == pytest.approx([2.0, 1.0, -3.0], abs=0.02)
    assert v.state().yaw == pytest.approx(0.5, abs=1e-3)


def test_offboard_entry_needs_more_than_a_second_of_stream():
    """PX4 docs (v1.16, flight_modes/offboard): "PX4 enables offboard control only after receiving the
    signal for more than a second"; the signal must keep a rate > 2 Hz (a longer gap restarts it)."""
    v = airborne()
    sp = Setpoint(position=np.array([0.0, 0.0, -3.0]), velocity=np.zeros(3))
    stream(v, sp, 0.5)
    out = v.set_mode("OFFBOARD")
    assert out.result == px4.TEMPORARILY_REJECTED and "offboard signal" in out.reason
    assert v.rc_mode_switch("OFFBOARD").result == px4.TEMPORARILY_REJECTED
    stream(v, sp, 0.45)
    assert v.set_mode("OFFBOARD").result == px4.TEMPORARILY_REJECTED  # 0.95 s: not more than a second
    stream(v, sp, 0.1)
    assert v.set_mode("OFFBOARD").accepted
    # a stream with a gap longer than 0.5 s (below 2 Hz) starts its warm-up again
    v.set_mode("HOLD")
    hover(v, 0.6)
    stream(v, sp, 0.8)
    assert v.set_mode("OFFBOARD").result == px4.TEMPORARILY_REJECTED
    stream(v, sp, 0.3)
    assert v.set_mode("OFFBOARD").accepted


def test_setpoints_outside_offboard_are_not_flown():
    v = airborne()
    p0 = v.state().position.copy()
    stream(v, Setpoint(position=np.array([5.0, 0.0, -3.0]), velocity=np.zeros(3)), 3.0)
    assert v.mode == "HOLD"
    assert np.linalg.norm(v.state().position - p0) < 0.05


@pytest.mark.parametrize("timeout, action", [(0.5, None), (1.0, None), (1.0, "HOLD")])
def test_offboard_loss_takes_the_failsafe_action_after_the_timeout(timeout, action):
    """COM_OF_LOSS_T, then COM_OBL_RC_ACT: PX4's default is 0 = Position mode (PX4 parameter reference,
    COM_OBL_RC_ACT; docs v1.18 flight_modes/offboard), Hold only when the team sets 5."""
    params = Px4Params(offboard_loss_timeout_s=timeout) if action is None else Px4Params(
        offboard_loss_timeout_s=timeout, offboard_loss_mode=action)
    v = airborne(params=params)
    sp = Setpoint(position=np.array([0.0, 0.0, -3.0]), velocity=np.zeros(3))
    stream(v, sp, 1.2)
    assert v.set_mode("OFFBOARD").accepted
    stream(v, sp, 1.0)
    v.offboard_setpoint(sp)  # the last one, now
    v.pop_events()
    dt = 0.01
    t_lost = None
    for i in range(int(3.0 / dt)):
        v.step(dt)
        if v.mode != "OFFBOARD":
            t_lost = (i + 1) * dt
            break
    assert v.mode == (action or "POSCTL")
    assert t_lost == pytest.approx(timeout, abs=2 * dt)
    texts = [e.text for e in v.pop_events()]
    assert any("failsafe" in t.lower() and "offboard" in t.lower() for t in texts), texts


def test_rc_mode_switch_ends_offboard_at_once_and_holds_position():
    v = airborne()
    sp = Setpoint(position=np.array([0.0, 0.0, -3.0]), velocity=np.array([1.0, 0.0, 0.0]))
    stream(v, Setpoint(position=np.array([0.0, 0.0, -3.0]), velocity=np.zeros(3)), 1.2)
    assert v.set_mode("OFFBOARD").accepted
    stream(v, Setpoint(position=np.full(3, np.nan), velocity=np.array([1.0, 0.0, 0.0])), 3.0)
    v.pop_events()
    v.rc_mode_switch("POSCTL")
    assert v.mode == "POSCTL"
    assert v.pop_events() == []  # PX4 announces no text for a pilot's switch
    p_switch = v.state().position.copy()
    stream(v, sp, 5.0)  # the companion keeps streaming: ignored
    assert v.mode == "POSCTL"
    assert np.linalg.norm(v.state().velocity) < 0.05
    assert np.linalg.norm(v.state().position - p_switch) < 0.5  # braked near where the pilot switched


def test_rc_switch_to_offboard_needs_the_setpoint_stream():
    v = airborne()
    assert v.rc_mode_switch("OFFBOARD").result == px4.TEMPORARILY_REJECTED and v.mode == "HOLD"
    stream(v, Setpoint(position=np.array([0.0, 0.0, -3.0]), velocity=np.zeros(3)), 1.2)
    assert v.rc_mode_switch("OFFBOARD").accepted and v.mode == "OFFBOARD"


def test_land_touches_down_and_disarms():
    v = airborne(2.0)
    assert v.land().accepted
    hover(v, 1.5)
    assert v.landed_state == px4.LANDING
    assert v.state().velocity[2] == pytest.approx(v.params.land_speed, abs=0.05)
    hover(v, 6.0)
    assert v.landed and not v.armed


def test_pilot_takeoff_in_posctl():
    v = Px4Vehicle()
    assert v.pilot_takeoff(2.0).accepted
    assert v.mode == "POSCTL" and v.armed
    hover(v, 5.0)
    assert v.state().position[2] == pytest.approx(-2.0, abs=0.05)
    assert v.landed_state == px4.IN_AIR


def test_gps_loss_fails_over_to_land_after_the_ekf_timeout():
    v = airborne()
    v.set_gps_fix(0)
    hover(v, 0.5)
    assert v.mode == "HOLD" and v.position_valid
    hover(v, 1.0)
    assert not v.position_valid and v.mode == "LAND"
    assert v.set_mode("POSCTL").result == px4.TEMPORARILY_REJECTED
    hover(v, 0.5)
    assert v.state().velocity[2] > 0.3  # descending


def test_battery_levels():
    v = airborne(params=Px4Params(low_battery_action="LAND"))
    v.set_battery(0.14)
    hover(v, 0.1)
    assert v.mode == "HOLD"
    v.set_battery(0.06)
    hover(v, 0.1)
    assert v.mode == "LAND"
    texts = [e.text for e in v.pop_events()]
    assert any("Low battery" in t for t in texts) and any("Critical battery" in t for t in texts)
    v = airborne()  # PX4's default: warn only
    v.set_battery(0.04)
    hover(v, 0.1)
    assert v.mode == "HOLD"


def test_auto_disarm_when_armed_but_never_taking_off():
    v = Px4Vehicle(Px4Params(disarm_preflight_s=2.0))
    v.arm()
    hover(v, 1.5)
    assert v.armed
    hover(v, 1.0)
    assert not v.armed


def test_decode_position_target_type_mask():
    pos, vel = (1.0, 2.0, -3.0), (0.1, 0.2, 0.3)
    # MAVSDK's set_position_velocity_ned: accelerations and yaw rate ignored
    mask = 64 | 128 | 256 | px4.MASK_YAW_RATE
    sp = px4.decode_position_target(mask, px4.FRAME_LOCAL_NED, pos, vel, 0.7, 9.0, acceleration=(1, 2, 3))
    assert sp.position.tolist() == list(pos) and sp.velocity.tolist() == list(vel)
    assert np.all(np.isnan(sp.acceleration))
    assert sp.yaw == 0.7 and math.isnan(sp.yaw_rate)
    sp = px4.decode_position_target(px4.MASK_X | px4.MASK_Y | px4.MASK_Z | px4.MASK_YAW, px4.FRAME_LOCAL_NED,
                                    pos, vel, 0.7, 0.2)
    assert np.all(np.isnan(sp.position)) and math.isnan(sp.yaw) and sp.yaw_rate == 0.2
    sp = px4.decode_position_target(px4.MASK_YAW_RATE, px4.FRAME_LOCAL_NED, pos, vel, 0, 0, acceleration=(1, 2, 3))
    assert sp.acceleration.tolist() == [1.0, 2.0, 3.0]
    sp = px4.decode_position_target(px4.MASK_FORCE, px4.FRAME_LOCAL_NED, pos, vel, 0, 0, acceleration=(1, 2, 3))
    assert np.all(np.isnan(sp.acceleration))  # a force setpoint is not an acceleration
    # body frame velocity, vehicle heading east: forward = east
    sp = px4.decode_position_target(7, px4.FRAME_BODY_NED, pos, (1.0, 0.0, 0.0), 0, 0, current_yaw=math.pi / 2)
    assert sp.velocity == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)
    assert px4.decode_position_target(0, 6, pos, vel, 0, 0) is None  # global frames are not local setpoints


def test_bad_parameters_rejected():
    with pytest.raises(ValueError, match="offboard_loss_mode"):
        Px4Params(offboard_loss_mode="NOPE")
    with pytest.raises(ValueError, match="unknown flight mode"):
        Px4Vehicle().rc_mode_switch("FOO")


@pytest.mark.slow
def test_trapezoid_profile_integrates_its_own_speed_and_acceleration():
    from scipy.integrate import cumulative_trapezoid

    for distance, vmax, acc in ((2.0, 1.5, 2.0), (0.3, 1.5, 2.0)):  # cruising, and a triangle
        assert px4.trapezoid(distance, vmax, acc, 10.0) == (distance, 0.0, 0.0)
        t = np.linspace(0.0, 3.0, 30001)
        s, v, a = np.array([px4.trapezoid(distance, vmax, acc, x) for x in t]).T
        assert cumulative_trapezoid(v, t, initial=0) == pytest.approx(s, abs=1e-4)
        assert cumulative_trapezoid(a, t, initial=0) == pytest.approx(v, abs=1e-3)
        assert np.all((v >= 0) & (v <= vmax + 1e-12)) and np.all(np.abs(a) <= acc)
