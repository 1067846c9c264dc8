"""Robot 1's camera in the real-time simulation: frames rendered from the world process's truth.

The world process (`mission.sim.world_process`) publishes the TRUE state on ``{prefix}/sim/truth``.
Here robot 1's runner gets its rope estimates from it, as `mission.runner.Runner`'s injected
``perception`` object (``start()``, ``latest() -> RopeEstimate | None``, ``close()``):

- camera on (scenario ``simulation.camera.enabled``): `TruthCameraSource.read_frame` renders an RGB-D
  frame with `perception.sources.synthetic.SyntheticCamera` from robot 1's TRUE pose and the TRUE
  rope attachments (the catenary, the litter on the surface), drops frames with probability
  ``frame_drop``, and gives the frame the poses robot 1 BELIEVES (its GPS-estimated position: what
  its autopilot reports, ``estimated`` in the truth message) — the camera sees the world, the
  estimator works in the robot's estimate of it, as in the field. The runner shell's own
  `mission.runner_perception.PerceptionWorker` grabs frames at ``camera_rate_hz`` and runs the
  filtered pipeline off the control loop's thread, exactly as with a RealSense; with
  ``worker="process"`` (robot config ``camera.worker``) the rendering, its own truth subscription
  and the estimator run in the runner's `PerceptionProcess` child instead (`truth_camera_source`:
  the Zenoh config travels as its JSON text);
- camera off: `ExactEstimator`, the exact-model shape of the true rope
  (`mission.servo_model.shape_from_attachments`) plus white noise of std ``estimate_noise`` (a, b, ψ)
  at ``camera_rate_hz`` — the `--fast` mode's model, for speed.

Estimate times are wall-clock (s, Unix), the clock of the runner and the servo. The subscription has
its own Zenoh session (`TruthFollower`) that connects to the world process; it is closed by `close()`.
"""
from __future__ import annotations

import dataclasses
import logging
import threading
from typing import Any, Optional

import numpy as np

from mission.sim.settings import SimSettings
from mission.sim.world_process import decode_truth, truth_key

log = logging.getLogger(__name__)


class TruthFollower:
    """The newest truth message (decoded) of ``{prefix}/sim/truth``, from Zenoh's thread."""

    def __init__(self, zenoh_config: Any, prefix: str):
        import zenoh

        self._cond = threading.Condition()
        self._latest: Optional[dict] = None
        self._seq = 0
        self.errors = 0
        self._session = zenoh.open(zenoh_config)
        self._sub = self._session.declare_subscriber(truth_key(prefix), self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            msg = decode_truth(bytes(sample.payload.to_bytes()))
        except (ValueError, KeyError, TypeError):
            self.errors += 1
            return
        with self._cond:
            self._latest, self._seq = msg, self._seq + 1
            self._cond.notify_all()

    def latest(self) -> tuple[Optional[dict], int]:
        with self._cond:
            return self._latest, self._seq

    def wait_newer(self, seq: int, timeout: float) -> tuple[Optional[dict], int]:
        with self._cond:
            self._cond.wait_for(lambda: self._seq > seq, timeout)
            return self._latest, self._seq

    def close(self) -> None:
        if self._session is not None:
            try:
                self._sub.undeclare()
            finally:
                self._session.close()
                self._session = None


def camera_perception_settings(ps: Any, sim: SimSettings, rope_length: float) -> Any:
    """Robot 1's perception settings with the scenario's camera (size, depth noise) and rope length:
    the same field of view at any image size (as the fast simulation's camera).

    The segmentation keeps the field's angular resolution: its stride and region-of-interest margin
    [px] are the robot config's for the field camera's width (`perception.realsense.width`, 640),
    scaled to the rendered width (320 px: stride 2 -> 1, margin 64 -> 32 px). Without it the
    simulated estimator saw the rope through a mask of a quarter of the field's pixels (issue 14)."""
    c = sim.camera
    f = ps.synthetic.fx * c.width / ps.synthetic.width
    synthetic = dataclasses.replace(ps.synthetic, width=c.width, height=c.height, fx=f, fy=f,
                                    cx=c.width / 2.0, cy=c.height / 2.0, depth_noise=c.depth_noise)
    scale = c.width / float(ps.realsense.width)
    seg = ps.segmentation
    seg = dataclasses.replace(seg, stride=max(1, int(round(seg.stride * scale))),
                              roi_margin_px=int(round(seg.roi_margin_px * scale)) if seg.roi_margin_px > 0 else 0)
    return ps.replace(rope_length=rope_length, synthetic=synthetic, segmentation=seg)


class TruthCameraSource:
    """Robot 1's camera: `perception.sources.Frame`s rendered from the truth."""

    def __init__(self, follower: TruthFollower, perception_settings: Any, sim: SimSettings, rope_length: float,
                 rope_mass: float, attach_offset: float, rng: np.random.Generator):
        from perception.sources.synthetic import SyntheticCamera

        self.follower, self.sim = follower, sim
        self.camera = SyntheticCamera(perception_settings)
        self.L, self.m, self.z_att = float(rope_length), float(rope_mass), float(attach_offset)
        self.rng = rng
        self.dropped = 0

    def render(self, truth: dict):
        """The frame robot 1's camera takes of this truth (None: dropped)."""
        if self.sim.camera.frame_drop > 0 and self.rng.uniform() < self.sim.camera.frame_drop:
            self.dropped += 1
            return None
        r1, r2 = truth["robots"]["robot1"], truth["robots"]["robot2"]
        T_true = self.camera.camera_pose(r1["position"], r1["yaw"])
        litter = [] if truth["litter"]["captured"] else [truth["litter"]["position"]]
        frame = self.camera.render(T_true, r1["attachment"], r2["attachment"], self.L, self.m, litter=litter,
                                   background=self.sim.surface, t=float(truth["t"]), rng=self.rng)
        # The estimator works with what robot 1 believes: its own and its peer's reported positions.
        down = np.array([0.0, 0.0, self.z_att])
        frame.T_world_camera = self.camera.camera_pose(r1["estimated"], r1["yaw"])
        frame.a1 = r1["estimated"] - down
        frame.a2 = r2["estimated"] - down
        return frame

    def read_frame(self):
        """A frame of the newest truth (None: no truth yet, or the frame was dropped)."""
        truth, _ = self.follower.latest()
        return None if truth is None else self.render(truth)


def truth_camera_source(perception_settings: Any, scene: Any, zenoh_json: str, prefix: str, sim: SimSettings,
                        rope_length: float, rope_mass: float, attach_offset: float, seed: int):
    """`PerceptionProcess` source factory: a TruthCameraSource on its own truth subscription, built in
    the child (`scene` unused: the truth has the poses). Returns (read_frame, close)."""
    import zenoh

    follower = TruthFollower(zenoh.Config.from_json5(zenoh_json), prefix)
    source = TruthCameraSource(follower, perception_settings, sim, rope_length, rope_mass, attach_offset,
                               np.random.default_rng(seed))
    return source.read_frame, follower.close


class ExactEstimator:
    """Camera off: the exact-model shape of the true rope plus noise, at the camera rate (a thread)."""

    def __init__(self, follower: TruthFollower, sim: SimSettings, rope_length: float, rng: np.random.Generator):
        self.follower, self.sim, self.L, self.rng = follower, sim, float(rope_length), rng
        self._latest: Any = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-exact-estimate", daemon=True)

    def estimate(self, truth: dict):
        from mission.servo_model import shape_from_attachments
        from perception.pipeline import RopeEstimate
        from planner.frames import wrap_angle

        r = truth["robots"]
        t = float(truth["t"])
        try:
            a, b, psi = shape_from_attachments(r["robot1"]["attachment"], r["robot2"]["attachment"], self.L)
        except (ValueError, ArithmeticError) as exc:      # taut or degenerate: no shape of this rope
            return RopeEstimate(t, ok=False, reason=f"no exact shape: {exc}")
        na, nb, npsi = self.sim.camera.estimate_noise
        n = self.rng.standard_normal(3)
        return RopeEstimate(t, a + na * n[0], b + nb * n[1], 0.0, float(wrap_angle(psi + npsi * n[2])), 0.0,
                            n_points=0, ok=True)

    def _run(self) -> None:
        seq = 0
        period = 1.0 / self.sim.camera_rate_hz
        while not self._stop.is_set():
            truth, seq = self.follower.wait_newer(seq, 0.5)
            if truth is None or self._stop.is_set():
                continue
            if self.sim.camera.frame_drop > 0 and self.rng.uniform() < self.sim.camera.frame_drop:
                self._stop.wait(period)
                continue
            self._latest = self.estimate(truth)
            self._stop.wait(period)

    def start(self) -> None:
        self._thread.start()

    def latest(self) -> Any:
        return self._latest

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)


class SimPerception:
    """The runner's perception object for robot 1 in the real-time simulation (see the module doc)."""

    def __init__(self, zenoh_config: Any, prefix: str, sim: SimSettings, perception_settings: Any,
                 rope_length: float, rope_mass: float, attach_offset: float, worker: str = "thread"):
        if worker not in ("thread", "process"):
            raise ValueError(f"worker must be 'thread' or 'process', got {worker!r}")
        self.sim, self.worker = sim, worker
        self._args = (zenoh_config, prefix)
        self.L, self.m, self.z_att = rope_length, rope_mass, attach_offset
        self.ps = camera_perception_settings(perception_settings, sim, rope_length)
        self.rng = np.random.default_rng(sim.seed + 101)
        self.follower: Optional[TruthFollower] = None
        self._worker = None
        self._source: Optional[TruthCameraSource] = None
        self._exact: Optional[ExactEstimator] = None
        self._scene = None           # the runner's newest Scene (`use_scene`): the held plan's rope

    def use_scene(self, scene) -> None:
        """The runner's scene provider: its estimator takes the held plan's rope length from it (the
        truth camera renders the world's, the scenario's, rope)."""
        self._scene = scene

    def start(self) -> None:
        if self.sim.camera.enabled and self.worker == "process":
            import functools

            from mission.runner_perception import PerceptionProcess

            zenoh_config, prefix = self._args
            factory = functools.partial(truth_camera_source, zenoh_json=str(zenoh_config), prefix=prefix, sim=self.sim,
                                        rope_length=self.L, rope_mass=self.m, attach_offset=self.z_att,
                                        seed=self.sim.seed + 101)
            # not SCHED_IDLE: the simulation saturates the CPU (world, two PX4 mocks, runners) and the
            # simulated estimator must keep its rate to be a fair model of the real one
            self._worker = PerceptionProcess(factory, self.ps, rate_hz=self.sim.camera_rate_hz, name="sim-camera",
                                             sched_idle=False, scene_provider=self._scene)
            self._worker.start()
            log.info("robot1: simulated camera on the world's truth, in estimator process %d", self._worker.pid)
            return
        self.follower = TruthFollower(*self._args)
        if self.sim.camera.enabled:
            from mission.runner_perception import PerceptionWorker

            self._source = TruthCameraSource(self.follower, self.ps, self.sim, self.L, self.m, self.z_att, self.rng)
            self._worker = PerceptionWorker(self._source.read_frame, self.ps, rate_hz=self.sim.camera_rate_hz,
                                            name="sim-camera", scene=self._scene)
            self._worker.start()
        else:
            self._exact = ExactEstimator(self.follower, self.sim, self.L, self.rng)
            self._exact.start()
        log.info("robot1: simulated %s on the world's truth", "camera" if self.sim.camera.enabled else
                 "exact-model estimate")

    def latest(self) -> Any:
        """The newest estimate (perception.pipeline.RopeEstimate, t = wall clock) or None."""
        if self._exact is not None:
            return self._exact.latest()
        if self._worker is not None:
            return self._worker.latest()
        return None

    def litter_frames(self) -> list:
        """The camera worker's litter detections since the last call (the runner's litter tracker reads
        them, as in the field); none with the camera off (the exact-model estimate sees no litter)."""
        return self._worker.litter_frames() if self._worker is not None else []

    def close(self) -> None:
        if self._worker is not None:
            self._worker.close()
        if self._exact is not None:
            self._exact.close()
        if self.follower is not None:
            self.follower.close()
            self.follower = None


__all__ = ["TruthFollower", "TruthCameraSource", "ExactEstimator", "SimPerception", "camera_perception_settings",
           "truth_camera_source"]
