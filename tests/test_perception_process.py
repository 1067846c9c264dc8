"""Robot 1's estimator in a child process (mission.runner_perception.PerceptionProcess): the same
estimates as the thread worker on the same recorded frames, a bad frame survived, no child left
behind (closed, or its parent SIGKILLed), and a runner with ``camera.worker: process`` estimating
the rope it flies with."""
import dataclasses
import functools
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from mission.runner_perception import PerceptionProcess, PerceptionWorker, Scene, SceneSlot, recorded_source
from perception.settings import PerceptionSettings
from perception.sources.recorded import write_npz
from perception.sources.synthetic import SyntheticCamera, attachments_for, robot1_position

pytestmark = pytest.mark.slow  # real processes / MAVSDK / Zenoh sessions / flights

L = 2.8
W, H = 320, 240
ROOT = Path(__file__).resolve().parent.parent


def small_settings() -> PerceptionSettings:
    s = PerceptionSettings()
    f = s.synthetic.fx * W / s.synthetic.width
    return s.replace(synthetic=dataclasses.replace(s.synthetic, width=W, height=H, fx=f, fy=f, cx=W / 2, cy=H / 2))


def record(path: Path, n: int = 4) -> list:
    """n frames of ropes at different yaws and sags (so each frame's estimate is its own)."""
    cam = SyntheticCamera(small_settings())
    frames = []
    for k in range(n):
        yaw = 0.1 + 0.15 * k
        a1, a2 = attachments_for([0.3 * k, 0.0, 0.1], 1.3 + 0.1 * k, yaw, L)
        frames.append(cam.render(cam.camera_pose(robot1_position(a1), yaw), a1, a2, L, background="grass",
                                 t=k / 30, rng=k))
    write_npz(path, frames, L, compress=False)
    return frames


def gone(pid: int, timeout: float = 5.0) -> bool:
    """The process `pid` no longer exists (reaped, or a zombie of a dead parent collected)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().split(")")[-1].split()[0] == "Z":
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.02)
    return False


def wait_for(pred, timeout: float):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.02)
    return pred()


def test_process_and_thread_workers_estimate_the_same_on_recorded_frames(tmp_path):
    path = tmp_path / "rec.npz"
    record(path, 4)
    settings = small_settings()
    factory = functools.partial(recorded_source, path=str(path), loop=False)
    proc = PerceptionProcess(factory, settings, rate_hz=60.0)
    proc.start()
    pid = proc.pid
    read, close = factory(settings, lambda: None)
    thread = PerceptionWorker(read, settings, rate_hz=60.0, on_close=close)
    thread.start()
    try:
        assert wait_for(lambda: proc.latest() is not None and proc.frames == 4, 30), (proc.frames, proc.fatal)
        assert wait_for(lambda: thread.frames == 4, 30)
        assert proc.latest().t > time.time() - 60     # re-stamped with the wall clock when grabbed
        p_raw, t_raw = proc.latest_raw(), thread.latest_raw()
        assert p_raw.ok and t_raw.ok and not p_raw.endpoints_only
        for k in ("a", "b", "c", "psi", "roll", "n_points", "length"):
            assert getattr(p_raw, k) == pytest.approx(getattr(t_raw, k), rel=1e-9, abs=1e-12), k
        # ... and it is the last frame's rope: its yaw, seen from its camera
        yaw_last = 0.1 + 0.15 * 3
        assert p_raw.psi == pytest.approx(yaw_last, abs=np.radians(2.0))
        assert proc.latest().ok and proc.errors == 0
        assert len(proc.process_ms) >= 1
        # the loop preempts the estimator at once: it runs under SCHED_IDLE, nice 10
        assert os.sched_getscheduler(pid) == os.SCHED_IDLE
        assert os.getpriority(os.PRIO_PROCESS, pid) == os.getpriority(os.PRIO_PROCESS, 0) + 10
    finally:
        proc.close()
        thread.close()
    assert gone(pid), "the estimator process is still there after close()"
    assert not proc.alive


def bad_then_good_source(settings, scene, path):
    """A source whose 1st frame is junk, 2nd raises, 3rd has a NaN pose, then good frames."""
    from perception.sources.recorded import RecordedSource

    good = list(RecordedSource(path))
    state = {"k": 0}

    def read():
        state["k"] += 1
        k = state["k"]
        if k == 1:
            return "not a frame"
        if k == 2:
            raise OSError("USB hiccup")
        if k == 3:
            return dataclasses.replace(good[0], a1=np.array([np.nan, 0.0, 1.0]))
        return good[k % len(good)]
    return read, None


def test_process_worker_survives_bad_frames_and_a_failing_read(tmp_path):
    path = tmp_path / "rec.npz"
    record(path, 2)
    proc = PerceptionProcess(functools.partial(bad_then_good_source, path=str(path)), small_settings(), rate_hz=60.0)
    proc.start()
    pid = proc.pid
    try:
        assert wait_for(lambda: (proc.latest() is not None and proc.latest().ok), 30), (proc.frames, proc.fatal)
        assert proc.alive
        assert proc.errors == 2                 # the junk object and the raising read
        assert proc.frames >= 2                 # the NaN-pose frame (ok=False) and a good one
    finally:
        proc.close()
    assert gone(pid)


def failing_source(settings, scene):
    raise RuntimeError("no camera on this port")


def test_a_source_that_cannot_open_is_reported_and_the_child_ends():
    proc = PerceptionProcess(failing_source, small_settings())
    proc.start()
    pid = proc.pid
    try:
        assert wait_for(lambda: (proc.latest(), proc.fatal)[1], 30) is not None
        assert "no camera on this port" in proc.fatal
        assert gone(pid, 10)
        assert proc.latest() is None
    finally:
        proc.close()


def test_with_open_timeout_start_waits_for_the_source_and_a_failure_is_an_input_error(tmp_path):
    """The runner's RealSense case: a camera that cannot be opened stops the runner at start-up
    (InputError naming camera.source), the child is gone; a good source is opened before start() returns."""
    from planner.validate import InputError

    proc = PerceptionProcess(failing_source, small_settings(), open_timeout=30.0, config_source="robot1.yaml")
    with pytest.raises(InputError, match=r"robot1.yaml.*camera\.source.*no camera on this port"):
        proc.start()
    assert proc.pid is None and not proc.alive
    path = tmp_path / "rec.npz"
    record(path, 1)
    ok = PerceptionProcess(functools.partial(recorded_source, path=str(path), loop=True), small_settings(),
                           open_timeout=30.0)
    ok.start()
    pid = ok.pid
    try:
        assert ok.opened and ok.alive
    finally:
        ok.close()
    assert gone(pid)


def test_the_child_dies_with_its_parent_killed_by_sigkill(tmp_path):
    """A runner killed hard (SIGKILL: no close()) leaves no estimator behind."""
    path = tmp_path / "rec.npz"
    record(path, 1)
    script = textwrap.dedent(f"""
        import functools, sys, time
        from mission.runner_perception import PerceptionProcess, recorded_source
        from tests.test_perception_process import small_settings
        if __name__ == "__main__":
            p = PerceptionProcess(functools.partial(recorded_source, path={str(path)!r}, loop=True), small_settings())
            p.start()
            print(p.pid, flush=True)
            time.sleep(120)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        child = int(parent.stdout.readline())
        assert not gone(child, 0.5)              # it runs ...
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        assert gone(child, 10), "the estimator process outlived its SIGKILLed parent"   # ... and dies with it
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        parent.stdout.close()


def test_scene_slot_carries_the_runners_scene_to_another_process_reader():
    import multiprocessing

    slot = SceneSlot(multiprocessing.get_context("spawn"))
    assert slot.read() is None
    s = Scene(12.5, np.array([1.0, -2.0, 3.0]), 0.7, None, 0.12)
    assert slot.write(s)
    got = slot.read()
    assert got.t == 12.5 and got.yaw1 == 0.7 and got.p2 is None and got.z_att == 0.12
    np.testing.assert_array_equal(got.p1, s.p1)
    s2 = Scene(13.0, np.array([0.0, 0.0, 2.0]), -0.1, np.array([2.5, 0.3, 2.1]), 0.1)
    slot.write(s2)
    np.testing.assert_array_equal(slot.read().p2, s2.p2)
    # the loop never waits: with the lock held elsewhere, the write is skipped
    slot.lock.acquire()
    try:
        assert not slot.write(s)
    finally:
        slot.lock.release()
    assert slot.read().t == 13.0


async def test_runner_with_the_process_worker_estimates_the_rope_it_flies_with(mock_vehicle_factory, link_net,
                                                                              tmp_path):
    """`camera: {source: synthetic}` (worker: process by default): the child renders the rope
    between the attachments of the Scene the runner hands it through `latest()`, and the runner logs
    the estimates; the child is gone after the run."""
    from mission import ground
    from mission.flightlog import read_records
    from mission.link.session import Link
    from mission.servo_model import shape_from_attachments
    from tests.runner_e2e_rig import fly_to_ready, make_robot, prepare_both, short_plan, wait_until

    plan = short_plan()
    perception = {"synthetic": {"width": W, "height": H, "fx": 615.0 * W / 640, "fy": 615.0 * W / 640,
                                "cx": W / 2, "cy": H / 2}}
    rigs = {1: make_robot(1, plan, mock_vehicle_factory, link_net, tmp_path, role="leader",
                          camera={"source": "synthetic"}, perception=perception, servo={"enabled": False}),
            2: make_robot(2, plan, mock_vehicle_factory, link_net, tmp_path)}
    assert rigs[1].cfg.camera.worker == "process"
    signer = ground.GroundSigner.from_settings(link_net.settings("ground"))
    async with Link(link_net.settings("ground"), "ground") as glink:
        for rig in rigs.values():
            rig.start(connect_timeout=20.0)
        try:
            await fly_to_ready(rigs, glink, signer, plan)
            await prepare_both(rigs, glink, signer, plan)      # to the plan's start: the camera faces the rope
            await wait_until(lambda: all(r.runner.state.value == "ready" for r in rigs.values()), 20.0,
                             "both robots ready at the plan's start")
            r1 = rigs[1].runner
            worker = r1._perception
            assert isinstance(worker, PerceptionProcess) and worker.alive
            pid = worker.pid

            def good():
                e = r1._perception.latest()
                return e is not None and e.ok and not e.endpoints_only and r1.scene is not None \
                    and r1.scene.t - e.t < 0.5
            try:
                await wait_until(good, 15.0, "a rope estimate from the child")
            except AssertionError:
                raise AssertionError(f"{r1._perception.latest()} scene {r1.scene} frames {worker.frames} errors {worker.errors}") from None
            est, scene = worker.latest(), r1.scene
            dz = np.array([0.0, 0.0, scene.z_att])
            a, b, psi = shape_from_attachments(scene.p1 - dz, scene.p2 - dz, L)
            assert est.psi == pytest.approx(psi, abs=np.radians(3.0))
            assert est.b == pytest.approx(b, abs=0.25 * abs(b) + 0.05)
            assert est.a == pytest.approx(a, abs=0.25 * abs(a) + 0.05)
        finally:
            for rig in rigs.values():       # both at once (robot 2 stopping on its own after robot 1's
                rig.stop.set()              # abort sometimes takes more than finish()'s 8 s: not ours)
            summaries = {r: await rig.finish() for r, rig in rigs.items()}
            for rig in rigs.values():
                rig.ap.stop()
    assert gone(pid), "the runner left its estimator process behind"
    logged = [d for topic, _, d in read_records(summaries[1].log_path) if topic == "estimate"]
    assert len(logged) > 5 and any(d["ok"] for d in logged)


def test_camera_worker_key_is_validated_and_defaults_to_process(tmp_path):
    import yaml

    from mission.config import RobotConfig
    from planner.validate import InputError

    src = ROOT / "config" / "robot1-sim.yaml"
    d = yaml.safe_load(src.read_text())
    d["link"]["key_file"] = str(tmp_path / "link.key")
    d["camera"].pop("worker", None)
    path = tmp_path / "robot1.yaml"
    path.write_text(yaml.safe_dump(d))
    assert RobotConfig.load(path).camera.worker == "process"
    d["camera"]["worker"] = "thread"
    path.write_text(yaml.safe_dump(d))
    assert RobotConfig.load(path).camera.worker == "thread"
    d["camera"]["worker"] = "fork"
    path.write_text(yaml.safe_dump(d))
    with pytest.raises(InputError, match=r"camera\.worker.*'process', 'thread'.*'fork'"):
        RobotConfig.load(path)


def test_simulated_truth_camera_in_the_child_estimates_the_true_rope():
    """The real-time simulation's camera with ``worker="process"``: the child subscribes to the
    world's truth itself, renders and estimates; scored against perception's reference fit of the
    true catenary (as tests/test_sim_realtime_camera.py scores the thread worker)."""
    import math

    import zenoh

    from mission.link.settings import LinkSettings
    from mission.sim.camera_feed import SimPerception
    from mission.sim.settings import parse_simulation
    from mission.sim.world_process import encode_truth, truth_key
    from perception.sources.synthetic import true_shape
    from mission.ports import free_ports
    from tests.test_sim_realtime_camera import L as L_SIM, M_ROPE, PREFIX, Z_ATT, _vehicle, _world

    port = free_ports(1)[0]
    session = zenoh.open(LinkSettings(prefix=PREFIX, listen=(f"tcp/127.0.0.1:{port}",), open_delay_ms=0)
                         .to_zenoh_config())
    follower = LinkSettings(prefix=PREFIX, connect=(f"tcp/127.0.0.1:{port}",), open_delay_ms=0)
    sim = parse_simulation({"camera": {"width": 160, "height": 120}, "camera_rate_hz": 10})
    w = _world(sim)
    veh = {"robot1": _vehicle([0.0, 0.75, 2.0]), "robot2": _vehicle([0.0, -0.75, 2.0])}
    w.step(0.02, veh)
    perception = SimPerception(follower.to_zenoh_config(), PREFIX, sim, PerceptionSettings(), L_SIM, M_ROPE, Z_ATT,
                               worker="process")
    perception.start()
    pid = perception._worker.pid
    try:
        pub = session.declare_publisher(truth_key(PREFIX))
        est = wait_for(lambda: (pub.put(encode_truth(time.time(), veh, w, None)),
                                (e := perception.latest()) is not None and e.ok and not e.endpoints_only and e)[1],
                       30.0)
        assert est, perception.latest()
        ref = true_shape(w.attachments["robot1"], w.attachments["robot2"], L_SIM, M_ROPE)
        assert est.a == pytest.approx(ref["a"], rel=0.2)
        assert abs(est.psi - ref["psi"]) < math.radians(5.0)
    finally:
        perception.close()
        session.close()
    assert gone(pid)
