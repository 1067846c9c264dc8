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

Two workers with the same interface (``start()``, ``latest()``, ``latest_raw()``, ``close()``,
``frames``, ``errors``, ``process_ms``), chosen by ``camera.worker`` of the robot config:

- ``process`` (default), `PerceptionProcess`: the camera source and the estimator run in a CHILD
  PROCESS (multiprocessing, *spawn*: the parent runs Zenoh and MAVSDK threads, a fork would copy
  them half-locked), so the estimator's Python glue never holds the control loop's GIL. The child
  builds its own source from a picklable factory; what the source needs of the runner (the `Scene`:
  robot 1's pose, robot 2's position, z_att) goes to it through 11 doubles of shared memory, written
  by `latest()` (the runner calls it every tick) with a non-blocking try-lock (the loop never waits for the child); estimates come
  back through a pipe that `latest()` drains without blocking (a sender thread in the child keeps
  only the newest, so a parent that stops reading never stalls the estimator). The child dies with
  the parent (``prctl(PR_SET_PDEATHSIG)``, daemon, and the end of the control pipe), runs at the
  lowest priority (SCHED_IDLE and `PROCESS_NICE`: no shared lock, so no priority inversion; the loop
  preempts it at once), and `close()` stops it
  (ask, then SIGTERM, then SIGKILL). Linux sends the death signal when the THREAD that started the
  child ends: call `start()` from the thread that runs the loop;
- ``thread``, `PerceptionWorker`: the same loop in a thread of the runner's process (below).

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

import collections
import dataclasses
import functools
import logging
import math
import multiprocessing
import os
import signal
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
#: nice increment of the child process: the control loop wins a contended core; nothing is shared
#: but a try-locked scene slot, so a preempted child never makes the loop wait
PROCESS_NICE = 10
#: the child runs under SCHED_IDLE (Linux): any waking normal task (the 50 Hz loop, MAVSDK, Zenoh)
#: preempts it AT ONCE; a nice value alone does not (EEVDF lets the running task finish its slice,
#: ~3 ms). On a CPU saturated by other work the estimator then starves: its estimates go stale and the
#: servo freezes the corrections (its staleness rule) -- setpoints before estimates
PROCESS_SCHED_IDLE = True
#: seconds `PerceptionProcess.close()` waits for the child to stop when asked (it stops within one
#: frame), then after SIGTERM: close() blocks its caller (the runner's shutdown) at most ~2x this
STOP_TIMEOUT = 1.0
#: seconds the runner waits at start-up for the estimator process to open a RealSense
REALSENSE_OPEN_TIMEOUT = 20.0
#: the shared scene slot: [seq, t, p1 (3), yaw1, has_p2, p2 (3), z_att, rope_length]
_SCENE_LEN = 12
#: frames of litter detections a worker keeps for the runner (it reads them every tick)
LITTER_FRAMES_KEPT = 64


@dataclasses.dataclass(frozen=True)
class LitterFrame:
    """The litter detected in one camera frame: `t` its wall-clock time (s), `detections`
    (perception.litter.LitterDetection, world frame), `ms` what detecting cost."""

    t: float
    detections: tuple = ()
    ms: float = 0.0


def litter_detector(settings):
    """The litter detector of `settings.litter` (perception.litter), None when it is off."""
    lit = getattr(settings, "litter", None)
    if lit is None or not lit.enabled:
        return None
    from perception.litter import detector_for

    return detector_for(settings)


@dataclasses.dataclass(frozen=True)
class Scene:
    """What the runner knows of the two robots at one tick (world frame), for the pose provider."""

    t: float                   # wall clock, s
    p1: np.ndarray             # robot 1 position, m
    yaw1: float                # robot 1 yaw ψ, rad
    p2: Optional[np.ndarray]   # robot 2 position (its last pose), m; None before one arrived
    z_att: float               # m, robot CoM above its attachment point
    rope_length: float = math.nan  # m, the held plan's rope (NaN before a plan: perception.rope_length is used)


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
                 name: str = "perception", nice: int = WORKER_NICE,
                 scene: Optional[Callable[[], Optional[Scene]]] = None):
        from perception.pipeline import FilteredPipeline

        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.read_frame, self.rate_hz, self.wall_clock = read_frame, float(rate_hz), wall_clock
        self.pipeline = FilteredPipeline(settings)
        self._rope_of = rope_of_scene(scene) if scene is not None else None   # the plan's rope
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
        self._litter: collections.deque = collections.deque(maxlen=LITTER_FRAMES_KEPT)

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

    def litter_frames(self) -> list:
        """The `LitterFrame`s of the frames processed since the last call, oldest first."""
        with self._lock:
            out = list(self._litter)
            self._litter.clear()
        return out

    def _run(self) -> None:
        if self.nice:
            try:   # Linux: a thread is a task with its own nice value; raising it needs no privilege
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.nice)
            except (AttributeError, OSError) as exc:
                log.debug("%s: cannot lower the worker's priority: %s", self.name, exc)
        run_frames(self.read_frame, self.pipeline, self.rate_hz, self._stop, self.wall_clock, self._publish,
                   self._count_error, self.name, rope_of=self._rope_of)

    def _publish(self, raw, filtered, litter=None) -> None:
        with self._lock:
            self._latest, self._raw = filtered, raw
            if litter is not None:
                self._litter.append(litter)
        self.frames += 1
        if len(self.process_ms) < 100_000:
            self.process_ms.append(raw.ms)

    def _count_error(self) -> int:
        self.errors += 1
        return self.errors


def rope_of_scene(scene: Callable[[], Optional[Scene]]) -> Callable[[], Optional[float]]:
    """The held plan's rope length from the runner's newest scene (None before a plan)."""
    def rope() -> Optional[float]:
        s = scene()
        L = None if s is None else float(s.rope_length)
        return L if L is not None and math.isfinite(L) and L > 0 else None
    return rope


def run_frames(read_frame: Callable[[], Any], pipeline, rate_hz: float, stop: threading.Event,
               wall_clock: Callable[[], float], publish: Callable[..., None],
               count_error: Callable[[], int], name: str,
               rope_of: Optional[Callable[[], Optional[float]]] = None) -> None:
    """The worker loop (thread or child process): at most `rate_hz` frames per second, each stamped
    with `wall_clock()` when grabbed, through `pipeline` (FilteredPipeline) -> publish(raw, filtered).
    A failing read or estimator is counted and logged; the loop goes on. Ends on `stop` or when the
    source raises StopIteration. `rope_of()`: the held plan's rope length (None before a plan): the
    plan is the one source of the rope's constants, so the estimator is rebuilt with it when it
    changes (before a plan, `perception.rope_length` serves).

    The floating litter (issue 15): after the rope estimate, the litter detector of
    ``perception.litter`` (`perception.litter.ColourLitterDetector` on the estimator's rope / not-rope
    classification) finds the pieces in the same frame: publish(raw, filtered, litter) with `litter` the
    frame's `LitterFrame` (None: detection off)."""
    from perception.pipeline import FilteredPipeline

    detector = litter_detector(pipeline.pipeline.settings)

    period = 1.0 / rate_hz
    next_t = time.monotonic()
    while not stop.is_set():
        L = rope_of() if rope_of is not None else None
        if L is not None and L != pipeline.pipeline.settings.rope_length:
            log.info("%s: rope length %.3f m from the plan (was %.3f m)", name, L, pipeline.pipeline.settings.rope_length)
            pipeline = FilteredPipeline(pipeline.pipeline.settings.replace(rope_length=L))
        t = wall_clock()
        try:
            frame = read_frame()
        except StopIteration:
            log.info("%s: the camera source has no more frames", name)
            return
        except Exception:
            n = count_error()
            if n in (1, 10, 100):
                log.exception("%s: reading a frame failed (%d so far)", name, n)
            frame = None
        if frame is not None:
            try:
                frame = dataclasses.replace(frame, t=t)
                raw, filtered = pipeline.process(frame)
                litter = None
                if detector is not None:
                    t_detect = time.perf_counter()
                    found = detector.detect(frame, pipeline.pipeline.debug)
                    litter = LitterFrame(t, tuple(found), (time.perf_counter() - t_detect) * 1e3)
            except Exception:   # the pipeline flags bad frames itself; anything else is a bug
                n = count_error()
                if n in (1, 10, 100):
                    log.exception("%s: the estimator failed on a frame (%d so far)", name, n)
            else:
                publish(raw, filtered, litter)
        next_t += period
        delay = next_t - time.monotonic()
        if delay < 0:
            next_t = time.monotonic()
            delay = 0.0
        stop.wait(delay)


# -- camera sources, built where the worker runs (picklable factories for the child process) ----
# A factory is called as factory(settings, scene) with `scene()` -> the runner's newest Scene or None,
# and returns (read_frame, close): read_frame() -> Frame | None, close() -> None or None.

def synthetic_source(settings, scene: Callable[[], Optional[Scene]], background: str = "grass"):
    """Render the rope between the attachment points of the scene the runner knows (simulation)."""
    from perception.sources.synthetic import SyntheticCamera

    camera = SyntheticCamera(settings)
    rng = np.random.default_rng()
    rope = rope_of_scene(scene)

    def read():
        pose = pose_from_scene(scene())
        if pose is None:
            return None
        T_body, a1, a2 = pose
        return camera.render(T_body @ camera.T_body_camera, a1, a2, rope() or settings.rope_length,
                             background=background, rng=rng)
    return read, None


def recorded_source(settings, scene, path: str, loop: bool = False):
    """The frames of a recorded .npz file in order (from the start again with `loop`)."""
    from perception.sources.recorded import RecordedSource

    source = RecordedSource(path)
    state = {"it": iter(source)}

    def read():
        try:
            return next(state["it"])
        except StopIteration:
            if not loop:
                raise
            state["it"] = iter(source)
            return next(state["it"])
    return read, source.close


def realsense_source(settings, scene):
    """A RealSense posed from the runner's scene; raises RealSenseUnavailable when it cannot start."""
    from perception.sources.realsense import RealSenseSource

    source = RealSenseSource(settings, lambda t: pose_from_scene(scene()))
    source.start()
    return source.read, source.stop


class SceneSlot:
    """The runner's newest `Scene` in shared memory (11 doubles + a process-shared lock).

    The writer (the parent's loop) only TRIES the lock: a child preempted, or killed, while it holds
    the lock costs one skipped scene, never a wait. The reader (the child) waits for it briefly."""

    def __init__(self, ctx):
        self.array = ctx.RawArray("d", _SCENE_LEN)
        self.lock = ctx.Lock()
        self._seq = 0

    def write(self, scene: Scene) -> bool:
        if not self.lock.acquire(block=False):
            return False
        try:
            self._seq += 1
            p2 = scene.p2
            a = self.array
            a[1] = scene.t
            a[2], a[3], a[4] = (float(v) for v in scene.p1)
            a[5] = scene.yaw1
            if p2 is None:
                a[6] = 0.0
            else:
                a[6] = 1.0
                a[7], a[8], a[9] = (float(v) for v in p2)
            a[10] = scene.z_att
            a[11] = scene.rope_length
            a[0] = self._seq
        finally:
            self.lock.release()
        return True

    def read(self) -> Optional[Scene]:
        if not self.lock.acquire(timeout=0.05):
            return None
        try:
            v = list(self.array)
        finally:
            self.lock.release()
        if v[0] == 0:
            return None
        return Scene(v[1], np.array(v[2:5]), v[5], np.array(v[7:10]) if v[6] else None, v[10], v[11])


class PerceptionProcess:
    """`PerceptionWorker`'s interface with the source and the estimator in a child process.

    `source_factory(settings, scene)` (picklable: a module-level function or a functools.partial of
    one) builds the camera source in the child (see `synthetic_source`); `scene_provider()` (parent
    side, e.g. ``lambda: runner.scene``) is read by `latest()`, which hands a new Scene to the child.
    Estimates are stamped with the wall clock (time.time) when the frame was grabbed, as in the thread
    worker. A child that dies is logged once; `latest()` then keeps the last estimate (the servo's
    staleness rule freezes the corrections) and `alive` is False."""

    def __init__(self, source_factory: Callable, settings, *, rate_hz: float = 30.0,
                 scene_provider: Optional[Callable[[], Optional[Scene]]] = None, name: str = "perception",
                 nice: int = PROCESS_NICE, sched_idle: bool = PROCESS_SCHED_IDLE,
                 open_timeout: Optional[float] = None, config_source: Any = None):
        import perception.pipeline  # noqa: F401 - unpickling the child's estimates must not import in the loop

        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.factory, self.settings, self.rate_hz = source_factory, settings, float(rate_hz)
        self.scene_provider, self.name, self.nice = scene_provider, name, int(nice)
        self.sched_idle = bool(sched_idle)
        # with open_timeout, start() waits (at most that long, s) until the child has opened its source
        # and raises InputError (key camera.source of `config_source`) when it could not: a RealSense
        # that is unplugged stops the runner at start-up, as with the thread worker
        self.open_timeout, self.config_source = open_timeout, config_source
        self.opened = False
        self._ctx = multiprocessing.get_context("spawn")
        self._slot = SceneSlot(self._ctx)
        self._proc = None
        self._conn = None          # parent end of the results pipe
        self._ctrl = None          # parent end of the control pipe (its closing stops the child)
        self._latest = None
        self._raw = None
        self._last_scene: Optional[Scene] = None
        self._dead_logged = False
        self.frames = 0
        self.errors = 0
        self.fatal: Optional[str] = None     # the child's reason for giving up (source failed to open)
        self.process_ms: list[float] = []
        self._litter: collections.deque = collections.deque(maxlen=LITTER_FRAMES_KEPT)

    @property
    def pid(self) -> Optional[int]:
        return None if self._proc is None else self._proc.pid

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def start(self) -> None:
        """Start the child (returns at once; the child imports and opens its source on its own)."""
        if self._proc is not None:
            return
        res_child, self._conn = self._ctx.Pipe(duplex=False)[::-1]
        ctrl_read, self._ctrl = self._ctx.Pipe(duplex=False)
        self._proc = self._ctx.Process(
            target=_child_main, name=self.name, daemon=True,
            args=(self.factory, self.settings, self.rate_hz, self.name, (self.nice, self.sched_idle), os.getpid(),
                  self._slot, ctrl_read, res_child))
        self._proc.start()
        # the child holds its own ends now
        ctrl_read.close()
        res_child.close()
        log.info("%s: estimator process %d started", self.name, self._proc.pid)
        if self.open_timeout is not None:
            self._wait_opened(self.open_timeout)

    def _wait_opened(self, timeout: float) -> None:
        from planner.validate import InputError

        deadline = time.monotonic() + timeout
        while not self.opened and self.fatal is None and time.monotonic() < deadline:
            if self._conn is None or not self._conn.poll(0.05):
                if self._conn is None or not self._proc.is_alive():
                    break
                continue
            self._drain()
        if not self.opened:
            why = self.fatal or f"the estimator process did not open its camera within {timeout:g} s"
            self.close()
            raise InputError(why, "camera.source", self.config_source)

    def wait_ready(self, timeout: float) -> bool:
        """Block until the first estimate arrived (tests, benchmarks; not for the control loop)."""
        deadline = time.monotonic() + timeout
        while self.latest() is None and time.monotonic() < deadline:
            if self._proc is None or (not self._proc.is_alive() and not self._poll_ready()):
                return False
            time.sleep(0.02)
        return self._latest is not None

    def _poll_ready(self) -> bool:
        try:
            return self._conn is not None and self._conn.poll()
        except (OSError, EOFError):
            return False

    def latest(self):
        """The newest filtered estimate (perception.pipeline.RopeEstimate, t = wall clock), or None.
        Non-blocking: hands the runner's newest Scene to the child and drains the results pipe."""
        self._push_scene()
        self._drain()
        return self._latest

    def latest_raw(self):
        self._drain()
        return self._raw

    def litter_frames(self) -> list:
        """The `LitterFrame`s received since the last call, oldest first (the child sends only its
        newest result when the parent reads late: a frame in between is then missing, as a dropped one)."""
        self._drain()
        out = list(self._litter)
        self._litter.clear()
        return out

    def _push_scene(self) -> None:
        if self.scene_provider is None or self._proc is None:
            return
        scene = self.scene_provider()
        if scene is not None and scene is not self._last_scene and self._slot.write(scene):
            self._last_scene = scene

    def _drain(self) -> None:
        conn = self._conn
        if conn is None:
            return
        try:
            while conn.poll():
                kind, *body = conn.recv()
                if kind == "estimate":
                    raw, filtered, self.frames, self.errors, litter = body
                    self._latest, self._raw = filtered, raw
                    if litter is not None:
                        self._litter.append(litter)
                    if len(self.process_ms) < 100_000:
                        self.process_ms.append(raw.ms)
                elif kind == "opened":
                    self.opened = True
                elif kind == "fatal":
                    self.fatal = body[0]
                    log.error("%s: the estimator process gave up: %s", self.name, self.fatal)
        except (EOFError, OSError):
            self._conn = None
            conn.close()
            if not self._dead_logged:
                self._dead_logged = True
                code = self._proc.exitcode if self._proc is not None else None
                log.error("%s: the estimator process ended (exit code %s): no more rope estimates", self.name,
                          code)

    def close(self) -> None:
        """Stop the child: ask (close the control pipe), then SIGTERM, then SIGKILL; reap it."""
        proc, self._proc = self._proc, None
        t_close = time.monotonic()
        if self._ctrl is not None:
            try:
                self._ctrl.send("stop")
            except (OSError, ValueError):
                pass
            self._ctrl.close()
            self._ctrl = None
        if proc is not None:
            proc.join(STOP_TIMEOUT)
            if proc.is_alive():
                log.warning("%s: estimator process %d did not stop when asked: SIGTERM", self.name, proc.pid)
                proc.terminate()
                proc.join(STOP_TIMEOUT)
            if proc.is_alive():
                proc.kill()
                proc.join(STOP_TIMEOUT)
            log.info("%s: estimator process %d stopped (exit code %s) in %.2f s", self.name, proc.pid,
                     proc.exitcode, time.monotonic() - t_close)
            proc.close()
        if self._conn is not None:
            self._conn.close()
            self._conn = None


class LitterTracking:
    """Robot 1's litter tracks in the runner's loop: the camera's litter frames -> the tracker
    (mission.litter_tracker, seeded with the held plan's priors) -> the link and the flight log.

        tracking = LitterTracking(cfg.litter_tracker)
        ...every tick:  tracking.step(now, perception, plan, t0, link.publish_litter_tracks, log.log)

    Each frame's detections become `LitterObservation`s (source "camera") at the frame's time; a frame
    without litter still advances the tracks (prediction only). The tracks go on the link (sealed
    `LitterTracks`) and into the log (topic ``litter_tracks``) every `period` s, the detections of
    each frame that saw litter into the log (topic ``litter``). The plan's priors (``litter_priors``:
    xy, σ; a prior may carry its drift ``v`` [m/s] and ``sigma_v``, else the tracker's `current` ±
    `sigma_current`) hold at the plan's start time t0: before the start is known, at this tick; again
    at t0 once it is. A plan with other priors starts the tracker again. Times are the runner's wall
    clock."""

    #: a prior's σ below this is taken as this [m]: a prior "exactly here" would never move
    MIN_PRIOR_SIGMA = 0.05

    def __init__(self, settings, period: float = 0.2):
        import scipy.optimize  # noqa: F401 - the tracker's association: imported now, not in the loop

        self.settings, self.period = settings, float(period)
        self.tracker = None
        self._plan_key: tuple = ((), None)      # (priors, t0) of the tracker held
        self._last_sent = -math.inf
        self.frames = 0
        self.detections = 0
        self.sent = 0
        self.detect_ms: list[float] = []

    def _tracker_for(self, plan, t0: Optional[float]):
        from mission.litter_tracker import LitterPrior, LitterTracker

        # other priors (a new plan's) start the tracker again; an amendment keeping them does not. The
        # priors hold at the plan's time 0: a tracker started before the start was known (the priors
        # then held at its first frame, and a minute of transit grew them by the drift's uncertainty)
        # starts again at t0 once it is known
        raw = getattr(plan, "litter_priors", None) if plan is not None else None
        priors = tuple((tuple(float(v) for v in p["xy"]), max(float(p["sigma"]), self.MIN_PRIOR_SIGMA),
                        None if p.get("v") is None else tuple(float(v) for v in p["v"]),
                        None if p.get("sigma_v") is None else float(p["sigma_v"]))
                       for p in raw or ())
        key = (priors, t0)
        stale = self.tracker is None or priors != self._plan_key[0] or (t0 is not None and t0 != self._plan_key[1])
        if stale:
            self.tracker = LitterTracker([LitterPrior(*p) for p in priors], self.settings, t0=t0)
            self._plan_key = key
        return self.tracker

    def step(self, now: float, perception, plan, t0: Optional[float], publish: Optional[Callable] = None,
             log_record: Optional[Callable] = None) -> list:
        """Take the litter frames `perception.litter_frames()` has, update the tracks; publish and log
        them when their period is due. Returns the tracks (mission.litter_tracker.LitterTrack)."""
        from mission.litter_tracker import LitterObservation

        frames = perception.litter_frames() if hasattr(perception, "litter_frames") else []
        tracker = self._tracker_for(plan, t0)
        for lf in frames:
            obs = [LitterObservation(lf.t, d.xy, d.cov, "camera") for d in lf.detections]
            tracker.update(obs, lf.t)
            self.frames += 1
            self.detections += len(obs)
            if len(self.detect_ms) < 100_000:
                self.detect_ms.append(lf.ms)
            if obs and log_record is not None:
                log_record("litter", lf.t, {"t": lf.t, "ms": round(lf.ms, 3),
                                            "detections": [d.to_json() for d in lf.detections]})
        if tracker.t is None:
            tracker.predict(now)          # no frame yet: the priors hold from this tick
        # predicted to now for the link and the log, the filter itself left at its last frame (the
        # worker's next frames were grabbed before this tick)
        tracks = [tr.at(now) if now > tr.t else tr for tr in tracker.tracks]
        if now - self._last_sent >= self.period and tracker.t is not None:
            self._last_sent = now
            records = [tr.to_json() for tr in tracks][:32]
            if log_record is not None:
                log_record("litter_tracks", now, {"t": now, "frames": self.frames, "tracks": records})
            if publish is not None:
                from mission.link.messages import LitterTracks

                publish(LitterTracks(now, records, self.frames))
                self.sent += 1
        return tracks


def _die_with_parent(parent_pid: int) -> None:
    """Linux: SIGTERM to this process when the parent (thread) dies; exit if it is already gone."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)   # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):    # not Linux: the control pipe's end still stops the child
        pass
    if os.getppid() != parent_pid:
        os._exit(1)


def _lower_priority(nice: int, sched_idle: bool) -> None:
    """This process (all its threads) to SCHED_IDLE and/or a higher nice value (Linux)."""
    try:
        if sched_idle:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        if nice:
            os.nice(nice)
    except (AttributeError, OSError) as exc:     # not Linux: normal priority
        log.warning("cannot lower the estimator's priority: %s", exc)


def _child_main(factory, settings, rate_hz, name, priority, parent_pid, slot: SceneSlot, ctrl, out) -> None:
    """The estimator process: source -> FilteredPipeline -> the newest result to the parent."""
    _die_with_parent(parent_pid)
    # Ctrl-C reaches the whole process group: the runner stops cleanly and then closes this child
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s %(levelname)s {name}[{os.getpid()}] %(message)s")
    stop = threading.Event()

    def watch_ctrl():   # "stop", or the pipe's end (the parent closed it or died)
        try:
            ctrl.recv()
        except (EOFError, OSError):
            pass
        stop.set()
    threading.Thread(target=watch_ctrl, name="ctrl", daemon=True).start()

    cond = threading.Condition()
    box: dict = {}

    def sender():       # blocks on a full pipe without stalling the estimator: only the newest waits
        while True:
            with cond:
                cond.wait_for(lambda: box or stop.is_set())
                if not box:
                    return
                msg = box.pop("msg")
            try:
                out.send(msg)
            except (OSError, ValueError):
                stop.set()
                return
    send_thread = threading.Thread(target=sender, name="send", daemon=True)
    send_thread.start()

    def post(msg) -> None:
        with cond:
            box["msg"] = msg
            cond.notify()

    counts = {"frames": 0, "errors": 0}

    def publish(raw, filtered, litter=None):
        counts["frames"] += 1
        post(("estimate", raw, filtered, counts["frames"], counts["errors"], litter))

    def count_error():
        counts["errors"] += 1
        return counts["errors"]

    close = None
    try:
        from perception.pipeline import FilteredPipeline

        try:
            read, close = factory(settings, slot.read)
        except Exception as exc:
            log.exception("cannot open the camera source")
            post(("fatal", f"cannot open the camera source: {exc}"))
            return
        pipeline = FilteredPipeline(settings)
        out.send(("opened",))         # before the sender thread has anything to send
        _lower_priority(*priority)    # after the imports and the source's start-up, done at normal priority
        run_frames(read, pipeline, rate_hz, stop, time.time, publish, count_error, name,
                   rope_of=rope_of_scene(slot.read))
    finally:
        if close is not None:
            try:
                close()
            except Exception:
                log.exception("closing the camera source failed")
        with cond:
            stop.set()
            cond.notify()
        send_thread.join(1.0)
        out.close()


def perception_for_config(cfg, runner):
    """The worker of `cfg.camera` (source synthetic / recorded / realsense; worker process / thread),
    posed from `runner.scene`."""
    from planner.validate import InputError

    cam, settings = cfg.camera, cfg.perception
    if cam.source == "synthetic":
        factory = functools.partial(synthetic_source, background="grass")
    elif cam.source == "recorded":
        from perception.sources.recorded import RecordedSource

        RecordedSource(cam.recording).close()   # a bad file is a start-up error (InputError) in both workers
        factory = functools.partial(recorded_source, path=str(cam.recording), loop=cam.loop)
    elif cam.source == "realsense":
        from perception.sources.realsense import RealSenseUnavailable, _import_rs

        try:
            _import_rs()          # a missing pyrealsense2 is a start-up error in both workers
        except RealSenseUnavailable as exc:
            raise InputError(str(exc), "camera.source", cfg.source) from None
        factory = realsense_source
    else:
        raise InputError(f"no camera for source {cam.source!r}", "camera.source", cfg.source)
    worker = getattr(cam, "worker", "thread")
    if worker == "process":
        return PerceptionProcess(factory, settings, scene_provider=lambda: runner.scene,
                                 open_timeout=REALSENSE_OPEN_TIMEOUT if cam.source == "realsense" else None,
                                 config_source=cfg.source)
    try:
        read, close = factory(settings, lambda: runner.scene)
    except InputError:
        raise
    except Exception as exc:      # RealSenseUnavailable: no device
        raise InputError(str(exc), "camera.source", cfg.source) from None
    return PerceptionWorker(read, settings, on_close=close, scene=lambda: runner.scene)


__all__ = ["LitterFrame", "LitterTracking", "litter_detector", "PROCESS_SCHED_IDLE", "PerceptionWorker", "PerceptionProcess", "SceneSlot", "Scene", "pose_from_scene", "perception_for_config",
           "run_frames", "synthetic_source", "recorded_source", "realsense_source", "SWITCH_INTERVAL", "PROCESS_NICE"]
