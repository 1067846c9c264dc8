"""Robot 1's servo step (mission.leader): its rules, and one decision for the field runner and the
fast simulation — both shells fed the same observations decide the same corrections; and the peer's
halt (mission.runner_adapt.PeerHaltWatch on the peer's State and pose) is one decision too."""
import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from mission.config import RobotConfig
from mission.flightlog import FlightLog
from mission.leader import LeaderStep
from mission.link.messages import Pose
from mission.link.messages import State as StateMessage
from mission.observation import Abort, Observation, PeerPose
from mission.runner import Runner
from mission.runner_core import State
from mission.servo import ServoSettings, ShapeSample, ShapeServo
from mission.sim.fast import FastOptions, FastSimulation
from mission.sim.settings import Event
from perception.pipeline import RopeEstimate
from planner.scenario import load_scenario
from planner.shape import plan_scenario

DATA = Path(__file__).parent / "data"
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def channel():
    sc = load_scenario(DATA / "sim_channel_short.yaml")
    return sc, plan_scenario(sc)


def _step(leader, plan, now, est, *, state=State.EXECUTING, t0=100.0, alive=True, age=0.05):
    return leader.step(now, est, state, t0, plan, alive, age)


def test_rules_rate_state_reference_and_peer_freshness(channel):
    sc, plan = channel
    leader = LeaderStep(ShapeServo(ServoSettings(), sc.rope.length), peer_freeze_after=0.15)
    a, b, psi = plan.servo_reference.sample(1.0)
    est = ShapeSample(101.0, a + 0.2, b, psi)
    d = _step(leader, plan, 101.0, est)
    assert d is not None and d.plan_time == pytest.approx(1.0) and not d.frozen
    np.testing.assert_allclose(d.s_ref, plan.servo_reference.sample(1.0))
    assert _step(leader, plan, 101.02, est) is None                 # the same estimate: no second step
    # peer freshness is the safety limit given (0.15 s here), not a constant of the shell
    assert _step(leader, plan, 101.1, dataclasses.replace(est, t=101.1), age=0.14).peer_fresh
    late = _step(leader, plan, 101.2, dataclasses.replace(est, t=101.2), age=0.16)
    assert not late.peer_fresh and late.frozen and late.reason == "peer robot silent"
    assert not _step(leader, plan, 101.3, dataclasses.replace(est, t=101.3), alive=False).peer_fresh
    # the plan time is clamped to the plan; before t0 or outside EXECUTING there is no step
    end = _step(leader, plan, 100.0 + plan.duration + 50, dataclasses.replace(est, t=500.0))
    assert end.plan_time == pytest.approx(plan.duration)
    assert _step(leader, plan, 501.0, dataclasses.replace(est, t=501.0), state=State.READY) is None
    assert _step(leader, plan, 502.0, dataclasses.replace(est, t=502.0), t0=None) is None
    # a disabled servo consumes estimates and never corrects
    off = LeaderStep(ShapeServo(ServoSettings(enabled=False), sc.rope.length), 0.3)
    assert _step(off, plan, 101.0, est) is None and off.last_estimate_t == 101.0


class _Estimates:
    """Robot 1's perception as the runner sees it: the latest estimate (here: the fast simulation's)."""

    def __init__(self):
        self.estimate = None

    def latest(self):
        return self.estimate

    def close(self):
        pass


class _Corrections:
    """The runner's link as far as the servo uses it: the corrections it publishes for robot 2."""

    def __init__(self):
        self.sent = []

    def publish_correction(self, msg):
        self.sent.append(msg)


class Shadowed(FastSimulation):
    """The fast simulation with a field Runner (robot 1, its own servo) shadowing its leader: at each
    camera frame the runner's `_servo_step` gets what robot 1's shell would observe — the same
    estimate, the same peer pose age and liveliness, and the flight's own core."""

    def __init__(self, *args, runner, **kw):
        super().__init__(*args, **kw)
        self.runner, self.perception, self.link = runner, _Estimates(), _Corrections()
        runner._perception = self.perception
        self.pairs, self.outputs = [], []
        step = self.leader.step

        def recorded(now, *args):             # the fast shell's decisions, as they are made
            d = step(now, *args)
            if d is not None:
                self.outputs.append((now, d.out))
            return d
        self.leader.step = recorded

    def _estimate_shape(self, now):
        est = super()._estimate_shape(now)
        if est is not None:   # as the runner's perception worker hands it over (the exact-model sample)
            self.perception.estimate = RopeEstimate(t=est.t, a=est.a, b=est.b, psi=est.psi, ok=est.ok,
                                                    endpoints_only=est.endpoints_only)
        return est

    def _leader_step(self, t_plan):
        r1, r2 = self.robots["robot1"], self.robots["robot2"]
        if self.t0 is not None and 2.0 <= t_plan < 2.6 and r2.alive:
            r2.last_pose_t = self.t0 + 2.0   # the link loses robot 2's poses for 0.6 s (alive all along)
        fast_before = r1.correction
        super()._leader_step(t_plan)
        if not r1.alive:
            return
        self.runner.core = r1.core           # the flight's core: state, t0 and plan
        peer = None if r2.pose is None else PeerPose(r2.pose[0], r2.pose[1], self.now - r2.last_pose_t, None)
        obs = Observation(telemetry=None, peer=peer, peer_alive=r2.alive)
        runner_before = self.runner._own_correction
        self.runner._servo_step(self.link, obs, self.now, self.now)
        fast_stepped, runner_stepped = r1.correction is not fast_before, self.runner._own_correction is not runner_before
        assert fast_stepped == runner_stepped, (self.now, fast_stepped, runner_stepped)
        if runner_stepped:
            self.pairs.append((self.now, r1.correction, r2.correction if r2.alive else None,
                               self.runner._own_correction, self.link.sent[-1] if self.link.sent else None))


def _robot1_config(tmp_path):
    """robot1-sim.yaml with a short peer freeze (0.12 s) and the short scenario's separation; both cores."""
    cfg_path = tmp_path / "robot1.yaml"
    raw = yaml.safe_load((REPO / "config/robot1-sim.yaml").read_text())
    raw["limits"].setdefault("peer_timeout", {})["freeze_after"] = 0.12
    raw["limits"]["min_separation"] = 0.5     # the short scenario's transit passes closer than the field's 0.8 m
    raw["servo"] = {"k_c": 0.8, "window": 12}
    cfg_path.write_text(json.dumps(raw))
    cfg = RobotConfig.load(cfg_path)
    return cfg, {1: cfg.core_settings(), 2: dataclasses.replace(cfg.core_settings(), robot=2)}


@pytest.mark.slow
def test_runner_and_fast_simulation_decide_the_same_corrections(channel, tmp_path):
    """A whole fast flight with robot 2 killed mid-run (the peer goes silent: both must freeze)."""
    sc, plan = channel
    cfg, cores = _robot1_config(tmp_path)
    opts = FastOptions(camera=False, robot_core=cores, servo_settings=cfg.servo,
                       extra_events=(Event(4.0, "kill", "robot2"),))
    runner = Runner(cfg)
    with FlightLog(tmp_path, prefix="robot1") as log:
        runner.log = log
        sim = Shadowed(sc, plan, options=opts, runner=runner)
        sim.run()
    assert len(sim.pairs) > 50, sim.recorder.events[:8]
    # while the poses were lost the servo froze once they were older than freeze_after (0.12 s), not 0.3 s
    lost = [(now - sim.t0, out) for now, out in sim.outputs if 2.0 <= now - sim.t0 < 2.6]
    assert lost and all(o.frozen == (t > 2.0 + 0.12) for t, o in lost if abs(t - 2.12) > 0.02), lost
    frozen_peer = 0
    for now, (dp1_fast, _), r2_corr, (dp1_runner, _), sent in sim.pairs:
        np.testing.assert_array_equal(dp1_fast, dp1_runner)
        if r2_corr is not None and sent is not None and sent.t == now:
            np.testing.assert_array_equal(r2_corr[0], np.asarray(sent.dp))
        frozen_peer += sent is not None and sent.t == now and sent.frozen
    assert frozen_peer > 0          # after the kill both shells froze on the silent peer


class _Drained:
    def drain(self):
        return []


class HaltShadowed(FastSimulation):
    """The fast simulation with a field Runner (robot 1) shadowing robot 1's observation: before each
    of robot 1's ticks the runner's own `_observe` gets robot 2's last State message and pose as the
    link would hold them; robot 2's published abort is lost on the link, so only the peer's State and
    pose can stop robot 1."""

    def __init__(self, *args, runner, **kw):
        super().__init__(*args, **kw)
        self.runner = runner
        self.halts = []          # (now, the fast shell's halt, the runner's halt)

    def _on_event(self, r, ev):
        r1 = self.robots["robot1"]
        kept = list(r1.inbox)
        super()._on_event(r, ev)
        if r.name == "robot2" and ev.kind == "abort":
            r1.inbox = kept                  # the link loses robot 2's abort message

    def _observation(self, r):
        obs = super()._observation(r)
        if r.name != "robot1":
            return obs
        r2, run = self.robots["robot2"], self.runner
        run.core = r.core                    # the flight's core: its state decides whether a halt is news
        state = None if r2.reported is None else StateMessage(2, self.now, *r2.reported)
        pose = None if r2.pose is None else Pose(2, self.now, tuple(r2.pose[0]), (0.0, 0.0, 0.0), r2.pose[1],
                                                 r2.state.value)
        run._peer_state = SimpleNamespace(latest=state)
        run._peer_pose = SimpleNamespace(latest=pose, age=lambda now: self.now - r2.last_pose_t,
                                        clock_skew=lambda within_s, now: None)
        run._cmd_sub = run._peer_acks = _Drained()
        run._plans = SimpleNamespace(plan=None)
        field = run._observe(None, SimpleNamespace(alive={"robot2"} if r2.alive else set()), self.now, self.now)
        fast_halt = [c for c in obs.commands if isinstance(c, Abort)]
        field_halt = [c for c in field.commands if isinstance(c, Abort)]
        assert fast_halt == field_halt, (self.now, fast_halt, field_halt)
        if fast_halt:
            self.halts.append((self.now, fast_halt))
        return obs


@pytest.mark.slow
def test_runner_and_fast_simulation_take_the_same_peer_halt(channel, tmp_path):
    """Robot 2's pilot takes it over mid-run and its abort message is lost: robot 1 stops on robot 2's
    State ("robot 2 is passive: <why>"), decided alike by the field runner's observation and the fast
    simulation's, once."""
    sc, plan = channel
    cfg, cores = _robot1_config(tmp_path)
    opts = FastOptions(camera=False, robot_core=cores, servo_settings=cfg.servo, hold_after_stop=0.5,
                       extra_events=(Event(3.0, "rc_switch", "robot2"),))
    sim = HaltShadowed(sc, plan, options=opts, runner=Runner(cfg))
    rec = sim.run()
    assert len(sim.halts) == 1, sim.halts
    (_, [halt]), = sim.halts
    assert halt.origin == "peer" and halt.reason.startswith("robot 2 is passive: left OFFBOARD for POSCTL"), halt
    r1_aborts = [e for e in rec.events if e["robot"] == "robot1" and e["what"] == "abort"]
    assert [e["reason"] for e in r1_aborts] == [halt.reason], rec.events
    assert sim.robots["robot1"].state is State.ABORTED and sim.robots["robot2"].state is State.PASSIVE
