"""The shape servo law in closed loop on the exact rope model (mission/servo_model.py): signs,
decay rate, bias rejection, symmetry, limits, anti-windup and freezing."""
import math

import numpy as np
import pytest

from mission.servo import ServoSettings, ShapeSample as Estimate, ShapeServo, damped_pinv
from mission.servo_model import shape_from_attachments
from planner.frames import tool_y_axis
from planner.validate import InputError, Section

L = 2.8
DT = 1.0 / 15.0  # camera rate


def planned_pair(d, psi, hook=(1.0, 2.0, 3.0)):
    """Symmetric attachment points (world) d apart about the hook's vertical, rope yaw ψ."""
    mid = np.asarray(hook, float)
    return mid + d / 2 * tool_y_axis(psi), mid - d / 2 * tool_y_axis(psi)


def scale(s_ref):
    """Per-component scale of the error so the three components are comparable."""
    return np.array([s_ref[0], s_ref[1], math.radians(10.0)])


def closed_loop(settings, a1_true, a2_true, s_ref, steps, a1_cmd=None, a2_cmd=None):
    """Robots fly planned + Δp; the real attachments are where they truly are (`*_true` is the real
    position for a zero correction). The camera sees the true shape. Returns errors, outputs, and the
    true attachment points at each step."""
    servo = ShapeServo(settings, L)
    dp1 = dp2 = np.zeros(3)
    errors, outputs, points = [], [], []
    for n in range(steps):
        t = n * DT
        p1, p2 = a1_true + dp1, a2_true + dp2
        out = servo.update(t, Estimate(t, *shape_from_attachments(p1, p2, L)), s_ref, True)
        dp1, dp2 = out.dp1, out.dp2
        errors.append(out.error)
        outputs.append(out)
        points.append((p1, p2))
    return np.array(errors), outputs, points


def fitted_rate(t, errors, s_ref):
    """Decay rate [1/s] of the scaled error norm, fitted on its tail (1/3 down to 1e-3 of the start)."""
    nrm = np.linalg.norm(errors / scale(s_ref), axis=1)
    sel = (nrm < nrm[0] / 3) & (nrm > 1e-3 * nrm[0])
    assert sel.sum() > 10
    return -np.polyfit(t[sel], np.log(nrm[sel]), 1)[0]


# -- settings -------------------------------------------------------------------------------------

def test_settings_defaults_and_values_from_config():
    assert ServoSettings.from_section(Section({}, "servo")) == ServoSettings()
    s = ServoSettings.from_section(Section({"k_c": 1.2, "window": 10, "enabled": False}, "servo"))
    assert (s.k_c, s.window, s.enabled, s.k_i) == (1.2, 10, False, ServoSettings().k_i)


@pytest.mark.parametrize("data, key", [
    ({"k_cc": 1.0}, "servo.k_cc"),
    ({"k_c": 0.0}, "servo.k_c"),
    ({"k_i": -0.1}, "servo.k_i"),
    ({"window": 2.5}, "servo.window"),
    ({"v_rel_max": "fast"}, "servo.v_rel_max"),
    ({"enabled": "yes"}, "servo.enabled"),
    ({"max_span": 1.2}, "servo.max_span"),
])
def test_bad_settings_name_the_key(data, key):
    with pytest.raises(InputError) as err:
        ServoSettings.from_section(Section(data, "servo", "robot1.yaml"))
    assert err.value.key == key and "robot1.yaml" in str(err.value)


# -- the damped inverse -----------------------------------------------------------------------------

def test_damped_pinv_is_the_tikhonov_solution_and_bounded():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(3, 3))
    assert damped_pinv(J, 0.0) == pytest.approx(np.linalg.inv(J), rel=1e-9)
    lam = 0.3
    tikhonov = J.T @ np.linalg.inv(J @ J.T + lam**2 * np.eye(3))
    assert damped_pinv(J, lam) == pytest.approx(tikhonov, rel=1e-9)
    singular = np.outer([1.0, 2.0, 0.5], [0.3, -1.0, 2.0]) * 1e-3  # rank 1, tiny
    assert np.linalg.norm(damped_pinv(singular, lam), 2) <= 1 / (2 * lam) + 1e-12


# -- signs and symmetry ------------------------------------------------------------------------------

def test_too_much_sag_moves_the_robots_apart_and_reduces_the_error():
    psi = 0.3
    s_ref = shape_from_attachments(*planned_pair(1.6, psi), L)
    p1, p2 = planned_pair(1.2, psi)  # too close: more sag than planned
    s = shape_from_attachments(p1, p2, L)
    assert s[0] > s_ref[0]
    servo = ShapeServo(ServoSettings(k_i=0.0), L)
    servo.update(0.0, Estimate(0.0, *s), s_ref, True)
    out = servo.update(DT, Estimate(DT, *s), s_ref, True)
    assert np.dot(out.dp2 - out.dp1, p2 - p1) > 0  # apart
    assert np.dot(out.dp1, p1 - p2) > 0 and np.dot(out.dp2, p2 - p1) > 0  # each away from the other

    def err(q1, q2):
        return np.linalg.norm((np.array(shape_from_attachments(q1, q2, L)) - s_ref) / scale(s_ref))

    assert err(p1 + out.dp1, p2 + out.dp2) < err(p1, p2)
    # the paper's printed split (Δp1 = +∫v/2, Δp2 = -∫v/2) makes it worse
    assert err(p1 - out.dp1, p2 - out.dp2) > err(p1, p2)


def test_corrections_keep_the_midpoint_of_the_attachments():
    psi = -1.0
    s_ref = shape_from_attachments(*planned_pair(1.4, psi), L)
    a1, a2 = planned_pair(1.1, psi + 0.2)
    a2 = a2 + np.array([0.0, 0.0, 0.3])
    _, outputs, points = closed_loop(ServoSettings(), a1, a2, s_ref, 60)
    mid0 = (a1 + a2) / 2
    assert max(np.linalg.norm(out.dp1) for out in outputs) > 0.05  # it did move
    for p1, p2 in points:
        assert (p1 + p2) / 2 == pytest.approx(mid0, abs=1e-12)


def test_yaw_error_is_wrapped():
    s_ref = shape_from_attachments(*planned_pair(1.4, math.pi - 0.01), L)
    servo = ShapeServo(ServoSettings(), L)
    out = servo.update(0.0, Estimate(0.0, s_ref[0], s_ref[1], -math.pi + 0.01), s_ref, True)
    assert out.error == pytest.approx([0.0, 0.0, 0.02], abs=1e-9)


# -- closed loop on the rope model --------------------------------------------------------------------

def wrong_start(d_ref=1.3, psi_ref=0.4):
    """Planned symmetric shape, and a true start 0.3 m wider and 10° off in yaw about the midpoint."""
    s_ref = shape_from_attachments(*planned_pair(d_ref, psi_ref), L)
    return s_ref, planned_pair(d_ref + 0.3, psi_ref + math.radians(10.0))


@pytest.mark.slow
def test_error_decays_at_the_designed_rate_from_a_wrong_shape():
    s_ref, (a1, a2) = wrong_start()
    settings = ServoSettings(k_c=0.5, k_i=0.0)
    errors, outputs, _ = closed_loop(settings, a1, a2, s_ref, 240)
    t = np.arange(len(errors)) * DT
    designed = -math.log(1 - settings.k_c * DT) / DT  # discrete P loop e_{n+1} = (1 - k_c dt) e_n
    assert fitted_rate(t, errors, s_ref) == pytest.approx(designed, rel=0.05)
    assert not any(out.saturated for out in outputs)


def test_pi_settles_from_a_wrong_shape_with_default_gains():
    s_ref, (a1, a2) = wrong_start()
    errors, outputs, _ = closed_loop(ServoSettings(), a1, a2, s_ref, 300)  # 20 s
    nrm = np.linalg.norm(errors / scale(s_ref), axis=1)
    assert nrm[-45:].max() < 1e-3 * nrm[0]  # the last 3 s
    assert nrm.max() <= nrm[0] * 1.0001  # no overshoot beyond the start


@pytest.mark.slow
def test_servo_removes_the_shape_error_of_a_gps_bias():
    """Robot 2's GPS reads 0.2 m off, so it truly flies 0.2 m away from its plan. Open loop keeps
    the shape error; the servo removes it (the proportional term already integrates Δp)."""
    psi = 0.9
    a1, a2 = planned_pair(1.5, psi)
    s_ref = shape_from_attachments(a1, a2, L)
    bias = 0.2 * np.array([0.6, -0.48, 0.64])  # |bias| = 0.2 m, has a vertical share
    a2_true = a2 - bias
    open_loop, _, _ = closed_loop(ServoSettings(enabled=False), a1, a2_true, s_ref, 150)
    closed, outputs, _ = closed_loop(ServoSettings(), a1, a2_true, s_ref, 150)
    e_open = np.linalg.norm(open_loop[-1] / scale(s_ref))
    e_closed = np.linalg.norm(closed[-1] / scale(s_ref))
    assert e_open > 0.05
    assert np.allclose(open_loop, open_loop[0])  # open loop: the error stays
    assert e_closed < 1e-3 * e_open
    assert outputs[-1].dp2 - outputs[-1].dp1 == pytest.approx(bias, abs=1e-3)  # Δr undoes the bias


@pytest.mark.slow
def test_integral_reduces_the_lag_behind_a_drifting_position():
    """Robot 2's GPS drifts at 1 cm/s. With ė = -k_c e - k_i ∫_window e + δ the steady lag is
    δ/(k_c + k_i T_w), T_w = n_w·dt the window's span: the P loop lags by δ/k_c, the PI loop less."""
    psi = 0.2
    a1, a2 = planned_pair(1.5, psi)
    s_ref = shape_from_attachments(a1, a2, L)
    drift = 0.01 * np.array([0.0, 0.0, 1.0])

    def final_error(settings):
        servo = ShapeServo(settings, L)
        dp1 = dp2 = np.zeros(3)
        for n in range(300):
            t = n * DT
            p1, p2 = a1 + dp1, a2 + dp2 - drift * t
            out = servo.update(t, Estimate(t, *shape_from_attachments(p1, p2, L)), s_ref, True)
            dp1, dp2 = out.dp1, out.dp2
        return np.linalg.norm(out.error / scale(s_ref))

    p_only = final_error(ServoSettings(k_c=0.5, k_i=0.0))
    pi = ServoSettings(k_c=0.5, k_i=0.3, window=30)
    assert p_only > 1e-3
    assert final_error(pi) / p_only == pytest.approx(pi.k_c / (pi.k_c + pi.k_i * pi.window * DT), rel=0.05)


@pytest.mark.slow
def test_call_rate_does_not_change_the_law():
    """Called three times per camera frame (the setpoint loop at 45 Hz) with the same estimate, the
    corrections are those of one call per frame: the window takes each estimate once."""
    s_ref, (a1, a2) = wrong_start()
    once = ShapeServo(ServoSettings(), L)
    thrice = ShapeServo(ServoSettings(), L)
    dp1 = dp2 = np.zeros(3)
    for n in range(60):
        t = n * DT
        est = Estimate(t, *shape_from_attachments(a1 + dp1, a2 + dp2, L))
        out = once.update(t, est, s_ref, True)
        for k in range(3):
            out3 = thrice.update(t + k * DT / 3, est, s_ref, True)
            assert out3.v_rel == pytest.approx(out.v_rel, rel=1e-12)  # the same command all frame
        if n == 0:
            v0 = out.v_rel  # the once-per-frame servo has had no time to apply its first command
        dp1, dp2 = out.dp1, out.dp2
        # Δr = Σ v_j Δt_j: both integrate v_n over a whole frame from frame 1 on; the 45 Hz one
        # also applied v_0 for the 2/3 frame it ran before frame 1
        assert out3.dp2 - out3.dp1 == pytest.approx(out.dp2 - out.dp1 + v0 * 2 * DT / 3, abs=1e-12)


# -- near-singular shapes ---------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("slack", [1e-3, 1e-7, 0.0])
def test_nearly_taut_reference_gives_a_bounded_answer_that_never_stretches_the_rope(slack):
    """J grows without bound as the planned rope goes taut. Here robot 2 truly flies 0.3 m closer
    than it thinks: the answer stays finite and within the limits, and the commanded span never
    exceeds the planned one (compensating the bias would need a span beyond the plan's, which is
    already taut: the servo does not stretch the rope)."""
    psi = 0.0
    d_ref = L * (1 - slack)
    p1_plan, p2_plan = planned_pair(d_ref, psi)
    s_ref = shape_from_attachments(p1_plan, p2_plan, L)
    a1, a2 = planned_pair(d_ref - 0.3, psi)
    settings = ServoSettings()
    errors, outputs, points = closed_loop(settings, a1, a2, s_ref, 150)
    for out in outputs:
        assert np.all(np.isfinite(out.v_rel)) and np.linalg.norm(out.v_rel) <= settings.v_rel_max + 1e-12
        assert np.linalg.norm(out.dp1) <= settings.dp_max + 1e-12
        assert np.linalg.norm((p2_plan + out.dp2) - (p1_plan + out.dp1)) <= d_ref + 1e-9
    assert max(np.linalg.norm(p2 - p1) for p1, p2 in points) <= d_ref + 1e-9
    # blocked from moving apart, it does not trade the separation for a height difference either
    assert np.all(np.abs(errors[-1]) <= 1.001 * np.abs(errors[0]) + 1e-12)


@pytest.mark.slow
def test_a_wrong_estimate_cannot_make_the_servo_stretch_the_rope():
    """The camera keeps reporting far too much sag whatever the robots do (a bad calibration): the
    servo pushes them apart, but never commands them farther apart than max_span·L."""
    psi = 1.1
    p1_plan, p2_plan = planned_pair(2.5, psi)
    s_ref = shape_from_attachments(p1_plan, p2_plan, L)
    wrong = shape_from_attachments(*planned_pair(2.0, psi), L)
    settings = ServoSettings(dp_max=1.0)  # the Δp limit alone would allow a span of 4.5 m
    servo = ShapeServo(settings, L)
    spans = []
    for n in range(300):
        out = servo.update(n * DT, Estimate(n * DT, *wrong), s_ref, True)
        spans.append(np.linalg.norm((p2_plan + out.dp2) - (p1_plan + out.dp1)))
        assert out.dp1 == pytest.approx(-out.dp2, abs=1e-15)  # still symmetric
    assert max(spans) <= settings.max_span * L + 1e-9
    assert spans[-1] == pytest.approx(settings.max_span * L) and out.saturated


def test_taut_rope_is_brought_back_to_the_planned_sag():
    """The camera sees a taut rope (a = 0) while the plan has sag: the robots come closer. (With J
    evaluated at the taut estimate instead of the reference, J⁺ would be ~0 there and they'd stay.)"""
    psi = 0.6
    s_ref = shape_from_attachments(*planned_pair(2.2, psi), L)
    a1, a2 = planned_pair(L + 0.05, psi)  # farther apart than the rope is long
    taut = shape_from_attachments(a1, a2, L)
    assert taut[0] == 0.0
    servo = ShapeServo(ServoSettings(), L)
    servo.update(0.0, Estimate(0.0, *taut), s_ref, True)
    out = servo.update(DT, Estimate(DT, *taut), s_ref, True)
    assert np.dot(out.dp2 - out.dp1, a2 - a1) < 0  # together
    errors, _, _ = closed_loop(ServoSettings(), a1, a2, s_ref, 150)
    assert np.linalg.norm(errors[-1] / scale(s_ref)) < 1e-2 * np.linalg.norm(errors[0] / scale(s_ref))


# -- limits and anti-windup -------------------------------------------------------------------------

@pytest.mark.slow
def test_limits_hold_and_the_integral_does_not_wind_up():
    psi = 0.5
    s_ref = shape_from_attachments(*planned_pair(1.5, psi), L)
    far = shape_from_attachments(*planned_pair(0.6, psi), L)  # far too much sag
    settings = ServoSettings(k_c=2.0, k_i=2.0, window=1000, v_rel_max=0.2, dp_max=0.3)
    servo = ShapeServo(settings, L)
    for n in range(200):  # the estimate keeps saying "far" (the robots cannot get there)
        out = servo.update(n * DT, Estimate(n * DT, *far), s_ref, True)
        assert np.linalg.norm(out.v_rel) <= settings.v_rel_max + 1e-12
        assert np.linalg.norm(out.dp1) <= settings.dp_max + 1e-12
        assert out.dp1 == pytest.approx(-out.dp2, abs=1e-15)
    assert out.saturated and np.linalg.norm(out.dp1) == pytest.approx(settings.dp_max)
    held = out.dp2 - out.dp1
    # now the error reverses (too little sag): the robots must come back at once; a wound-up
    # integral of 13 s of large error would keep pushing them apart against the limit
    near = shape_from_attachments(*planned_pair(1.7, psi), L)
    for n in range(200, 203):
        out = servo.update(n * DT, Estimate(n * DT, *near), s_ref, True)
        assert np.dot(out.v_rel, held) < 0
    assert np.linalg.norm(out.dp2 - out.dp1) < np.linalg.norm(held)


# -- freezing ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("change, peer_ok, reason", [
    ({"ok": False}, True, "flagged"),
    ({"endpoints_only": True}, True, "endpoints only"),
    ({"low_quality": True}, True, "low quality"),
    ({"t": -1.0}, True, "stale"),
    ({"t": 5.0}, True, "future"),
    ({"a": float("nan")}, True, "not finite"),
    ({}, False, "peer"),
    (None, True, "no estimate"),
])
def test_freeze_holds_the_correction_and_stops_integrating(change, peer_ok, reason):
    s_ref, (a1, a2) = wrong_start()
    s_wrong = shape_from_attachments(a1, a2, L)

    def warmed():
        servo = ShapeServo(ServoSettings(k_i=0.5), L)
        for n in range(10):
            out = servo.update(n * DT, Estimate(n * DT, *s_wrong), s_ref, True)
        return servo, out

    frozen, before = warmed()
    t_freeze = 10 * DT
    for k in range(20):  # 20 frames in trouble
        now = t_freeze + k * DT
        est = None if change is None else Estimate(**{**dict(t=now, a=s_wrong[0], b=s_wrong[1], psi=s_wrong[2]),
                                                      **{key: (now + v if key == "t" else v) for key, v in change.items()}})
        out = frozen.update(now, est, s_ref, peer_ok)
        assert out.frozen and reason in out.reason
        assert np.all(out.v_rel == 0)
        assert out.dp1 == pytest.approx(before.dp1, abs=0) and out.dp2 == pytest.approx(before.dp2, abs=0)
    # after the trouble, it resumes from the held correction with the integral as it was
    reference, _ = warmed()
    t = t_freeze + 20 * DT
    est = Estimate(t, *s_wrong)
    resumed, fresh = frozen.update(t, est, s_ref, True), reference.update(t, est, s_ref, True)
    assert not resumed.frozen and resumed.reason is None
    assert resumed.v_rel == pytest.approx(fresh.v_rel, rel=1e-12)


def test_disabled_servo_never_moves():
    s_ref, (a1, a2) = wrong_start()
    _, outputs, _ = closed_loop(ServoSettings(enabled=False), a1, a2, s_ref, 10)
    assert all(out.frozen and out.reason == "servo disabled" and not out.dp1.any() for out in outputs)


def test_reset_forgets_the_correction():
    s_ref, (a1, a2) = wrong_start()
    servo = ShapeServo(ServoSettings(), L)
    for n in range(5):
        out = servo.update(n * DT, Estimate(n * DT, *shape_from_attachments(a1, a2, L)), s_ref, True)
    assert np.linalg.norm(out.dp1) > 0
    servo.reset()
    out = servo.update(10.0, Estimate(10.0, *shape_from_attachments(a1, a2, L)), s_ref, True)
    assert not out.dp1.any()  # the first step after a reset has no elapsed time to integrate


@pytest.mark.parametrize("s_ref, reason", [((-1.0, 0.5, 0.0), "reference"), ((float("nan"), 0.5, 0.0), "not finite")])
def test_a_bad_reference_freezes(s_ref, reason):
    servo = ShapeServo(ServoSettings(), L)
    out = servo.update(0.0, Estimate(0.0, 2.0, 2.0, 0.0), s_ref, True)
    assert out.frozen and reason in out.reason and not out.v_rel.any()


@pytest.mark.parametrize("window", [1, 7, 30])
def test_window_holds_the_last_n_w_estimates(window):
    """With a constant error the integral fills up to n_w·Δt·e and stays: v grows from k_c e to
    (k_c + k_i n_w Δt) e along a fixed direction (J⁺ is that of the same reference)."""
    s_ref = shape_from_attachments(*planned_pair(1.5, 0.3), L)
    est = shape_from_attachments(*planned_pair(1.45, 0.31), L)
    settings = ServoSettings(k_c=0.5, k_i=0.2, window=window, v_rel_max=5.0, dp_max=5.0, max_span=1.0)
    servo = ShapeServo(settings, L)
    speeds = [np.linalg.norm(servo.update(n * DT, Estimate(n * DT, *est), s_ref, True).v_rel) for n in range(window + 5)]
    full = 1 + settings.k_i * window * DT / settings.k_c
    assert speeds[-1] / speeds[0] == pytest.approx(full, rel=1e-9)
    assert speeds[window] / speeds[0] == pytest.approx(full, rel=1e-9)  # full after n_w steps of Δt
    if window > 1:
        assert speeds[window - 1] / speeds[0] == pytest.approx(1 + settings.k_i * (window - 1) * DT / settings.k_c, rel=1e-9)
