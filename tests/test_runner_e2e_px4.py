"""Two runners against mocks as strict as PX4 (issue 13), judged from the autopilots' side.

The mocks run PX4's defaults: offboard only after more than a second of setpoints (docs.px4.io v1.16
flight_modes/offboard), Normal-mode stream rates (PX4 mavlink_main.cpp MAVLINK_MODE_NORMAL:
LOCAL_POSITION_NED 1 Hz until asked), the offboard-loss failsafe to Position mode (COM_OBL_RC_ACT = 0),
PX4's spherical local projection around EKF origins 150 m from the robots, HOME_POSITION apart from
the EKF origin. World positions of what the autopilots received and of where they truly are come
from PX4's projection written independently (tests/test_frames.py: great-circle distance and bearing),
not from mission.frames."""
import asyncio
import time

import numpy as np
import pytest

from mission import ground
from mission.flightlog import read_records
from tests.runner_e2e_rig import fly_to_ready, make_robot, prepare_both, running_pair, short_plan, wait_mode, wait_until
from tests.test_frames import destination, great_circle_ned

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120), pytest.mark.usefixtures("no_python_thread_leak")]

#: EKF origins 150 m from each robot's start, in different directions (world x north, y west)
FAR_ORIGINS = {1: np.array([150.0, 0.0]), 2: np.array([-106.07, -106.07])}
#: handed over side by side, 1.8 m apart (the plan's start poses are 0.86 m apart along x)
SIDE_BY_SIDE = {1: np.array([-0.47, 0.0]), 2: np.array([0.47, 0.0])}
MIN_SEPARATION = 0.65     # the plan's closest approach is 0.81 m (>= this + limits.plan.separation_margin)
MESSAGE_REQUESTS = {511, 512, 520}


def world_of(ned, origin, base):
    """A NED point of the vehicle with EKF origin `origin` -> world, by the great-circle definition."""
    n, e, d = great_circle_ned(destination(origin, *ned), base)
    return np.array([n, -e, -d])


class AutopilotSide:
    """What the mocks received and where they truly were, sampled every 10 ms."""

    def __init__(self, rigs, base):
        self.rigs, self.base = rigs, base
        self.setpoints = {r: [] for r in rigs}   # (arrival monotonic, wall, world position)
        self.truth = {r: [] for r in rigs}       # (wall, world position, mode)
        self._seen = {r: None for r in rigs}

    async def run(self):
        while True:
            wall = time.time()
            for r, rig in self.rigs.items():
                ap = rig.ap
                self.truth[r].append((wall, world_of(ap.true_position_ned(), ap.ekf_origin, self.base), ap.mode))
                t_sp, sp = ap.last_setpoint_time, ap.last_setpoint
                if t_sp is not None and t_sp != self._seen[r]:
                    self._seen[r] = t_sp
                    self.setpoints[r].append((t_sp, wall - (time.monotonic() - t_sp),
                                              world_of(sp.position, ap.ekf_origin, self.base)))
            await asyncio.sleep(0.01)


@pytest.fixture
async def strict_duo(mock_vehicle_factory, link_net, tmp_path):
    plan = short_plan()
    rigs = {r: make_robot(r, plan, mock_vehicle_factory, link_net, tmp_path, origin_offset=FAR_ORIGINS[r],
                          ground_offset=SIDE_BY_SIDE[r], limits={"min_separation": MIN_SEPARATION})
            for r in (1, 2)}
    for rig in rigs.values():
        assert rig.ap.rates_hz[32] == 1.0                     # LOCAL_POSITION_NED: Normal mode, until asked
        assert rig.ap.home_position != rig.ap.ekf_origin
    async with running_pair(rigs, link_net) as (glink, signer):
        yield rigs, glink, signer, plan


async def test_flies_the_plan_with_px4s_rules_far_origins_and_a_side_by_side_hand_over(strict_duo, capsys):
    """The plan flown end to end, open loop, judged from the autopilots' side: what PX4 received, where
    the robots truly were (tracking, the attachment midpoint over the hook), when each started, and
    how both ended (the plan's digest held, HOLD after the clean stop from finished)."""
    rigs, glink, signer, plan = strict_duo
    side = AutopilotSide(rigs, rigs[1].runner.cfg.world_origin)
    sampler = asyncio.create_task(side.run())
    try:
        pushed = await fly_to_ready(rigs, glink, signer, plan)
        assert pushed.digest == plan.digest()
        t_prepare = time.time()
        for rig in rigs.values():   # the runner asked for its streams: LOCAL_POSITION_NED at 30 Hz
            assert rig.ap.rates_hz[32] == pytest.approx(30.0, rel=0.01)
        t0 = await ground.start(glink, signer, lead_s=1.0, timeout=25.0, confirm_timeout=3.0)
        await wait_until(lambda: all(r.runner.state.value == "finished" for r in rigs.values()),
                         plan.duration + 5.0, "both robots finished")
    finally:
        sampler.cancel()
        await asyncio.gather(sampler, return_exceptions=True)
    summaries = {r: await rig.finish() for r, rig in rigs.items()}
    report = []
    for r, s in summaries.items():       # both held the plan's digest and ended holding
        assert s.plan_digest == plan.digest()
        assert rigs[r].ap.mode == "HOLD", f"robot{r} left in {rigs[r].ap.mode}"
    for r in rigs:
        # PX4's warm-up rule was met: OFFBOARD was entered (a young stream would have been refused)
        assert any(m == "OFFBOARD" for _, _, m in side.truth[r])
        # every setpoint PX4 received during the plan, in the world, against the plan at the plan time
        # of the tick that sent it (flight log; MAVSDK's 20 Hz repeats belong to the latest tick):
        # within 3 cm. The tick is one of the last three logged before the arrival.
        ticks = [(t, d["plan_time"]) for topic, t, d in read_records(summaries[r].log_path)
                 if topic == "setpoint" and d.get("plan_time") is not None]
        tick_t = np.array([t for t, _ in ticks])
        traj = plan.robot(r)
        errs = []
        for _, wall, p in side.setpoints[r]:
            k = int(np.searchsorted(tick_t, wall))
            if k < 3 or k >= len(ticks) or not 0.2 <= ticks[k - 1][1] <= plan.duration - 0.2:
                continue
            errs.append(min(np.linalg.norm(p - traj.sample(ticks[j][1])[0]) for j in range(k - 3, k)))
        assert len(errs) > 100
        report.append(f"robot{r}: setpoints at PX4 vs plan (world): max {max(errs) * 100:.1f} cm over {len(errs)}")
        assert max(errs) < 0.03, report[-1]
    # the true separation during the plan against the plan's own
    w1, p1, _ = zip(*side.truth[1])
    _, p2, _ = zip(*side.truth[2])
    w, sep = np.asarray(w1), np.linalg.norm(np.asarray(p1) - np.asarray(p2), axis=1)
    d_plan = np.linalg.norm(np.asarray(plan.robot(1).position) - np.asarray(plan.robot(2).position), axis=1)
    during = (w >= t0 + 1.0) & (w <= t0 + plan.duration)
    dev = np.abs(sep[during] - np.interp(w[during] - t0, plan.t, d_plan))
    report.append(f"true separation vs plan: max deviation {dev.max() * 100:.1f} cm")
    assert dev.max() < 0.10, report[-1]
    # the transit from the side-by-side hand-over never came closer than the limit
    transit = (w >= t_prepare) & (w <= t0)
    start_sep = float(np.linalg.norm(np.asarray(plan.robot(1).position[0]) - np.asarray(plan.robot(2).position[0])))
    report.append(f"transit from 1.8 m side by side onto {start_sep:.3f} m: closest {sep[transit].min():.3f} m "
                  f"(limit {MIN_SEPARATION} m)")
    assert sep[transit].min() >= MIN_SEPARATION, report[-1]
    assert sep[transit].min() >= start_sep - 0.05, report[-1]    # no dip below the start poses' separation
    # tracking: the true positions against the plan's own samples, after the first second (feed-forward start)
    tau = w[during] - t0
    truth = {1: np.asarray(p1)[during], 2: np.asarray(p2)[during]}
    assert during.sum() > 0.8 * (plan.duration - 1.0) / 0.02 * 0.5
    for r in (1, 2):
        err = np.linalg.norm(truth[r] - np.array([plan.robot(r).sample(x)[0] for x in tau]), axis=1)
        rms, mx = float(np.sqrt(np.mean(err ** 2))), float(err.max())
        report.append(f"robot{r}: tracking RMS {rms * 100:.1f} cm, max {mx * 100:.1f} cm at plan time "
                      f"{tau[int(np.argmax(err))]:.2f} s")
        assert rms < 0.10 and mx < 0.25, report[-1]
    # the midpoint of the attachment points follows the hook: horizontally p_hook, vertically
    # p_hook + sag with sag = a d²/4 (plan arrays, not the robot trajectories)
    mid = 0.5 * (truth[1] + truth[2]) - np.array([0, 0, plan.attach_offset])
    hook = np.array([[np.interp(x, plan.t, plan.hook[:, k]) for k in range(3)] for x in tau])
    sag = np.interp(tau, plan.t, plan.a * plan.d ** 2 / 4)
    horiz = np.linalg.norm(mid[:, :2] - hook[:, :2], axis=1)
    vert = mid[:, 2] - (hook[:, 2] + sag)
    report.append(f"midpoint vs hook: horizontal RMS {np.sqrt(np.mean(horiz ** 2)) * 100:.1f} cm "
                  f"max {horiz.max() * 100:.1f} cm; vertical (vs hook + sag) RMS {np.sqrt(np.mean(vert ** 2)) * 100:.1f} cm")
    assert np.sqrt(np.mean(horiz ** 2)) < 0.10 and horiz.max() < 0.25, report[-1]
    assert np.sqrt(np.mean(vert ** 2)) < 0.10, report[-1]
    # the robots start within one setpoint period of each other (flight logs: the tick that entered
    # "executing", wall clock), and each loop kept its period
    starts = {}
    for r, s in summaries.items():
        rec = [tt for topic, tt, d in read_records(s.log_path) if topic == "state" and d["state"] == "executing"]
        assert len(rec) == 1
        starts[r] = rec[0]
        assert 0.0 <= starts[r] - t0 < 0.02 + 0.005
        report.append(f"robot{r} started {(starts[r] - t0) * 1e3:.1f} ms after t0; loop lateness p50 "
                      f"{s.jitter['p50_ms']:.2f} ms p99 {s.jitter['p99_ms']:.2f} ms max {s.jitter['max_ms']:.2f} ms "
                      f"over {s.ticks} ticks")
    assert abs(starts[1] - starts[2]) < 1.0 / 50
    with capsys.disabled():
        print("\n  " + "\n  ".join(report))


async def test_after_a_two_way_link_loss_of_6_s_no_command_reaches_the_vehicle(strict_duo):
    rigs, glink, signer, plan = strict_duo
    await fly_to_ready(rigs, glink, signer, plan)
    await ground.start(glink, signer, lead_s=0.6, timeout=25.0, confirm_timeout=3.0)
    await asyncio.sleep(1.0)
    r2 = rigs[2]
    r2.ap.link_loss(6.0)                                   # both ways
    t_loss = time.monotonic()
    await wait_mode(r2.ap, "POSCTL", 3.0)                  # PX4's offboard-loss failsafe (COM_OBL_RC_ACT = 0)
    await wait_until(lambda: time.monotonic() - t_loss > 6.05, 8.0, "the link back")
    commands_at_return = len(r2.ap.commands_received)
    setpoints_at_return = r2.ap.setpoints_received
    await asyncio.sleep(4.0)                               # MAVSDK's retries and the runner's ticks
    # MAVSDK's own requests on reconnection (REQUEST_MESSAGE 512, SET_MESSAGE_INTERVAL 511,
    # capabilities 520) change nothing the vehicle does; every other command (mode 176, arm 400,
    # land 21, takeoff 22, ...) would
    late = [c for c in list(r2.ap.commands_received)[commands_at_return:] if c not in MESSAGE_REQUESTS]
    assert late == [], f"commands delivered after the link returned: {late}"
    assert r2.ap.setpoints_received == setpoints_at_return
    assert r2.ap.mode == "POSCTL"                          # the failsafe's mode stands
    assert r2.runner.state.value == "aborted"
    assert rigs[1].ap.mode == "HOLD"                        # the peer held


@pytest.mark.parametrize("when", ["transit", "executing"])
async def test_after_an_rc_switch_no_setpoint_arrives_more_than_one_heartbeat_later(strict_duo, when):
    """Within MAVSDK's 3 s grace after offboard.start() (transit) and later (executing)."""
    rigs, glink, signer, plan = strict_duo
    await fly_to_ready(rigs, glink, signer, plan)
    r1 = rigs[1]
    if when == "transit":
        await prepare_both(rigs, glink, signer, plan)
        try:
            await wait_mode(r1.ap, "OFFBOARD", 10.0)
        except AssertionError as exc:
            raise AssertionError(f"{exc}; robot 1 is {r1.runner.state.value}: {r1.runner.reason}") from None
        await asyncio.sleep(0.5)                           # 0.5 s into offboard: MAVSDK ignores mode heartbeats
    else:
        await ground.start(glink, signer, lead_s=0.6, timeout=25.0, confirm_timeout=3.0)
        await asyncio.sleep(1.0)
    t_switch = time.monotonic()
    r1.ap.rc_mode_switch("POSCTL")
    await asyncio.sleep(4.5)
    last = r1.ap.last_setpoint_time
    assert r1.ap.mode == "POSCTL" and r1.runner.state.value == "passive"
    assert last - t_switch < 1.0, f"setpoints kept arriving {last - t_switch:.2f} s after the RC switch"
    assert "pilot or failsafe" in r1.runner.reason


async def test_offboard_refused_until_prepares_time_is_up_reports_px4s_reason(mock_vehicle_factory, link_net,
                                                                              tmp_path):
    """An autopilot whose offboard signal never matures (here: a 30 s warm-up) answers every request
    TEMPORARILY_REJECTED with PX4's text: the runner retries within offboard_timeout, then aborts
    naming that text, and never commands a mode (the pilot still flies it)."""
    from mission.sim import px4

    plan = short_plan()
    params = px4.Px4Params(offboard_warmup_s=30.0)
    rigs = {r: make_robot(r, plan, mock_vehicle_factory, link_net, tmp_path, px4_params=params,
                          limits={"min_separation": MIN_SEPARATION}) for r in (1, 2)}
    async with running_pair(rigs, link_net) as (glink, signer):
        await fly_to_ready(rigs, glink, signer, plan)
        n0 = {r: len(rig.ap.commands_received) for r, rig in rigs.items()}
        await prepare_both(rigs, glink, signer, plan)
        await wait_until(lambda: all(r.runner.state.value == "aborted" for r in rigs.values()), 10.0,
                         "both aborted")
        for r, rig in rigs.items():
            assert "no offboard signal" in rig.runner.reason, rig.runner.reason
            sent = [c for c in list(rig.ap.commands_received)[n0[r]:] if c not in MESSAGE_REQUESTS]
            assert 3 <= sent.count(176) <= 8 and set(sent) == {176}, sent   # retried, nothing else
            assert rig.ap.mode == "POSCTL"
