"""The point-mass vehicle model against closed-form references (steady states, free fall, limits)."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mission.sim.dynamics import GRAVITY, Setpoint, VehicleModel, VehicleParams, attitude_from_thrust


def flying(params=None, altitude=5.0, yaw=0.0):
    """A model hovering at `altitude` m with the motors on, settled."""
    m = VehicleModel(params, position_ned=(0.0, 0.0, 0.0), yaw=yaw)
    m.set_motors(True)
    m.set_setpoint(Setpoint(position=np.array([0.0, 0.0, -altitude]), velocity=np.zeros(3), yaw=yaw))
    for _ in range(400):
        m.step(0.05)
    return m


def run(m, seconds, dt=0.02, force=None):
    states = []
    for _ in range(int(round(seconds / dt))):
        states.append(m.step(dt, force))
    return states


def test_reaches_position_setpoint_and_hovers():
    m = flying()
    target = np.array([3.0, -2.0, -6.0])
    m.set_setpoint(Setpoint(position=target, velocity=np.zeros(3), yaw=0.0))
    run(m, 20.0)
    s = m.state()
    assert np.linalg.norm(s.position - target) < 0.01
    assert np.linalg.norm(s.velocity) < 0.01
    # hovering: the thrust carries exactly the weight
    assert s.thrust_accel == pytest.approx([0.0, 0.0, -GRAVITY], abs=1e-3)


@pytest.mark.slow
def test_steady_force_offset_without_integral_matches_closed_form_and_integral_removes_it():
    # P on position, P on velocity: at rest  kv·(kp·e) = F/m  ->  e = F / (m kv kp)
    F = np.array([1.3, 0.0, 0.0])
    p = VehicleParams(vel_int_xy=0.0, vel_int_z=0.0, drag_coeff=0.0)
    m = flying(p)
    run(m, 30.0, force=F)
    expected = F[0] / (p.mass_kg * p.vel_gain_xy * p.pos_gain_xy)
    assert m.state().position[0] == pytest.approx(expected, rel=1e-3)
    # with PX4's velocity integrator the rope tension is compensated: no steady error
    m = flying(VehicleParams(drag_coeff=0.0))
    run(m, 60.0, force=F)
    assert abs(m.state().position[0]) < 2e-3


@pytest.mark.slow
def test_ramp_tracking_with_and_without_velocity_feed_forward():
    v = np.array([0.0, 0.8, 0.0])
    dt = 0.02
    for ff in (True, False):
        m = flying(VehicleParams(drag_coeff=0.0))
        t = 0.0
        for _ in range(int(30 / dt)):
            t += dt
            m.set_setpoint(Setpoint(position=np.array([0.0, v[1] * t, -5.0]),
                                    velocity=v if ff else np.zeros(3), yaw=0.0))
            m.step(dt)
        err = v[1] * t - m.state().position[1]
        if ff:
            assert abs(err) < v[1] * dt  # within one step of the staircase setpoint
        else:
            # integrator drives the velocity error to 0, so kp·e = v  ->  e = v/kp
            assert err == pytest.approx(v[1] / m.params.pos_gain_xy, rel=0.02)


def test_speed_acceleration_and_yaw_rate_limits():
    p = VehicleParams(max_speed_xy=2.0, max_accel_xy=3.0, max_yaw_rate=math.radians(30))
    m = flying(p)
    m.set_setpoint(Setpoint(position=np.array([100.0, 0.0, -5.0]), velocity=np.zeros(3), yaw=math.pi / 2))
    states = run(m, 10.0, dt=0.01)
    speeds = [math.hypot(*s.velocity[:2]) for s in states]
    assert max(speeds) <= p.max_speed_xy + 0.02
    assert speeds[-1] == pytest.approx(p.max_speed_xy, abs=0.02)  # cruising at the limit
    assert max(math.hypot(*s.thrust_accel[:2]) for s in states) <= p.max_accel_xy + 1e-9
    yaws = np.unwrap([s.yaw for s in states])
    assert np.max(np.abs(np.diff(yaws))) <= p.max_yaw_rate * 0.01 + 1e-12
    assert yaws[-1] == pytest.approx(math.pi / 2, abs=1e-3)


def test_yaw_takes_the_short_way_across_pi():
    m = flying(yaw=math.radians(170))
    m.set_setpoint(Setpoint(position=np.array([0.0, 0.0, -5.0]), velocity=np.zeros(3), yaw=math.radians(-170)))
    states = run(m, 3.0)
    yaws = np.unwrap([s.yaw for s in states])
    assert yaws[-1] == pytest.approx(math.radians(190), abs=1e-3)  # +20°, not -340°
    assert np.all(np.diff(yaws) >= -1e-12)


def test_vertical_speed_limits_and_nan_means_velocity_control():
    p = VehicleParams(max_speed_up=1.0, max_speed_down=0.5)
    m = flying(p)
    m.set_setpoint(Setpoint(position=np.array([0.0, 0.0, -50.0]), velocity=np.zeros(3)))
    states = run(m, 8.0)
    # the limit is on the velocity setpoint; the vertical loop overshoots it briefly, as PX4's does
    assert min(s.velocity[2] for s in states) >= -1.1 * p.max_speed_up
    assert states[-1].velocity[2] == pytest.approx(-p.max_speed_up, abs=0.01)
    # z not position-controlled: the velocity setpoint alone, clipped at the descent limit
    m.set_setpoint(Setpoint(position=np.array([0.0, 0.0, np.nan]), velocity=np.array([0.0, 0.0, 2.0])))
    states = run(m, 6.0)
    assert states[-1].velocity[2] == pytest.approx(p.max_speed_down, abs=0.01)


def test_motors_off_free_fall_matches_kinematics_and_stops_on_ground():
    m = flying(VehicleParams(drag_coeff=0.0), altitude=20.0)
    z0 = m.state().position[2]
    m.set_motors(False)
    t = 1.0
    m.step(t)
    assert m.state().position[2] == pytest.approx(z0 + 0.5 * GRAVITY * t**2, rel=1e-2)
    run(m, 3.0)
    s = m.state()
    assert s.position[2] == 0.0 and s.on_ground and np.all(s.velocity == 0.0)


@pytest.mark.slow
def test_wind_drag_is_held_against_with_the_tilt_of_the_drag_force():
    p = VehicleParams(drag_coeff=0.4)
    m = flying(p)
    w = np.array([0.0, 4.0, 0.0])
    m.wind_velocity = w
    run(m, 60.0)
    s = m.state()
    assert np.linalg.norm(s.position - [0, 0, -5]) < 5e-3
    # at rest the thrust cancels drag c·w and gravity: a_T = -c w / m - g
    assert s.thrust_accel == pytest.approx(-p.drag_coeff * w / p.mass_kg - [0, 0, GRAVITY], abs=1e-3)


@pytest.mark.slow
def test_estimator_bias_moves_the_true_vehicle_the_other_way():
    m = flying()
    m.position_bias = np.array([1.5, 0.0, 0.0])
    run(m, 20.0)
    assert m.state().position[0] == pytest.approx(-1.5, abs=0.01)


def test_attitude_from_thrust_inverts_scipy_rotation():
    rng = np.random.default_rng(4)
    for _ in range(20):
        roll, pitch, yaw = rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-3, 3)
        R = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()  # body FRD -> NED
        thrust = -R[:, 2] * rng.uniform(5, 15)  # along -z_B
        r, p, y = attitude_from_thrust(thrust, yaw)
        assert (r, p, y) == pytest.approx((roll, pitch, yaw), abs=1e-9)


@pytest.mark.slow
def test_step_is_independent_of_how_dt_is_split():
    a, b = flying(), flying()
    sp = Setpoint(position=np.array([2.0, 1.0, -4.0]), velocity=np.zeros(3), yaw=1.0)
    a.set_setpoint(sp)
    b.set_setpoint(sp)
    a.step(0.2)
    for _ in range(40):
        b.step(0.005)
    assert a.state().position == pytest.approx(b.state().position, abs=1e-9)


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="mass_kg"):
        VehicleParams(mass_kg=0.0)
    m = VehicleModel()
    with pytest.raises(ValueError, match="dt"):
        m.step(-0.1)
    with pytest.raises(ValueError, match="force"):
        m.step(0.1, [np.nan, 0, 0])


def test_float_wrap_is_the_project_wrap_angle():
    from mission.sim.dynamics import _wrap
    from planner.frames import wrap_angle

    for a in np.linspace(-20, 20, 401):
        assert _wrap(float(a)) == pytest.approx(wrap_angle(float(a)), abs=1e-12)


def test_zero_dt_changes_nothing():
    m = flying()
    before = m.state()
    after = m.step(0.0)
    assert np.all(after.position == before.position) and np.all(after.velocity == before.velocity)
