"""Robot 1's camera and rope estimator, OFF the control loop's thread.

    worker = PerceptionWorker(read_frame, settings)      # read_frame() -> Frame | None
    worker.start()
    ...in the loop, every tick:  est = worker.latest()  # newest filtered RopeEstimate or None
    worker.close()

One worker thread grabs a frame from the source, runs `perception.pipeline.FilteredPipeline`
(segmentation, cloud, plane, parabola fit, constant-velocity Kalman) and hands the newest estimate
to the loop through a lock-protected slot: the loop never waits for the camera, and a slow frame
only delays the next estimate (the servo runs at the estimate rate, and freezes on a stale one).
Frames are stamped with the wall clock when grabbed (the clock of the runner's `now`, of t0 and of
the servo), so the servo's staleness rule measures the real age.

numpy, OpenCV and the fit release the GIL in their heavy parts; the Python glue does not, so the
runner lowers the interpreter's switch interval (`sys.setswitchinterval`, 1 ms) while a worker runs,
so the 50 Hz loop waits at most ~1 ms for the GIL instead of the default 5 ms. (Lowering the worker
thread's OS priority makes it worse: the worker is preempted while holding the GIL.)

Sources (``camera.source`` of the robot config):
- ``synthetic`` (simulation): `perception.sources.synthetic.SyntheticCamera` renders the rope
  between the attachment points of the runner's own telemetry and the peer's pose (what the runner
  knows; a simulator that knows the TRUE positions passes its own `read_frame`);
- ``recorded``: the frames of a .npz file in order (``camera.loop`` to replay), re-stamped now;
- ``realsense``: `perception.sources.realsense.RealSenseSource` with the runner's pose provider.

World frame W; attachment point A_i = p_i - z_att·e_z (level flight), z_att = the plan's
``attach_offset`` (0.12 m before a plan is held).
"""
from __future__ import annotations

import dataclasses
import logging
import os
import sys
import threading
import time
from typing import Any, Callable, Optional

import numpy as np

log = logging.getLogger(__name__)

#: interpreter switch interval (s) while a perception worker runs next to the control loop
SWITCH_INTERVAL = 0.001
#: nice increment of the worker thread. 0: a nicer worker is preempted while it holds the GIL, and
#: the control loop then waits for it (priority inversion; measured worse in bench/runner.py)
WORKER_NICE = 0


@dataclasses.dataclass(frozen=True)
class Scene:
    """What the runner knows of the two robots at one tick (world frame), for the pose provider."""

    t: float                   # wall clock, s
    p1: np.ndarray             # robot 1 position, m
    yaw1: float                # robot 1 yaw ψ, rad
    p2: Optional[np.ndarray]   # robot 2 position (its last pose), m; None before one arrived
    z_att: float               # m, robot CoM above its attachment point


def pose_from_scene(scene: Optional[Scene]):
    """(T_world_body (4,4), A1 (3,), A2 (3,)) of a scene, or None (the RealSense pose provider)."""
    from perception.sources import T_world_body

    if scene is None or scene.p2 is None:
        return None
    dz = np.array([0.0, 0.0, scene.z_att])
    return T_world_body(scene.p1, scene.yaw1), scene.p1 - dz, scene.p2 - dz


class PerceptionWorker:
    """Frames -> estimates in a thread of its own; `latest()` is safe to call from the loop."""

    def __init__(self, read_frame: Callable[[], Any], settings, *, rate_hz: float = 30.0,
                 wall_clock: Callable[[], float] = time.time, on_close: Optional[Callable[[], None]] = None,
                 name: str = "perception", nice: int = WORKER_NICE):
        from perception.pipeline import FilteredPipeline

        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.read_frame, self.rate_hz, self.wall_clock = read_frame, float(rate_hz), wall_clock
        self.pipeline = FilteredPipeline(settings)
        self._on_close = on_close
        self._lock = threading.Lock()
        self._latest = None
        self._raw = None
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._old_switch: Optional[float] = None
        self.name, self.nice = name, int(nice)
        self.frames = 0
        self.errors = 0
        self.process_ms: list[float] = []

    def start(self) -> None:
        if self._thread is not None:
            return
        self._old_switch = sys.getswitchinterval()
        sys.setswitchinterval(min(self._old_switch, SWITCH_INTERVAL))
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)
            self._old_switch = None
        if self._on_close is not None:
            on_close, self._on_close = self._on_close, None
            on_close()

    def latest(self):
        """The newest filtered estimate (perception.pipeline.RopeEstimate, t = wall clock), or None."""
        with self._lock:
            return self._latest

    def latest_raw(self):
        with self._lock:
            return self._raw

    def _run(self) -> None:
        if self.nice:
            try:   # Linux: a thread is a task with its own nice value; raising it needs no privilege
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.nice)
            except (AttributeError, OSError) as exc:
                log.debug("%s: cannot lower the worker's priority: %s", self.name, exc)
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            t = self.wall_clock()
            try:
                frame = self.read_frame()
            except StopIteration:
                log.info("%s: the camera source has no more frames", self.name)
                return
            except Exception:
                self.errors += 1
                if self.errors in (1, 10, 100):
                    log.exception("%s: reading a frame failed (%d so far)", self.name, self.errors)
                frame = None
            if frame is not None:
                frame = dataclasses.replace(frame, t=t)
                try:
                    raw, filtered = self.pipeline.process(frame)
                except Exception:   # the pipeline flags bad frames itself; anything else is a bug
                    self.errors += 1
                    log.exception("%s: the estimator failed on a frame", self.name)
                else:
                    with self._lock:
                        self._latest, self._raw = filtered, raw
                    self.frames += 1
                    if len(self.process_ms) < 100_000:
                        self.process_ms.append(raw.ms)
            next_t += period
            delay = next_t - time.monotonic()
            if delay < 0:
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(delay)


def perception_for_config(cfg, runner) -> PerceptionWorker:
    """The worker of `cfg.camera` (synthetic / recorded / realsense), posed from `runner.scene`."""
    from planner.validate import InputError

    cam, settings = cfg.camera, cfg.perception
    if cam.source == "synthetic":
        from perception.sources.synthetic import SyntheticCamera

        camera = SyntheticCamera(settings)
        rng = np.random.default_rng()

        def read():
            pose = pose_from_scene(runner.scene)
            if pose is None:
                return None
            T_body, a1, a2 = pose
            return camera.render(T_body @ camera.T_body_camera, a1, a2, settings.rope_length,
                                 background="grass", rng=rng)
        return PerceptionWorker(read, settings)
    if cam.source == "recorded":
        from perception.sources.recorded import RecordedSource

        source = RecordedSource(cam.recording)
        state = {"it": iter(source)}

        def read():
            try:
                return next(state["it"])
            except StopIteration:
                if not cam.loop:
                    raise
                state["it"] = iter(source)
                return next(state["it"])
        return PerceptionWorker(read, settings)
    if cam.source == "realsense":
        from perception.sources.realsense import RealSenseSource, RealSenseUnavailable

        source = RealSenseSource(settings, lambda t: pose_from_scene(runner.scene))
        try:
            source.start()
        except RealSenseUnavailable as exc:
            raise InputError(str(exc), "camera.source", cfg.source) from None
        return PerceptionWorker(source.read, settings, on_close=source.stop)
    raise InputError(f"no camera for source {cam.source!r}", "camera.source", cfg.source)


__all__ = ["PerceptionWorker", "Scene", "pose_from_scene", "perception_for_config", "SWITCH_INTERVAL"]
