"""Robot 1's litter in the runner (mission.runner_perception): the camera worker (the real thread worker:
rendered frames -> the rope estimator -> the litter detector) feeds `LitterTracking`, which tracks the
drifting piece from the plan's prior and hands its tracks to the link and the flight log."""
from __future__ import annotations

import dataclasses
import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

from mission.flightlog import FlightLog, read_records
from mission.link.messages import LitterTracks
from mission.litter_tracker import LitterTrackerSettings
from mission.runner_perception import LitterTracking, PerceptionWorker
from perception.settings import PerceptionSettings
from perception.sources.synthetic import SyntheticCamera, attachments_for, robot1_position

PSI = 0.3
HOOK = np.array([1.0, 2.0, 0.08])
X_T = np.array([math.cos(PSI), math.sin(PSI)])
DRIFT = 0.25 * X_T                      # m/s: the current carries the piece across under the rope


def small_settings() -> PerceptionSettings:
    ps = PerceptionSettings()
    syn = dataclasses.replace(ps.synthetic, width=320, height=240, fx=307.5, fy=307.5, cx=160.0, cy=120.0)
    return ps.replace(synthetic=syn)


def test_the_runner_tracks_the_drifting_piece_from_the_plans_prior_and_publishes_and_logs_it(tmp_path, capsys):
    ps = small_settings()
    cam = SyntheticCamera(ps)
    a1, a2 = attachments_for(HOOK, 1.5, PSI, 2.8)
    T = cam.camera_pose(robot1_position(a1), PSI)
    t_start = time.time()
    start_xy = HOOK[:2] - 0.3 * X_T
    # the camera's clock: 1/15 s per frame, whatever this (shared, loaded) machine takes to render one;
    # the worker stamps each frame with it, as it stamps the field's with the wall clock
    clock = {"k": 0}

    def camera_clock() -> float:
        return t_start + clock["k"] / 15.0

    def truth(t: float) -> np.ndarray:
        return start_xy + DRIFT * (t - t_start)

    rng = np.random.default_rng(0)

    def read_frame():
        t = camera_clock()
        clock["k"] += 1
        return cam.render(T, a1, a2, 2.8, litter=[np.array([*truth(t), 0.0])], rng=rng, t=t - t_start)

    worker = PerceptionWorker(read_frame, ps, rate_hz=15.0, wall_clock=camera_clock)
    # the plan's prior: 0.6 m off, stated with 1 m uncertainty
    plan = SimpleNamespace(litter_priors=[{"xy": list(start_xy + (0.4, -0.45)), "sigma": 1.0}])
    tracking = LitterTracking(LitterTrackerSettings(), period=0.2)
    sent: list[LitterTracks] = []
    with FlightLog(tmp_path, prefix="robot1") as flog:
        worker.start()
        try:
            deadline = time.time() + 30.0               # (a loaded machine renders slowly)
            while tracking.frames < 30 and time.time() < deadline:
                now = camera_clock()
                tracks = tracking.step(now, worker, plan, t_start, sent.append, flog.log)
                time.sleep(0.02)                        # the runner's 50 Hz loop
        finally:
            worker.close()
        path = flog.path
    # (a piece away from the rope: seen on the frames the detector searches the whole image, every 3rd)
    assert tracking.frames >= 30 and tracking.detections >= 0.3 * tracking.frames
    (tr,) = [tr for tr in tracks if tr.confirmed]
    assert tr.prior and tr.id == 1
    err = float(np.linalg.norm(tr.xy - truth(tr.t)))
    assert err < 0.05, err
    assert np.linalg.norm(tr.v - DRIFT) < 0.12, tr.v
    # on the link, at its period; in the flight log, the tracks and the detections
    assert len(sent) >= 8 and all(isinstance(m, LitterTracks) for m in sent)
    assert min(b.t - a.t for a, b in zip(sent, sent[1:])) >= 0.2 - 1e-6      # at most every period
    assert sent[-1].tracks[0]["id"] == 1 and tracking.frames - 6 <= sent[-1].frames <= tracking.frames
    records = list(read_records(path))
    topics = {topic for topic, _, _ in records}
    assert {"litter", "litter_tracks"} <= topics
    dets = [r for topic, _, r in records if topic == "litter"]
    assert all(len(r["detections"]) == 1 and r["detections"][0]["method"] == "depth" for r in dets), \
        [(d["xy"], d["z"], d["method"], d["pixels"], d["box"]) for r in dets for d in r["detections"] if len(r["detections"]) != 1 or d["method"] != "depth"]
    assert max(r["ms"] for r in dets) < 50.0
    # `mission log` says what was seen and where the tracks ended
    from mission.cli import main

    assert main(["log", str(path)]) == 0
    (line,) = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip().startswith("litter")]
    assert f"{tracking.detections} detections in {len(dets)} frames" in line and "tracks at the end: 1 at (" in line


def test_a_plan_with_other_priors_starts_the_tracks_again_an_amendment_keeping_them_does_not():
    tracking = LitterTracking(LitterTrackerSettings())
    idle = SimpleNamespace(litter_frames=lambda: [])
    p1 = SimpleNamespace(litter_priors=[{"xy": [0.0, 0.0], "sigma": 0.5}])
    tracking.step(10.0, idle, p1, 10.0)
    first = tracking.tracker
    tracking.step(10.5, idle, SimpleNamespace(litter_priors=[{"xy": [0.0, 0.0], "sigma": 0.5}]), 10.0)
    assert tracking.tracker is first                         # same priors (an amended plan): same tracks
    (tr,) = tracking.step(11.0, idle, SimpleNamespace(litter_priors=[{"xy": [5.0, 1.0], "sigma": 0.0}]), 11.0)
    assert tracking.tracker is not first and np.allclose(tr.xy, (5.0, 1.0))
    assert math.isclose(tr.sigma_xy, LitterTracking.MIN_PRIOR_SIGMA)   # a σ of 0 is taken as the floor
    assert tracking.step(12.0, idle, None, None) == []       # no plan: no priors, nothing tracked


@pytest.mark.slow
@pytest.mark.parametrize("worker", ["thread", "process"])
def test_the_real_time_simulations_camera_sees_the_worlds_litter_where_it_floats(worker):
    """Robot 1's simulated camera (mission.sim.camera_feed: frames rendered from the world process's
    truth over real Zenoh) hands the runner litter detections of the world's piece, in the world frame."""
    import zenoh

    from mission.link.settings import LinkSettings
    from mission.ports import free_ports
    from mission.sim.camera_feed import SimPerception
    from mission.sim.settings import parse_simulation
    from mission.sim.world_process import CoupledWorld, VehicleTruth, encode_truth, truth_key

    port = free_ports(1)[0]
    prefix = "littercam"
    session = zenoh.open(LinkSettings(prefix=prefix, listen=(f"tcp/127.0.0.1:{port}",), open_delay_ms=0)
                         .to_zenoh_config())
    sim = parse_simulation({"camera": {"width": 320, "height": 240}, "camera_rate_hz": 10})
    world = CoupledWorld(sim, np.array([0.2, -0.8, 0.0]), 2.8, 0.25, 0.3, 0.12, np.random.default_rng(0))
    veh = {r: VehicleTruth(np.array(p, float), np.zeros(3), 0.0, 0.0, np.array([0.0, 0.0, 1.0]), "OFFBOARD", True)
           for r, p in (("robot1", [0.0, 0.75, 2.0]), ("robot2", [0.0, -0.75, 2.0]))}
    world.step(0.02, veh)
    follower = LinkSettings(prefix=prefix, connect=(f"tcp/127.0.0.1:{port}",), open_delay_ms=0)
    perception = SimPerception(follower.to_zenoh_config(), prefix, sim, PerceptionSettings(), 2.8, 0.25, 0.12,
                               worker=worker)
    perception.start()
    seen = []
    try:
        pub = session.declare_publisher(truth_key(prefix))
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and len(seen) < 5:
            pub.put(encode_truth(time.time(), veh, world, None))
            time.sleep(0.05)
            perception.latest()
            seen += [lf for lf in perception.litter_frames() if lf.detections]
    finally:
        perception.close()
        session.close()
    assert len(seen) >= 5
    truth = world.litter.state.position[:2]
    for lf in seen:
        (d,) = lf.detections
        assert np.linalg.norm(d.xy - truth) < 0.05, (d.xy, truth)


def test_the_flight_logs_tracks_show_in_foxglove_as_spheres_with_their_drift(tmp_path):
    """The litter_tracks records become /scene/litter_tracks: a sphere 2σ across on the water per confirmed
    track and the drift it predicts over 2 s (mission.foxglove_scene)."""
    from mission.foxglove_scene import FoxgloveMirror
    from mission.frames import GeoPoint
    from tests.test_foxglove_log import decoded

    tr = {"id": 3, "t": 1.8e9, "xy": [1.0, 2.0], "v": [0.3, 0.0], "cov": [0.01, 0, 0, 0, 0.01, 0, 0, 1e-3, 0, 1e-3],
          "n": 12, "last_seen": 1.8e9, "prior": True, "confirmed": True}
    tentative = dict(tr, id=4, confirmed=False)
    mirror = FoxgloveMirror(1, GeoPoint(47.0, 8.0, 400.0), plan=lambda: None)
    with FlightLog(tmp_path / "robot1.mcap", mirror=mirror) as flog:
        flog.log("litter_tracks", 1.8e9, {"t": 1.8e9, "frames": 12, "tracks": [tr, tentative]})
    (_, _, update), = decoded(tmp_path / "robot1.mcap")["/scene/litter_tracks"]
    ids = [e.id for e in update.entities]
    assert ids == ["litter_track/3", "litter_track/3/drift"]                  # the tentative one not drawn
    sphere = update.entities[0].spheres[0]
    assert (sphere.pose.position.x, sphere.pose.position.y) == (1.0, 2.0) and sphere.size.x == 0.2
    end = update.entities[1].lines[0].points[-1]
    assert (end.x, end.y) == (1.6, 2.0)


def test_the_priors_hold_at_the_plans_start_not_at_the_first_frame_of_the_transit():
    """Held before the start (t0 unknown), the tracker runs from the first frame; once the start is known
    it starts again at t0 with the priors as stated (a minute of transit would have grown them)."""
    tracking = LitterTracking(LitterTrackerSettings())
    idle = SimpleNamespace(litter_frames=lambda: [])
    plan = SimpleNamespace(litter_priors=[{"xy": [1.0, 2.0], "sigma": 0.5}])
    tracking.step(100.0, idle, plan, None)
    (before,) = tracking.step(160.0, idle, plan, None)               # a minute of transit
    assert before.sigma_xy > 10.0
    (at_start,) = tracking.step(161.0, idle, plan, 165.0)            # start accepted: t0 = 165 s
    assert at_start.sigma_xy < 0.6 and np.allclose(at_start.xy, (1.0, 2.0))
    (flying,) = tracking.step(166.0, idle, plan, 165.0)
    assert flying.sigma_xy == pytest.approx(math.hypot(0.5, 0.5), rel=0.05)   # σ² = 0.5² + (1 s · 0.5 m/s)²
