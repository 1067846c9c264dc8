"""Issue 6 end to end: robot 1's runner runs the camera + rope estimator in a worker thread and the
shape servo at the estimate rate; robot 2 applies the corrections it receives over Zenoh.

Robot 2's position estimate is biased by 0.2 m (the mock's estimator offset: PX4 flies the biased
estimate onto the plan, so the true robot sits 0.2 m off). The camera renders the rope (a catenary)
between the TRUE attachment points of the mocks (converted to the world frame with each mock's
own home), seen from robot 1's true pose; the estimator gets A1 from robot 1 and A2 from robot 2's
reported (biased) pose, as on the real robots. The same flight is flown with `servo.enabled` false
and true; the shape error e = ŝ - s_ref (estimated shape minus the plan's servo reference at the
same plan time) is computed in the test from the logged estimates and the plan file.

Issue 6's requirement is on the TRUE rope: the estimator locates A2 from the rope it sees (robot 2's
GPS is only a prior), so the servo brings the true robot-to-robot vector r = p2 - p1 towards the plan.
The test asserts that, and that the estimates follow the true rope (the catenary's shape through the
true attachment points) rather than the biased GPS."""
import asyncio
import dataclasses
import time

import numpy as np
import pytest

from mission import ground
from mission.flightlog import read_records
from mission.link.session import Link
from mission.runner_perception import PerceptionWorker
from perception.settings import PerceptionSettings
from perception.sources.synthetic import SyntheticCamera, true_shape
from tests.runner_e2e_rig import fly_to_ready, make_robot, short_plan

pytestmark = [pytest.mark.slow, pytest.mark.timeout(90), pytest.mark.usefixtures("no_python_thread_leak")]



BIAS_NED = (0.2, 0.0, 0.0)   # robot 2 reads 0.2 m further north than it is: it sits 0.2 m south of the plan
W, H = 320, 240


def camera_settings() -> PerceptionSettings:
    s = PerceptionSettings()
    return s.replace(synthetic=dataclasses.replace(s.synthetic, width=W, height=H, fx=615.0 * W / 640,
                                                   fy=615.0 * W / 640, cx=W / 2, cy=H / 2))


def truth_camera(rigs, z_att: float):
    """read_frame() for the worker: render from the mocks' true states (world frame)."""
    settings = camera_settings()
    cam = SyntheticCamera(settings)
    rng = np.random.default_rng(7)
    dz = np.array([0.0, 0.0, z_att])

    def read():
        scene = rigs[1].runner.scene
        if scene is None or scene.p2 is None:
            return None
        p1, p2 = rigs[1].true_world(), rigs[2].true_world()
        yaw1 = -rigs[1].ap.true_state().yaw                      # NED yaw -> world yaw
        frame = cam.render(cam.camera_pose(p1, yaw1), p1 - dz, p2 - dz, settings.rope_length,
                           background="grass", rng=rng)
        return dataclasses.replace(frame, a2=np.asarray(scene.p2, float) - dz)   # A2 as robot 1 knows it
    return settings, read


async def fly(servo_on: bool, mock_vehicle_factory, link_net, tmp_path):
    plan = short_plan()
    cfg1 = dict(role="leader", camera={"source": "synthetic"},
                perception={"synthetic": {"width": W, "height": H, "fx": 615.0 * W / 640, "fy": 615.0 * W / 640,
                                          "cx": W / 2, "cy": H / 2}},
                servo={"enabled": servo_on, "k_c": 1.0, "k_i": 0.05})
    rigs = {1: make_robot(1, plan, mock_vehicle_factory, link_net, tmp_path, **cfg1),
            2: make_robot(2, plan, mock_vehicle_factory, link_net, tmp_path)}
    rigs[2].ap.gps_glitch(BIAS_NED)
    settings, read = truth_camera(rigs, plan.attach_offset)
    worker = PerceptionWorker(read, settings, rate_hz=15.0)
    signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
    truth = []
    async with Link(link_net.settings("ground"), "ground") as glink:
        rigs[1].start(connect_timeout=20.0, perception=worker)
        rigs[2].start(connect_timeout=20.0)
        try:
            await fly_to_ready(rigs, glink, signer, plan)
            t0 = await ground.start(glink, signer, lead_s=0.6, timeout=20.0, confirm_timeout=3.0)
            while time.time() < t0 + plan.duration:
                truth.append((time.time(), rigs[1].true_world(), rigs[2].true_world()))
                await asyncio.sleep(0.05)
            corrections = rigs[1].runner.counters.corrections_sent
        finally:
            summaries = {r: await rig.finish() for r, rig in rigs.items()}
            for rig in rigs.values():
                rig.ap.stop()        # (the fixture stops it again at teardown: a no-op)
    est = [(t, d) for topic, t, d in read_records(summaries[1].log_path) if topic == "estimate"]
    return plan, t0, est, truth, corrections, summaries, worker


def shape_errors(plan, t0, est, window):
    """e = ŝ - s_ref for the estimates whose plan time lies in `window` (s)."""
    out = []
    for _, d in est:
        tau = d["t"] - t0
        if window[0] <= tau <= window[1] and d["ok"] and not d["endpoints_only"]:
            s_ref = plan.servo_reference.sample(tau)
            out.append([d["a"] - s_ref[0], d["b"] - s_ref[1], d["psi"] - s_ref[2]])
    return np.asarray(out)


async def test_servo_reduces_the_shape_error_under_gps_bias(mock_vehicle_factory, link_net, tmp_path, capsys):
    runs = {}
    for servo_on in (False, True):
        runs[servo_on] = await fly(servo_on, mock_vehicle_factory, link_net, tmp_path / f"servo-{servo_on}")
    report = []
    rms = {}
    dr_mean = {}
    for servo_on, (plan, t0, est, truth, corrections, summaries, worker) in runs.items():
        e = shape_errors(plan, t0, est, (4.0, plan.duration))      # after the servo had time to act
        assert len(e) > 20, f"only {len(e)} usable estimates"
        rms[servo_on] = np.sqrt(np.mean(e ** 2, axis=0))
        r_true = np.array([p2 - p1 for _, p1, p2 in truth])
        r_plan = np.array([plan.robot(2).sample(t - t0)[0] - plan.robot(1).sample(t - t0)[0] for t, _, _ in truth])
        dr = np.linalg.norm(r_true - r_plan, axis=1)[len(truth) // 2:]
        dr_mean[servo_on] = float(dr.mean())
        # the estimate against the true rope's shape (truth camera: the catenary between the true A1, A2)
        z_att = np.array([0.0, 0.0, plan.attach_offset])
        t_truth = np.array([t for t, _, _ in truth])
        est_vs_true = []
        for _, d in est[::8]:
            tau = d["t"] - t0
            if 4.0 <= tau <= plan.duration and d["ok"] and not d["endpoints_only"]:
                _, q1, q2 = truth[int(np.argmin(np.abs(t_truth - d["t"])))]
                ts = true_shape(q1 - z_att, q2 - z_att, plan.rope_length)
                est_vs_true.append(d["a"] / ts["a"] - 1.0)
        est_vs_true = np.abs(est_vs_true)
        assert len(est_vs_true) >= 3 and np.median(est_vs_true) < 0.05, est_vs_true   # sees the true rope
        report.append(f"servo {'on ' if servo_on else 'off'}: shape error RMS a {rms[servo_on][0]:.3f} 1/m, "
                      f"b {rms[servo_on][1]:.3f}, psi {np.degrees(rms[servo_on][2]):.2f} deg; "
                      f"|r_true - r_plan| mean {dr.mean() * 100:.1f} cm; estimated a vs the true rope's "
                      f"{np.median(est_vs_true) * 100:.1f} % median; {len(est)} estimates, "
                      f"estimator {np.median(worker.process_ms):.1f} ms median; corrections sent {corrections}; "
                      f"loop p99 {summaries[1].jitter['p99_ms']:.2f} ms")
        if servo_on:
            assert corrections > 30
            servo = [d for topic, _, d in read_records(summaries[1].log_path) if topic == "servo"]
            assert servo and {"e", "v_rel", "dp1", "dp2"} <= set(servo[-1])
            got = [d for topic, _, d in read_records(summaries[2].log_path) if topic == "correction"]
            applied = np.array([d["applied"] for d in got if d["status"] == "live"])
            assert len(applied) > 0 and np.linalg.norm(applied, axis=1).max() > 0.02   # robot 2 applied them
        else:
            assert corrections == 0
    with capsys.disabled():
        print("\n  " + "\n  ".join(report))
    # the servo brings a and b (the sag and the slope at A1) closer to the plan
    assert rms[True][0] < 0.7 * rms[False][0], report
    assert rms[True][1] < 0.7 * rms[False][1], report
    # ... and with them the TRUE robots: open loop keeps the 0.2 m bias, the servo removes most of it
    assert dr_mean[False] > 0.15, report
    assert dr_mean[True] < 0.6 * dr_mean[False], report
