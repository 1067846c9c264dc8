"""Run source + pipeline + Kalman filter off the control loop's thread.

On robot 1 the estimator must not steal time from the setpoint loop (asyncio, MAVSDK). The
`EstimatorWorker` runs in its own thread: it reads frames from a source (any iterable of `Frame`s,
e.g. `RealSenseSource`), processes each, filters it, and publishes the latest filtered estimate in
a thread-safe `Latest` slot; optionally it also hands every estimate to an asyncio loop with
``loop.call_soon_threadsafe(callback, estimate)``. NumPy and OpenCV release the GIL in their heavy
parts, so the loop's thread keeps running while a frame is processed.

    worker = EstimatorWorker(source, RopePipeline(settings), loop=asyncio.get_running_loop(), callback=on_estimate)
    worker.start()
    ...
    est = worker.latest.get()          # (RopeEstimate | None, sequence number)
    worker.stop()

An exception inside the pipeline for one frame is logged and counted (`errors`) and the loop goes on;
an exception of the source ends the worker (`error` holds it) — the runner's supervisor decides.
With a `recorder` (perception.sources.recorded.FrameRecorder) every n-th frame is kept and written
to a .npz file by `stop()`, for `mission estimate` after the flight.
"""
from __future__ import annotations

import asyncio
import logging
import threading
from typing import Callable, Iterable

from perception.kalman import ShapeKalman
from perception.pipeline import RopeEstimate, RopePipeline

log = logging.getLogger(__name__)


class Latest:
    """A thread-safe latest-value slot with a sequence number (0 = nothing yet)."""

    def __init__(self):
        self._cond = threading.Condition()
        self._value = None
        self._seq = 0

    def set(self, value) -> None:
        with self._cond:
            self._value = value
            self._seq += 1
            self._cond.notify_all()

    def get(self) -> tuple[object, int]:
        with self._cond:
            return self._value, self._seq

    def wait_newer(self, seq: int, timeout: float | None = None) -> tuple[object, int]:
        """Block until the sequence number exceeds `seq` (or the timeout); returns (value, seq)."""
        with self._cond:
            self._cond.wait_for(lambda: self._seq > seq, timeout)
            return self._value, self._seq


class EstimatorWorker:
    def __init__(
        self,
        source: Iterable,
        pipeline: RopePipeline,
        kalman: ShapeKalman | None = None,
        loop: asyncio.AbstractEventLoop | None = None,
        callback: Callable[[RopeEstimate], None] | None = None,
        name: str = "rope-estimator",
        recorder=None,
    ):
        self.source = source
        self.pipeline = pipeline
        self.kalman = kalman if kalman is not None else ShapeKalman(pipeline.settings.kalman)
        self.loop, self.callback = loop, callback
        self.recorder = recorder  # e.g. perception.sources.recorded.FrameRecorder; saved by stop()
        self.latest = Latest()  # filtered estimates
        self.latest_raw = Latest()
        self.frames = 0
        self.errors = 0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    # -- lifecycle ----------------------------------------------------------------------------------
    def start(self) -> "EstimatorWorker":
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Ask the thread to end after the current frame and wait for it."""
        self._stop.set()
        close = getattr(self.source, "stop", None)
        if self._thread.is_alive():
            self._thread.join(timeout)
        if callable(close):
            close()
        if self.recorder is not None and not self._thread.is_alive():
            n = self.recorder.save()
            if n:
                log.info("rope estimator: recorded %d frames to %s", n, self.recorder.path)

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the thread to end by itself (source exhausted or failed); True when it has."""
        self._thread.join(timeout)
        return not self._thread.is_alive()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def __enter__(self) -> "EstimatorWorker":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- the thread ---------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            for frame in self.source:
                if self._stop.is_set():
                    break
                if self.recorder is not None:
                    self.recorder.add(frame)
                try:
                    raw = self.pipeline.process(frame)
                    est = self.kalman.update(raw)
                except Exception:  # noqa: BLE001 - one bad frame must not end the estimator
                    self.errors += 1
                    log.exception("rope estimator: frame failed")
                    continue
                self.frames += 1
                self.latest_raw.set(raw)
                self.latest.set(est)
                if self.loop is not None and self.callback is not None:
                    try:
                        self.loop.call_soon_threadsafe(self.callback, est)
                    except RuntimeError:  # the loop is closed: nobody listens any more
                        break
                if self._stop.is_set():
                    break
        except Exception as exc:  # noqa: BLE001 - reported through .error
            self.error = exc
            log.exception("rope estimator: source failed")
