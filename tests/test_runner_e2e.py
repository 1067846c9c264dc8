"""Two runners fly a plan end to end: real MAVSDK, two mock PX4 autopilots with different EKF
origins, real Zenoh on loopback, and the ground's push and start (mission.ground) in the same loop.

References are independent of the runner: the plan file's own arrays (robot positions, hook, a, d)
and the mocks' TRUE positions converted to the world frame with pymap3d-backed transforms of each
mock's home; the start times come from the flight logs (mcap reader)."""
import asyncio

import numpy as np
import pytest

from mission import ground
from mission.flightlog import read_records
from mission.link.session import Link
from tests.runner_e2e_rig import Track, fly_to_ready, make_robot, sample_truth, short_plan, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(90), pytest.mark.usefixtures("no_python_thread_leak")]




@pytest.fixture
def plan():
    return short_plan()


async def test_two_robots_fly_the_plan_open_loop(plan, mock_vehicle_factory, link_net, tmp_path, capsys):
    rigs = {r: make_robot(r, plan, mock_vehicle_factory, link_net, tmp_path) for r in (1, 2)}
    signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
    track = Track()
    sampler = None
    async with Link(link_net.settings("ground"), "ground") as glink:
        for rig in rigs.values():
            rig.start(connect_timeout=20.0)
        try:
            pushed = await fly_to_ready(rigs, glink, signer, plan)
            assert pushed.digest == plan.digest()
            sampler = asyncio.create_task(sample_truth(rigs, track))
            t0 = await ground.start(glink, signer, lead_s=1.0, timeout=20.0, confirm_timeout=3.0)
            await wait_until(lambda: all(r.runner.state.value == "finished" for r in rigs.values()),
                             plan.duration + 5.0, "both robots finished")
            await asyncio.sleep(0.3)
        finally:
            if sampler is not None:
                sampler.cancel()
                await asyncio.gather(sampler, return_exceptions=True)
            summaries = {r: await rig.finish() for r, rig in rigs.items()}

    # -- both held the plan's digest and ended holding (a clean stop from finished = HOLD)
    for r, s in summaries.items():
        assert s.plan_digest == plan.digest()
        assert rigs[r].ap.mode == "HOLD", f"robot{r} left in {rigs[r].ap.mode}"

    # -- tracking: true position vs the plan's own samples, during the plan
    t, p = track.arrays()
    during = (t >= t0 + 1.0) & (t <= t0 + plan.duration)     # after the first second (feed-forward start)
    assert during.sum() > 0.8 * (plan.duration - 1.0) / 0.02 * 0.5
    tau = t[during] - t0
    report = []
    for r in (1, 2):
        ref = np.array([plan.robot(r).sample(x)[0] for x in tau])
        err = np.linalg.norm(p[r][during] - ref, axis=1)
        rms, mx = float(np.sqrt(np.mean(err ** 2))), float(err.max())
        report.append(f"robot{r}: tracking RMS {rms * 100:.1f} cm, max {mx * 100:.1f} cm at plan time "
                      f"{tau[int(np.argmax(err))]:.2f} s")
        assert rms < 0.10 and mx < 0.25, report[-1]

    # -- the midpoint of the attachment points follows the hook: horizontally p_hook, vertically
    #    p_hook + sag with sag = a d²/4 (plan arrays, not the robot trajectories)
    z_att = plan.attach_offset
    mid = 0.5 * (p[1][during] + p[2][during]) - np.array([0, 0, z_att])
    hook = np.array([[np.interp(x, plan.t, plan.hook[:, k]) for k in range(3)] for x in tau])
    sag = np.interp(tau, plan.t, plan.a * plan.d ** 2 / 4)
    horiz = np.linalg.norm(mid[:, :2] - hook[:, :2], axis=1)
    vert = mid[:, 2] - (hook[:, 2] + sag)
    report.append(f"midpoint vs hook: horizontal RMS {np.sqrt(np.mean(horiz ** 2)) * 100:.1f} cm "
                  f"max {horiz.max() * 100:.1f} cm; vertical (vs hook + sag) RMS {np.sqrt(np.mean(vert ** 2)) * 100:.1f} cm")
    assert np.sqrt(np.mean(horiz ** 2)) < 0.10 and horiz.max() < 0.25, report[-1]
    assert np.sqrt(np.mean(vert ** 2)) < 0.10, report[-1]

    # -- the robots start within one setpoint period of each other (flight logs: the tick that
    #    entered "executing", wall clock)
    starts = {}
    for r, s in summaries.items():
        rec = [(tt, d) for topic, tt, d in read_records(s.log_path) if topic == "state" and d["state"] == "executing"]
        assert len(rec) == 1
        starts[r] = rec[0][0]
        assert 0.0 <= starts[r] - t0 < 0.02 + 0.005
    report.append(f"start times after t0: robot1 {(starts[1] - t0) * 1e3:.1f} ms, robot2 {(starts[2] - t0) * 1e3:.1f} ms")
    assert abs(starts[1] - starts[2]) < 1.0 / 50
    # -- the loop kept its period
    for r, s in summaries.items():
        report.append(f"robot{r} loop lateness p50 {s.jitter['p50_ms']:.2f} ms p99 {s.jitter['p99_ms']:.2f} ms "
                      f"max {s.jitter['max_ms']:.2f} ms over {s.ticks} ticks")
    with capsys.disabled():
        print("\n  " + "\n  ".join(report))
