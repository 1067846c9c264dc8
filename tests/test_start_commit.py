"""The start both robots commit to, clocks watched in flight, stalls named (issue 11), in the pure
core: a robot executing whose peer is not seen executing `limits.start_commit_s` after t0 aborts;
a clock offset beyond `limits.clock_skew_max` in flight aborts; a HOLD our own setpoint watchdog
commanded is a stall, not the pilot."""
from mission.observation import Abort
from mission.runner_core import Action, State
from tests.test_runner_core import DT, Harness


def test_peer_still_ready_after_the_commit_window_aborts_naming_it():
    h = Harness()
    h.to_ready()
    h.peer_state = "ready"                      # the peer refused the start (e.g. its clock check)
    t0 = h.t + 0.3
    h.step([_start(t0)])
    h.run_until(State.EXECUTING, max_s=1.0)
    d = h.run_until(State.ABORTED, max_s=1.5)
    (ab,) = [e for e in d.events if e.kind == "abort"]
    assert "peer not executing 0.5 s after t0 (it is ready" in ab.reason and ab.publish
    assert Action.HOLD in d.actions
    assert 0.5 <= h.t - t0 <= 0.5 + 3 * DT     # alone for the window, not more


def test_peer_seen_executing_commits_the_start_and_it_goes_on():
    h = Harness()
    h.to_executing()
    for _ in range(int(1.0 / DT)):
        assert h.step().state is State.EXECUTING
    h.peer_state = "executing"
    assert h.step().state is State.EXECUTING


def test_clock_offset_beyond_the_limit_in_flight_aborts():
    h = Harness()
    h.to_executing()
    h.step()
    h.clock_offset = 2.0                        # a +2 s step of the peer's clock during the flight
    d = h.step()
    assert d.state is State.ABORTED
    assert any("in flight: clocks of the two robots disagree by 2000 ms" in e.reason for e in d.events)


def test_a_stall_the_watchdog_held_is_an_abort_naming_the_stall_not_the_pilot():
    h = Harness()
    h.to_executing()
    h.mode = "HOLD"                              # the vehicle's setpoint watchdog ended offboard
    d = h.step([Abort("control loop stalled 0.9 s: the setpoint watchdog commanded HOLD", origin="stall")])
    assert d.state is State.ABORTED
    assert [e.reason for e in d.events if e.kind == "abort"] == [
        "control loop stalled 0.9 s: the setpoint watchdog commanded HOLD"]
    assert not any("pilot switched" in e.reason for e in d.events)


def test_a_pilot_switch_after_a_stall_is_still_the_pilots():
    h = Harness()
    h.to_executing()
    h.mode = "POSCTL"
    d = h.step([Abort("control loop stalled 0.9 s", origin="stall")])
    assert d.state is State.PASSIVE
    assert Action.HOLD not in d.actions and Action.RELEASE in d.actions


def _start(t0):
    from mission.observation import Start

    return Start(t0)
