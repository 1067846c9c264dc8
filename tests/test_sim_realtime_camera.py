"""Robot 1's simulated perception (mission.sim.camera_feed) fed by truth messages over real Zenoh,
and the world process's pure coupling (mission.sim.world_process.CoupledWorld)."""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
import zenoh
from scipy.integrate import quad
from scipy.optimize import brentq

from mission.link.settings import LinkSettings
from mission.sim.camera_feed import SimPerception, TruthCameraSource, TruthFollower
from mission.sim.settings import CameraSettings, parse_simulation
from mission.sim.world_process import CoupledWorld, VehicleTruth, encode_truth, truth_key
from perception.settings import PerceptionSettings

L, M_ROPE, Z_ATT = 2.8, 0.25, 0.12
PREFIX = "camtest"


def _parabola_a(D: float) -> float:
    """a of the parabola z = a y² through two level points D apart whose arc length is L (quadrature)."""
    def length(a):
        return quad(lambda y: math.sqrt(1 + (2 * a * y) ** 2), -D / 2, D / 2)[0]
    return brentq(lambda a: length(a) - L, 1e-9, 100.0)


def _vehicle(p, yaw=0.0) -> VehicleTruth:
    return VehicleTruth(np.asarray(p, float), np.zeros(3), yaw, 0.0, np.array([0.0, 0.0, 1.0]), "OFFBOARD", True)


def _world(sim) -> CoupledWorld:
    return CoupledWorld(sim, np.array([10.0, 10.0, 0.0]), L, M_ROPE, 0.3, Z_ATT, np.random.default_rng(0))


@pytest.fixture
def truth_pub():
    """A Zenoh session listening on a free loopback port that publishes truth messages."""
    from mission.ports import free_ports

    port = free_ports(1)[0]
    settings = LinkSettings(prefix=PREFIX, listen=(f"tcp/127.0.0.1:{port}",), open_delay_ms=0)
    session = zenoh.open(settings.to_zenoh_config())
    try:
        yield session, LinkSettings(prefix=PREFIX, connect=(f"tcp/127.0.0.1:{port}",), open_delay_ms=0)
    finally:
        session.close()


def test_rope_forces_carry_the_rope_weight():
    """Static equilibrium of the hanging rope: F1 + F2 = -m g e_z, each pulling down and inwards."""
    w = _world(parse_simulation(None))
    veh = {"robot1": _vehicle([0.0, 0.7, 2.0]), "robot2": _vehicle([0.0, -0.7, 2.0])}
    w.step(0.02, veh)
    np.testing.assert_allclose(w.forces["robot1"] + w.forces["robot2"], [0.0, 0.0, -M_ROPE * 9.81], atol=1e-3)
    assert w.forces["robot1"][1] < 0 < w.forces["robot2"][1]       # towards each other
    np.testing.assert_allclose(w.attachments["robot1"], [0.0, 0.7, 2.0 - Z_ATT])


def test_exact_estimate_from_truth_over_zenoh(truth_pub):
    session, follower_link = truth_pub
    sim = parse_simulation({"camera": {"enabled": False, "estimate_noise": {"a": 0.0, "b": 0.0, "psi": 0.0}},
                            "gps": {"robot1": {"noise_std": 0.0}, "robot2": {"noise_std": 0.0}}})
    w = _world(sim)
    D = 1.6
    # A1 - A2 along +x: the tool's y axis is north, so the yaw ψ (x_T = y_T rotated by -90°) is -π/2.
    veh = {"robot1": _vehicle([1.0 + D / 2, 3.0, 2.0]), "robot2": _vehicle([1.0 - D / 2, 3.0, 2.0])}
    w.step(0.02, veh)
    perception = SimPerception(follower_link.to_zenoh_config(), PREFIX, sim, PerceptionSettings(), L, M_ROPE, Z_ATT)
    perception.start()
    try:
        pub = session.declare_publisher(truth_key(PREFIX))
        deadline = time.monotonic() + 10.0
        got = None
        while got is None and time.monotonic() < deadline:
            stamp = time.time()
            pub.put(encode_truth(stamp, veh, w, None))
            time.sleep(0.05)
            got = perception.latest()
        assert got is not None, "no estimate from the truth within 10 s"
        est = got
        assert est.ok and abs(est.t - time.time()) < 5.0             # wall clock, the servo's clock
        a = _parabola_a(D)
        assert est.a == pytest.approx(a, rel=1e-4)
        assert est.b == pytest.approx(a * D, rel=1e-4)               # frame P: b = +a·d
        assert est.psi == pytest.approx(-math.pi / 2, abs=1e-9)
    finally:
        perception.close()
    assert perception.follower is None


def test_camera_frames_see_the_truth_and_carry_the_believed_poses(truth_pub):
    session, follower_link = truth_pub
    sim = parse_simulation({"camera": {"width": 160, "height": 120},
                            "gps": {"robot1": {"kind": "gps", "bias": [0.4, -0.3, 0.1]},
                                    "robot2": {"kind": "gps", "bias": [-0.2, 0.5, 0.0]}}})
    w = _world(sim)
    veh = {"robot1": _vehicle([0.0, 0.75, 2.0]), "robot2": _vehicle([0.0, -0.75, 2.0])}
    w.step(0.02, veh)
    follower = TruthFollower(follower_link.to_zenoh_config(), PREFIX)
    try:
        pub = session.declare_publisher(truth_key(PREFIX))
        deadline = time.monotonic() + 10.0
        while follower.latest()[0] is None and time.monotonic() < deadline:
            pub.put(encode_truth(time.time(), veh, w, None))
            time.sleep(0.05)
        truth = follower.latest()[0]
        assert truth is not None
        ps = PerceptionSettings()
        from mission.sim.camera_feed import camera_perception_settings
        ps = camera_perception_settings(ps, sim, L)
        src = TruthCameraSource(follower, ps, sim, L, M_ROPE, Z_ATT, np.random.default_rng(1))
        frame = src.render(truth)
        believed1 = veh["robot1"].position + w.gps_error["robot1"]
        believed2 = veh["robot2"].position + w.gps_error["robot2"]
        np.testing.assert_allclose(frame.a1, believed1 - [0, 0, Z_ATT], atol=1e-9)
        np.testing.assert_allclose(frame.a2, believed2 - [0, 0, Z_ATT], atol=1e-9)
        np.testing.assert_allclose(frame.T_world_camera, src.camera.camera_pose(believed1, 0.0), atol=1e-9)
        assert frame.rgb.shape == (120, 160, 3)
        # The picture is of the TRUE scene: identical to a render from the true pose with the same noise.
        ref = src.camera.render(src.camera.camera_pose(veh["robot1"].position, 0.0), w.attachments["robot1"],
                                w.attachments["robot2"], L, M_ROPE, litter=[w.litter.state.position],
                                background="water", t=truth["t"], rng=np.random.default_rng(1))
        src.rng = np.random.default_rng(1)
        again = src.render(truth)
        np.testing.assert_array_equal(again.rgb, ref.rgb)
        rgb = again.rgb.astype(int)
        red = (rgb[..., 0] > 90) & (rgb[..., 0] > 2 * rgb[..., 1])
        assert red.sum() > 30                                          # the rope is in view
        dropping = TruthCameraSource(follower, ps, dataclasses.replace(sim, camera=CameraSettings(frame_drop=1.0)),
                                     L, M_ROPE, Z_ATT, np.random.default_rng(2))
        assert all(dropping.render(truth) is None for _ in range(5))
    finally:
        follower.close()


def test_camera_perception_estimates_the_true_rope_through_the_runner_worker(truth_pub):
    """Camera on: frames rendered from the truth, the runner's PerceptionWorker and the filtered
    pipeline give an estimate of the TRUE rope (scored against perception's own reference fit of
    the catenary, `true_shape`)."""
    from perception.sources.synthetic import true_shape

    session, follower_link = truth_pub
    sim = parse_simulation({"camera": {"width": 160, "height": 120}, "camera_rate_hz": 10})
    w = _world(sim)
    veh = {"robot1": _vehicle([0.0, 0.75, 2.0]), "robot2": _vehicle([0.0, -0.75, 2.0])}
    w.step(0.02, veh)
    perception = SimPerception(follower_link.to_zenoh_config(), PREFIX, sim, PerceptionSettings(), L, M_ROPE, Z_ATT)
    perception.start()
    try:
        pub = session.declare_publisher(truth_key(PREFIX))
        deadline = time.monotonic() + 20.0
        est = None
        while time.monotonic() < deadline:
            pub.put(encode_truth(time.time(), veh, w, None))
            time.sleep(0.05)
            est = perception.latest()
            if est is not None and est.ok and not est.endpoints_only:
                break
        assert est is not None and est.ok and not est.endpoints_only, est
        ref = true_shape(w.attachments["robot1"], w.attachments["robot2"], L, M_ROPE)
        assert est.a == pytest.approx(ref["a"], rel=0.2)
        assert abs(est.psi - ref["psi"]) < math.radians(5.0)
    finally:
        perception.close()
