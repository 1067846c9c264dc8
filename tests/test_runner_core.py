"""The runner core's state machine, setpoints, corrections and safety reactions, driven tick by tick
with a vehicle that tracks its setpoints perfectly and a peer that flies its own plan exactly."""
import math

import numpy as np
import pytest

from mission.observation import Abort, ActionFailure, Observation, Prepare, Start
from mission.runner_core import Action, RunnerCore, State
from mission.setpoints import CorrectionFilter, TransitProfile, clamp_norm
from tests.runner_helpers import LinePlan, correction, peer, settings, telemetry

DT = 0.02


class Harness:
    """A pilot-flown vehicle (POSCTL, in the air) handing over to the core; perfect tracking."""

    def __init__(self, plan=None, robot=1, position=(-2.0, 1.0, 2.0), peer_position=(-2.0, -1.0, 2.0),
                 **settings_kw):
        self.core = RunnerCore(settings(robot=robot, **settings_kw))
        self.plan = plan if plan is not None else LinePlan()
        self.t = 1000.0
        self.pos = np.asarray(position, float)
        self.yaw = 0.0
        self.mode, self.armed, self.in_air = "POSCTL", True, True
        self.peer_start = np.asarray(peer_position, float)
        self.peer_age, self.peer_alive = 0.02, True
        self.peer_state = "mirror"      # the peer's runner state in its poses ("mirror": the same as ours)
        self.corr = None
        self.tel_kw = {}
        self.clock_offset = 0.0
        self.follow = True              # the vehicle flies the setpoints (else it stays put)
        self.hold_works = True          # PX4 switches to HOLD when asked
        self.offset = np.zeros(3)       # steady tracking error (e.g. wind)
        self.decisions = []
        self.peer_votes = None          # the peer's plan verdicts; None: it passes every plan offered

    def peer_position(self):
        core = self.core
        if self.plan is None:
            return self.peer_start
        other = self.plan.robot2 if core.robot == 1 else self.plan.robot1
        if core.t0 is not None and self.t >= core.t0:
            return other.sample(self.t - core.t0)[0]
        if core.state in (State.READY, State.EXECUTING):
            return other.sample(0.0)[0]
        return self.peer_start

    def step(self, commands=(), failed=()):
        tel = telemetry(self.pos, yaw=self.yaw, flight_mode=self.mode, armed=self.armed, in_air=self.in_air,
                        **self.tel_kw)
        peer_state = self.core.state.value if self.peer_state == "mirror" else self.peer_state
        obs = Observation(telemetry=tel, peer=peer(self.peer_position(), age=self.peer_age, state=peer_state),
                          peer_alive=self.peer_alive, peer_clock_offset=self.clock_offset, correction=self.corr,
                          commands=tuple(commands), plan=self.plan, failed_actions=tuple(failed),
                          peer_plan_votes=self.peer_votes if self.peer_votes is not None
                          else ({self.plan.digest(): True} if self.plan is not None else {}))
        d = self.core.tick(self.t, obs)
        self.decisions.append((self.t, d))
        if Action.START_OFFBOARD in d.actions:
            self.mode = "OFFBOARD"
        if Action.HOLD in d.actions and self.hold_works:
            self.mode = "HOLD"
        if d.setpoint is not None and self.mode == "OFFBOARD" and self.follow:
            self.pos, self.yaw = d.setpoint.position + self.offset, d.setpoint.yaw
        self.t += DT
        return d

    def run_until(self, state, max_s=60.0):
        for _ in range(int(max_s / DT)):
            d = self.step()
            if d.state is state:
                return d
        raise AssertionError(f"never reached {state}, stuck in {self.core.state}")

    def to_offboard(self, max_s=3.0):
        """Step through the warm-up until PX4 (this harness) is in OFFBOARD."""
        for _ in range(int(max_s / DT)):
            self.step()
            if self.mode == "OFFBOARD":
                return
        raise AssertionError("offboard never engaged")

    def to_ready(self):
        self.step()
        self.step()
        assert self.core.state is State.WAITING_TAKEOFF
        d = self.step([Prepare()])
        assert d.state is State.TRANSIT, [e.reason for e in d.events]
        return self.run_until(State.READY)

    def to_executing(self):
        self.to_ready()
        t0 = self.t + 0.5
        d = self.step([Start(t0)])
        assert any(e.kind == "start_accepted" for e in d.events), [e.reason for e in d.events]
        self.run_until(State.EXECUTING)
        return t0


def published(d, kind):
    return [e for e in d.events if e.kind == kind and e.publish]


# -- the whole run ------------------------------------------------------------------------------

def test_happy_path_through_all_states_in_order():
    h = Harness()
    t0 = h.to_executing()
    h.run_until(State.FINISHED, max_s=h.plan.duration + 1)
    states = [e.data["state"] for _, d in h.decisions for e in d.events if e.kind == "state"]
    assert states == ["waiting_plan", "waiting_takeoff", "transit", "ready", "executing", "finished"]
    # No setpoint before the take-over; START_OFFBOARD exactly once, with a setpoint in the same decision.
    first_cmd = next(i for i, (_, d) in enumerate(h.decisions) if d.setpoint is not None)
    assert all(d.setpoint is None for _, d in h.decisions[:first_cmd])
    offboard = [d for _, d in h.decisions if Action.START_OFFBOARD in d.actions]
    assert len(offboard) == 1 and offboard[0].setpoint is not None
    assert not any(a in (Action.ARM, Action.TAKEOFF) for _, d in h.decisions for a in d.actions)
    # Executing follows the plan from t0 (no correction given).
    for t, d in h.decisions:
        if d.state is State.EXECUTING:
            p, v, yaw = h.plan.robot1.sample(t - t0)
            assert np.allclose(d.setpoint.position, p) and np.allclose(d.setpoint.velocity, v)
            assert d.setpoint.yaw == pytest.approx(yaw)
    # Finished: holds the last planned pose, zero velocity, keeps commanding.
    for _ in range(20):
        d = h.step()
    assert d.state is State.FINISHED
    assert np.allclose(d.setpoint.position, h.plan.robot1.sample(h.plan.duration)[0])
    assert np.allclose(d.setpoint.velocity, 0)


def test_waits_for_every_autopilot_condition():
    h = Harness()
    plan, h.plan = h.plan, None
    for bad in ({"connected": False}, {"ekf_origin_known": False}, {"gps_fix_type": 2}, {"age": 5.0}):
        h.tel_kw = bad
        assert h.step().state is State.WAITING_AUTOPILOT, bad
    h.tel_kw = {}
    assert h.step().state is State.WAITING_PLAN
    h.plan = plan
    assert h.step().state is State.WAITING_TAKEOFF
    h.tel_kw = {"ekf_origin_known": False}         # lost again before take-over: back to waiting
    assert h.step().state is State.WAITING_AUTOPILOT
    h.tel_kw = {}
    assert h.step().state is State.WAITING_TAKEOFF  # the accepted plan is kept


def test_state_changes_are_published_and_logged():
    h = Harness()
    h.to_ready()
    changes = [e for _, d in h.decisions for e in d.events if e.kind == "state"]
    assert changes and all(e.publish for e in changes)
    logged = [r for _, d in h.decisions for topic, r in d.log if topic == "state"]
    assert [r["state"] for r in logged] == [e.data["state"] for e in changes]
    topics = {topic for _, d in h.decisions for topic, _ in d.log}
    assert {"telemetry", "peer", "setpoint", "state", "events"} <= topics


# -- transit ------------------------------------------------------------------------------------

@pytest.mark.slow
def test_transit_profile_is_jerk_limited_and_consistent():
    p0, p1 = np.array([0.0, 0, 2]), np.array([3.0, -4.0, 3.0])
    prof = TransitProfile(p0, p1, 0.0, 0.0, speed=0.5, accel=0.5, yaw_rate=1.0)
    dt = 0.001
    ts = np.arange(0.0, prof.duration + 1.0, dt)
    sps = [prof.sample(t) for t in ts]
    P, V, A = (np.array([getattr(sp, k) for sp in sps]) for k in ("position", "velocity", "acceleration"))
    assert np.linalg.norm(V, axis=1).max() <= 0.5 + 1e-12
    assert np.linalg.norm(A, axis=1).max() <= 0.5 + 1e-12
    fd = np.diff(P, axis=0) / dt
    assert np.allclose(fd, 0.5 * (V[1:] + V[:-1]), atol=1e-3)        # velocity ff = dp/dt
    assert np.allclose(np.diff(V, axis=0) / dt, 0.5 * (A[1:] + A[:-1]), atol=1e-3)   # acceleration ff = dv/dt
    jerk = np.linalg.norm(np.diff(A, axis=0) / dt, axis=1)
    assert jerk.max() < 2.0                                           # continuous acceleration: no steps
    assert np.linalg.norm(A[0]) < 1e-9 and np.linalg.norm(A[-1]) < 1e-9 and np.linalg.norm(V[-1]) < 1e-12
    assert np.allclose(P[0], p0) and np.allclose(P[-1], p1)
    # no overshoot: the distance along the line only grows, never past the goal
    along = (P - p0) @ prof.u
    assert np.all(np.diff(along) >= -1e-12) and along.max() <= prof.distance + 1e-12
    D = np.linalg.norm(p1 - p0)
    assert prof.duration == pytest.approx(D / 0.5 + 1.875 * 0.5 / 0.5)   # D/v + t_a, t_a = 1.875 v/a
    short = TransitProfile(p0, p0 + [0.2, 0, 0], 0.0, 0.0, speed=0.5, accel=0.5, yaw_rate=1.0)
    v_p = math.sqrt(0.2 * 0.5 / 1.875)
    assert short.duration == pytest.approx(2 * 1.875 * v_p / 0.5)       # no cruise
    assert max(np.linalg.norm(short.sample(t).acceleration) for t in np.arange(0, short.duration, 0.01)) <= 0.5 + 1e-9


def test_transit_yaw_turns_the_short_way_at_the_yaw_rate():
    prof = TransitProfile(np.zeros(3), np.zeros(3), math.radians(170), math.radians(-170),
                          speed=0.5, accel=0.5, yaw_rate=math.radians(10))
    assert prof.duration == pytest.approx(1.875 * 2.0)                  # 20°, not 340°, smoothstep
    yaws = np.unwrap([prof.sample(t).yaw for t in np.arange(0, 4.0, 0.01)])
    assert np.all(np.diff(yaws) >= -1e-12) and np.max(np.diff(yaws)) <= math.radians(10) * 0.01 + 1e-9
    assert yaws[-1] == pytest.approx(yaws[0] + math.radians(20))


def test_side_by_side_hand_over_converging_keeps_the_separation_for_any_start_delay():
    """Handed over side by side 1.8 m apart, converging onto start poses 0.9 m apart (min_separation
    0.8): the transits never bring the robots closer than the start poses, whichever starts first."""
    from mission.setpoints import transit_min_distance
    a = TransitProfile([0.0, 0.9, 2.0], [2.0, 0.45, 2.0], 0.0, 0.0, speed=0.5, accel=0.5, yaw_rate=1.0)
    b = TransitProfile([0.0, -0.9, 2.0], [2.0, -0.45, 2.0], 0.0, 0.0, speed=0.5, accel=0.5, yaw_rate=1.0)
    assert transit_min_distance(a, b) == pytest.approx(0.9, abs=1e-6)
    assert transit_min_distance(a, b, skew=1.5) == pytest.approx(0.9, abs=1e-6)
    # crossing paths are caught at some delay even when the simultaneous start would pass
    c = TransitProfile([0.0, 0.0, 2.0], [0.0, -3.0, 2.0], 0.0, 0.0, speed=0.5, accel=0.5, yaw_rate=1.0)
    d = TransitProfile([-3.0, -1.5, 2.0], [0.0, -1.5, 2.0], 0.0, 0.0, speed=0.5, accel=0.5, yaw_rate=1.0)
    assert transit_min_distance(c, d, skew=3.0) < 0.3 < transit_min_distance(c, d)


def test_transit_in_the_core_respects_the_speed_and_reaches_the_start_pose():
    h = Harness(position=(-4.0, 3.0, 3.0))
    h.to_ready()
    sps = [(t, d.setpoint) for t, d in h.decisions if d.state is State.TRANSIT and d.setpoint is not None]
    assert len(sps) > 10
    for (ta, a), (tb, b) in zip(sps, sps[1:]):
        assert np.linalg.norm(b.position - a.position) <= 0.5 * (tb - ta) + 1e-9
        assert np.linalg.norm(a.velocity) <= 0.5 + 1e-12
    assert np.allclose(h.pos, h.plan.robot1.sample(0)[0], atol=0.3)


def test_transit_timeout_aborts_when_the_start_pose_is_never_reached():
    h = Harness()
    h.offset = np.array([0.0, 0.0, -0.5])     # sags 0.5 m below its setpoint: within the tracking limit
    h.step(), h.step()
    h.step([Prepare()])
    d = h.run_until(State.ABORTED, max_s=40)
    assert "start pose not reached" in published(d, "abort")[0].reason and Action.HOLD in d.actions


# -- corrections --------------------------------------------------------------------------------

def test_setpoint_is_plan_plus_correction_clamped_in_size_and_rate():
    h = Harness()
    t0 = h.to_executing()
    h.corr = correction([2.0, 0.0, 0.0])                 # far beyond max 0.5 m
    applied = []
    for _ in range(150):                                 # 3 s
        t = h.t
        d = h.step()
        applied.append(d.setpoint.position - h.plan.robot1.sample(t - t0)[0])
    applied = np.array(applied)
    steps = np.linalg.norm(np.diff(applied, axis=0), axis=1)
    assert steps.max() <= 0.3 * DT + 1e-12               # rate_max 0.3 m/s
    assert np.linalg.norm(applied, axis=1).max() <= 0.5 + 1e-12
    assert np.allclose(applied[-1], [0.5, 0, 0])         # saturated at the size limit
    # A fresh small correction is applied exactly (after the rate limiter catches up).
    h.corr = correction([0.1, -0.2, 0.05])
    for _ in range(100):
        t = h.t
        d = h.step()
    assert np.allclose(d.setpoint.position - h.plan.robot1.sample(t - t0)[0], [0.1, -0.2, 0.05])


def test_stale_correction_decays_to_zero_at_the_rate_limit_and_peer_silence_freezes_it():
    f = CorrectionFilter(max_norm=0.5, rate_max=0.3, stale_after=0.5)
    for _ in range(100):
        f.update(DT, np.array([0.0, 0.4, 0.0]), 0.01)
    assert np.allclose(f.applied, [0, 0.4, 0])
    frozen = f.update(DT, np.array([0.0, -0.4, 0.0]), 0.01, freeze=True)
    assert np.allclose(frozen, [0, 0.4, 0]) and f.status == "frozen"
    trace = [f.update(DT, np.array([0.0, 0.4, 0.0]), 0.8)[1] for _ in range(100)]   # stale
    assert f.status == "stale"
    assert trace[0] == pytest.approx(0.4 - 0.3 * DT)
    assert np.all(np.diff(trace) <= 0) and trace[-1] == pytest.approx(0.0)
    assert trace[int(0.4 / (0.3 * DT)) + 1] == pytest.approx(0.0)     # gone after 0.4/0.3 s, not before
    assert trace[int(0.4 / (0.3 * DT)) - 2] > 0
    assert np.allclose(clamp_norm(np.array([3.0, 4.0, 0.0]), 1.0), [0.6, 0.8, 0])


@pytest.mark.slow
def test_peer_silence_freezes_corrections_in_the_core_then_aborts():
    h = Harness()
    t0 = h.to_executing()
    h.corr = correction([0.0, 0.3, 0.0])
    for _ in range(100):
        h.step()
    h.peer_alive = False                                  # liveliness lost: freeze at once
    h.corr = correction([0.0, -0.3, 0.0])                 # a new correction must not be applied
    held = []
    for _ in range(int(0.25 / DT)):                       # abort after limits.peer_lost_abort_after (0.3 s)
        t = h.t
        d = h.step()
        assert d.state is State.EXECUTING
        held.append(d.setpoint.position - h.plan.robot1.sample(t - t0)[0])
    assert np.allclose(held, [0.0, 0.3, 0.0])
    d = h.run_until(State.ABORTED, max_s=0.5)
    (ab,) = published(d, "abort")
    assert "peer silent" in ab.reason and Action.HOLD in d.actions and d.setpoint is None


# -- the pilot has the last word ------------------------------------------------------------------

@pytest.mark.parametrize("when", [State.TRANSIT, State.READY, State.EXECUTING, State.FINISHED])
def test_rc_mode_switch_makes_the_runner_passive_for_good(when):
    h = Harness(plan=LinePlan(duration=2.0))
    if when is State.TRANSIT:
        h.step(), h.step(), h.step([Prepare()])
        h.to_offboard()
        h.step(), h.step()
    elif when is State.READY:
        h.to_ready()
    else:
        h.to_executing()
        if when is State.FINISHED:
            h.run_until(State.FINISHED)
    assert h.core.state is when
    h.mode = "POSCTL"                                       # the pilot flips the RC switch
    d = h.step()
    assert d.state is State.PASSIVE and d.setpoint is None
    assert d.actions == (Action.RELEASE,)                   # no hold, no mode change: never fight the pilot
    assert published(d, "abort"), "the peer must be told to hold"
    h.mode = "OFFBOARD"                                     # whatever happens next: never command again
    for cmds in ([], [Prepare()], [Start(h.t + 1)], [Abort("x")]):
        d = h.step(cmds)
        assert d.state is State.PASSIVE and d.setpoint is None and d.actions == ()


def test_disarm_or_a_mode_change_while_offboard_engages_is_the_pilot():
    h = Harness()
    h.to_ready()
    h.armed = False
    assert h.step().state is State.PASSIVE
    h = Harness()
    h.step(), h.step()
    h.core.tick(h.t, Observation(telemetry(h.pos, flight_mode="POSCTL"), peer(h.peer_start), True,
                                 commands=(Prepare(),), plan=h.plan))
    assert h.core.state is State.TRANSIT
    d = h.core.tick(h.t + DT, Observation(telemetry(h.pos, flight_mode="ALTCTL"), peer(h.peer_start), True,
                                          plan=h.plan))
    assert d.state is State.PASSIVE


def test_offboard_is_asked_for_after_the_warm_up_and_retried_while_refused():
    """PX4 enables offboard only after more than a second of setpoints (docs v1.16 flight_modes/offboard)
    and refuses it before (TEMPORARILY_REJECTED): stream first, ask, retry, then abort with its reason."""
    h = Harness()
    h.step(), h.step()
    d = h.step([Prepare()])
    assert d.state is State.TRANSIT and Action.START_OFFBOARD not in d.actions and d.setpoint is not None
    requests = []
    for k in range(int(1.5 / DT)):
        d = h.step()
        if Action.START_OFFBOARD in d.actions:
            requests.append(k * DT)
            break
        assert d.setpoint is not None and np.allclose(d.setpoint.position, h.pos)  # warm-up: hold here
    assert requests and requests[0] >= 1.0                    # the warm-up (offboard_warmup 1.2 s)
    # PX4 refuses; the core asks again every offboard_retry (0.5 s) while the refusal is reported
    h.mode = "POSCTL"
    asked = 1
    reason = "COMMAND_DENIED (autopilot: Offboard unavailable: no offboard signal)"
    core = h.core
    for k in range(1, 400):
        d = core.tick(h.t + k * DT, Observation(telemetry(h.pos, flight_mode="POSCTL"), peer(h.peer_start), True,
                                                plan=h.plan,
                                                failed_actions=(ActionFailure("start_offboard", reason),)
                                                if k % 10 == 0 else ()))
        asked += d.actions.count(Action.START_OFFBOARD)
        if d.state is State.ABORTED:
            break
    assert d.state is State.ABORTED and d.actions == (Action.RELEASE,)  # the pilot flies it: no HOLD
    (ab,) = published(d, "abort")
    assert "OFFBOARD" in ab.reason and "no offboard signal" in ab.reason, ab.reason
    assert k * DT == pytest.approx(3.0, abs=3 * DT)           # offboard_timeout after the first request
    assert 4 <= asked <= 7


def test_offboard_that_never_engages_aborts_without_a_mode_change():
    h = Harness()
    h.step(), h.step(), h.step([Prepare()])
    h.mode = "POSCTL"                                       # PX4 did not switch (vehicle model ignores it)
    core = h.core
    for k in range(1, 300):
        d = core.tick(h.t + k * DT, Observation(telemetry(h.pos, flight_mode="POSCTL"), peer(h.peer_start), True,
                                                plan=h.plan))
        if d.state is State.ABORTED:
            break
    assert d.state is State.ABORTED and "OFFBOARD" in published(d, "abort")[0].reason
    assert d.actions == (Action.RELEASE,)                  # the pilot still flies it: no HOLD
    assert k * DT == pytest.approx(1.2 + 3.0, abs=2 * DT)  # warm-up + offboard_timeout


# -- aborts -----------------------------------------------------------------------------------------

def _abort_case(name, h):
    if name == "separation":
        h.peer_start = h.pos + [0.0, -0.5, 0.0]
        h.core.t0 = None if h.core.state is not State.EXECUTING else h.core.t0
        h.peer_position = lambda: h.pos + np.array([0.0, -0.5, 0.0])
    elif name == "geofence":
        h.pos = np.array([25.0, 0.0, 2.0])
        h.follow = False
    elif name == "battery":
        h.tel_kw = {"battery_percent": 10.0}
    elif name == "gps":
        h.tel_kw = {"gps_fix_type": 1}
    elif name == "tracking_error":
        h.follow = False
        h.pos = h.pos + [0.0, 0.0, 1.5]
    elif name == "autopilot":
        h.tel_kw = {"connected": False}


@pytest.mark.slow
@pytest.mark.parametrize("rule", ["separation", "geofence", "battery", "gps", "tracking_error", "autopilot"])
def test_each_safety_rule_aborts_the_run_holds_and_tells_the_peer(rule):
    h = Harness()
    h.to_executing()
    _abort_case(rule, h)
    d = h.run_until(State.ABORTED, max_s=3.0)
    (ab,) = published(d, "abort")
    assert ab.reason.startswith(rule) and ab.data["origin"] == "local"
    assert d.setpoint is None
    if rule == "autopilot":
        # decided on telemetry from an autopilot that is not connected: no HOLD now (it would be
        # delivered late); one as soon as fresh telemetry shows PX4 still in OFFBOARD
        assert Action.HOLD not in d.actions and Action.RELEASE in d.actions   # the stream stops: PX4's failsafe
        assert all(Action.HOLD not in h.step().actions for _ in range(10))
        h.tel_kw = {}
        assert Action.HOLD in h.step().actions
    else:
        assert Action.HOLD in d.actions
    for _ in range(5):
        assert h.step().setpoint is None


def test_abort_command_holds_only_when_commanding_and_is_not_echoed():
    h = Harness()
    h.step(), h.step()
    d = h.step([Abort("ground says stop", origin="ground")])
    assert d.state is State.ABORTED and Action.HOLD not in d.actions   # the pilot flies it: no HOLD
    assert not published(d, "abort")                                 # not our abort: no echo
    h = Harness()
    h.to_executing()
    d = h.step([Abort("robot 2 aborted", origin="peer")])
    assert d.state is State.ABORTED and Action.HOLD in d.actions and not published(d, "abort")


def test_hold_is_repeated_while_px4_stays_in_offboard():
    h = Harness()
    h.to_executing()
    h.tel_kw = {"battery_percent": 10.0}
    h.step()
    assert h.core.state is State.ABORTED
    h.mode, h.hold_works = "OFFBOARD", False               # the hold did not take
    holds = [h.step().actions.count(Action.HOLD) for _ in range(int(2.5 / DT))]
    assert sum(holds) == 2                                # every hold_retry = 1 s
    h.mode = "HOLD"
    h.step()
    h.mode = "OFFBOARD"
    assert sum(h.step().actions.count(Action.HOLD) for _ in range(100)) == 0   # confirmed once: done


# -- refusals ---------------------------------------------------------------------------------------

def _refusals(d, command):
    return [e for e in d.events if e.kind == "refused" and e.data["command"] == command]


def test_start_refused_for_clocks_past_t0_and_another_plan():
    h = Harness()
    h.to_ready()
    h.clock_offset = 0.2
    d = h.step([Start(h.t + 3)])
    assert "disagree" in _refusals(d, "start")[0].reason and d.state is State.READY
    h.clock_offset = None
    assert "unknown" in _refusals(h.step([Start(h.t + 3)]), "start")[0].reason
    h.clock_offset = 0.0
    assert "past" in _refusals(h.step([Start(h.t - 0.5)]), "start")[0].reason
    assert "names plan" in _refusals(h.step([Start(h.t + 3, digest="f" * 64)]), "start")[0].reason
    for _ in range(300):
        assert h.step().state is State.READY               # none of those started anything
    d = h.step([Start(h.t + 1, digest=h.plan.digest())])
    assert not _refusals(d, "start")


def test_prepare_refused_before_takeoff_before_a_plan_and_when_transits_would_cross():
    h = Harness()
    h.in_air = False
    h.step(), h.step()
    d = h.step([Prepare()])
    assert "not in the air" in _refusals(d, "prepare")[0].reason and d.state is State.WAITING_TAKEOFF
    h = Harness()
    h.plan = None
    h.step(), h.step()
    assert _refusals(h.step([Prepare()]), "prepare") and h.core.state is State.WAITING_PLAN
    # Robots on the wrong sides: robot 1 (goal y = +0.75) starts at y = -1, the peer (goal -0.75) at +1.
    h = Harness(position=(0.0, -1.0, 2.0), peer_position=(0.0, 1.0, 2.0))
    h.step(), h.step()
    d = h.step([Prepare()])
    assert "transits" in _refusals(d, "prepare")[0].reason and d.state is State.WAITING_TAKEOFF
    assert h.step([Start(h.t + 2)]).state is State.WAITING_TAKEOFF


def test_plan_outside_the_geofence_is_rejected_and_a_good_one_accepted():
    h = Harness(plan=LinePlan(start=(15, 0, 2), velocity=(1.0, 0, 0), tag="bad"))
    d = h.step()
    assert d.state is State.WAITING_PLAN and published(d, "plan_rejected")
    assert not published(h.step(), "plan_rejected")       # reported once per plan
    h.plan = LinePlan(tag="good")
    d = h.step()
    assert d.state is State.WAITING_TAKEOFF and published(d, "plan_accepted")


# -- auto take-off (simulation) --------------------------------------------------------------------

def test_auto_takeoff_arms_and_takes_off_and_retries_only_when_configured():
    h = Harness()
    h.armed, h.in_air = False, False
    for _ in range(400):
        assert not h.step().actions                        # never without auto_takeoff
    h = Harness(auto_takeoff=True)
    h.armed, h.in_air = False, False
    acts = [(t, d.actions) for t, d in ((h.t, h.step()) for _ in range(int(6 / DT)))]
    asked = [(t, a) for t, a in acts if a]
    assert asked[0][1] == (Action.ARM, Action.TAKEOFF)
    assert len(asked) == 2 and asked[1][0] - asked[0][0] == pytest.approx(5.0, abs=DT)
    h.armed, h.in_air = True, True
    assert not any(h.step().actions for _ in range(400))


def test_flies_a_real_planner_plan_the_same_way():
    from tests.runner_helpers import real_plan

    line = LinePlan(duration=3.0)
    plan = real_plan(line)
    h = Harness(plan=plan)
    t0 = h.to_executing()
    h.run_until(State.FINISHED, max_s=4.0)
    for t, dec in h.decisions:
        if dec.state is State.EXECUTING:
            p, v, yaw = line.robot1.sample(t - t0)
            assert np.allclose(dec.setpoint.position, p, atol=1e-9) and np.allclose(dec.setpoint.velocity, v)
    assert any(e.kind == "plan_accepted" and e.data["digest"] == plan.digest()
               for _, dec in h.decisions for e in dec.events)


def test_losing_telemetry_while_commanding_aborts():
    h = Harness()
    h.to_executing()
    d = h.core.tick(h.t, Observation(None, peer(h.peer_position()), True, plan=h.plan))
    assert d.state is State.ABORTED and "telemetry" in published(d, "abort")[0].reason


def test_status_reports_state_reason_plan_and_t0():
    h = Harness()
    assert h.core.status() == {"state": "waiting_autopilot", "reason": "", "plan_digest": None, "t0": None}
    t0 = h.to_executing()
    h.tel_kw = {"battery_percent": 5.0}
    h.step()
    st = h.core.status()
    assert st["state"] == "aborted" and st["reason"].startswith("battery")
    assert st["plan_digest"] == h.plan.digest() and st["t0"] == t0


def test_prepare_refused_when_the_transit_line_crosses_a_concave_fence():
    from mission.safety import Geofence

    # A U-shaped fence: the notch x in [-1, 1], y in [-3, 5] is outside. The pilot left robot 1 on the
    # left arm (x = -3); the plan starts on the right arm (x = +3): the straight line crosses the notch.
    u = Geofence(np.array([[-5, -5], [5, -5], [5, 5], [1, 5], [1, -3], [-1, -3], [-1, 5], [-5, 5]], float), 0.4, 15)
    plan = LinePlan(start=(3.0, 0.0, 2.0), velocity=(0.0, 0.2, 0.0), duration=5.0)
    h = Harness(plan=plan, position=(-3.0, 0.75, 2.0), peer_position=(3.0, -0.75, 2.0), limits_kw={"geofence": u})
    h.step(), h.step()
    d = h.step([Prepare()])
    assert d.state is State.WAITING_TAKEOFF
    assert "leave the geofence" in _refusals(d, "prepare")[0].reason
    h = Harness(plan=plan, position=(3.0, 2.0, 2.0), peer_position=(3.0, -0.75, 2.0), limits_kw={"geofence": u})
    h.step(), h.step()
    assert h.step([Prepare()]).state is State.TRANSIT      # same arm: allowed


def test_a_prepare_in_the_tick_the_plan_arrives_is_refused_not_half_taken():
    h = Harness()
    plan, h.plan = h.plan, None
    h.step()
    assert h.core.state is State.WAITING_PLAN
    h.plan = plan
    d = h.step([Prepare()])
    assert d.state is State.WAITING_TAKEOFF and Action.START_OFFBOARD not in d.actions
    assert _refusals(d, "prepare") and d.setpoint is None
    assert h.step([Prepare()]).state is State.TRANSIT


# -- commands on fresh telemetry only; failsafe named (issue 13) -----------------------------------

def test_no_hold_is_decided_on_stale_telemetry_and_none_when_px4_has_left_offboard():
    """A two-way link loss: telemetry goes stale, PX4's failsafe puts the vehicle in Position mode.
    No HOLD may be decided while the telemetry is stale (it would be delivered when the link returns),
    and none once fresh telemetry shows the failsafe's mode."""
    h = Harness()
    h.to_executing()
    for age in (0.3, 0.7, 1.5, 3.0, 6.0):             # the telemetry ages: tracking rule, then timeout
        h.tel_kw = {"age": age}
        d = h.step()
        assert Action.HOLD not in d.actions or age <= 0.5
    assert h.core.state is State.ABORTED
    holds = [h.step().actions.count(Action.HOLD) for _ in range(int(3.0 / DT))]
    assert sum(holds) == 0                              # still stale: nothing queued behind the link
    # the position is back before PX4's next heartbeat: the mode on record (OFFBOARD) is from before
    h.tel_kw = {"age": 0.02, "mode_fresh": False}
    assert sum(h.step().actions.count(Action.HOLD) for _ in range(40)) == 0
    h.tel_kw, h.mode = {"age": 0.02}, "POSCTL"          # the heartbeat: PX4's failsafe has the vehicle
    assert sum(h.step().actions.count(Action.HOLD) for _ in range(100)) == 0
    h.mode = "OFFBOARD"                                 # (and confirmed: later telemetry changes nothing)
    assert sum(h.step().actions.count(Action.HOLD) for _ in range(100)) == 0


@pytest.mark.parametrize("failsafe, expected", [
    ("Failsafe activated: no offboard, POSCTL", "PX4 failsafe"),
    (None, "left OFFBOARD for POSCTL (pilot or failsafe)")])
def test_leaving_offboard_is_named_failsafe_only_when_px4_said_so(failsafe, expected):
    h = Harness()
    h.to_executing()
    h.mode = "POSCTL"
    h.tel_kw = {"failsafe": failsafe}
    d = h.step()
    assert d.state is State.PASSIVE and d.actions == (Action.RELEASE,)
    assert expected in h.core.last_reason, h.core.last_reason


def test_prepare_refused_naming_a_stream_that_arrives_too_slowly():
    h = Harness()
    h.step(), h.step()
    h.tel_kw = {"stream_problems": ("LOCAL_POSITION_NED arrives at 1.0 Hz (needs >= 15 Hz; 30 Hz requested)",)}
    d = h.step([Prepare()])
    (r,) = [e for e in d.events if e.kind == "refused"]
    assert "LOCAL_POSITION_NED arrives at 1.0 Hz" in r.reason and d.state is State.WAITING_TAKEOFF
