"""Intel RealSense D415/D435 source through `pyrealsense2` (optional extra: ``pip install '.[realsense]'``).

Colour (rgb8) and depth (z16) are streamed at the configured size and rate; depth is aligned to the
colour image by librealsense (`rs.align`), so the colour intrinsics apply to both. The depth scale
comes from the device, the timestamp from the frameset (device clock, converted to seconds).

The camera knows nothing about the robots: a `pose` callable supplied by the caller (the runner,
from telemetry) returns, for the frame's time, robot 1's body pose (4, 4) T_world_body and the two
attachment points (world). `T_world_camera = T_world_body @ T_body_camera` with the configured
hand-eye calibration.
"""
from __future__ import annotations

import logging
from typing import Callable, Iterator

import numpy as np

from perception.settings import PerceptionSettings
from perception.sources import Frame

log = logging.getLogger(__name__)

MISSING = ("pyrealsense2 is not installed: the RealSense source is an optional extra. Install it with "
           "`pip install 'litter-rope[realsense]'` (or `pip install pyrealsense2`; on a Raspberry Pi build "
           "librealsense with its Python wrapper), or use recorded (.npz) or synthetic frames.")

#: pose(t) -> (T_world_body (4,4), a1 (3,), a2 (3,)) or None when no pose is known yet
PoseProvider = Callable[[float], "tuple[np.ndarray, np.ndarray, np.ndarray] | None"]


class RealSenseUnavailable(RuntimeError):
    """pyrealsense2 is missing, or no device could be started; the message says which and what to do."""


def _import_rs():
    try:
        import pyrealsense2 as rs  # noqa: PLC0415 - optional dependency, imported on use
    except ImportError:
        raise RealSenseUnavailable(MISSING) from None
    return rs


class RealSenseSource:
    """Iterate aligned RGB-D `Frame`s from a RealSense camera. Use as a context manager (stops the stream)."""

    def __init__(self, settings: PerceptionSettings, pose: PoseProvider, timeout_ms: int = 1000):
        self.rs = _import_rs()
        self.settings = settings
        self.pose = pose
        self.timeout_ms = int(timeout_ms)
        self._pipeline = None
        self._align = None
        self.depth_scale = None
        self.K = None

    def start(self) -> None:
        rs, c = self.rs, self.settings.realsense
        pipeline, config = rs.pipeline(), rs.config()
        if c.serial:
            config.enable_device(c.serial)
        config.enable_stream(rs.stream.depth, c.width, c.height, rs.format.z16, c.fps)
        config.enable_stream(rs.stream.color, c.width, c.height, rs.format.rgb8, c.fps)
        try:
            profile = pipeline.start(config)
        except RuntimeError as exc:
            raise RealSenseUnavailable(f"cannot start the RealSense ({exc}); is it plugged in (USB 3)?") from None
        self._pipeline = pipeline
        self.depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.K = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])
        self._align = rs.align(rs.stream.color)
        log.info("RealSense started: %dx%d @ %d fps, depth scale %.6f m", c.width, c.height, c.fps, self.depth_scale)

    def stop(self) -> None:
        if self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline = None

    def __enter__(self) -> "RealSenseSource":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def read(self) -> Frame | None:
        """The next frame, or None on a timeout, an incomplete frameset or no known pose."""
        if self._pipeline is None:
            self.start()
        ok, frames = self._pipeline.try_wait_for_frames(self.timeout_ms)
        if not ok:
            return None
        aligned = self._align.process(frames)
        depth, color = aligned.get_depth_frame(), aligned.get_color_frame()
        if not depth or not color:
            return None
        t = float(frames.get_timestamp()) * 1e-3
        pose = self.pose(t)
        if pose is None:
            return None
        T_world_body, a1, a2 = pose
        T = np.asarray(T_world_body, float) @ self.settings.T_body_camera
        return Frame(np.asanyarray(color.get_data()).copy(), np.asanyarray(depth.get_data()).copy(),
                     self.depth_scale, self.K, T, np.asarray(a1, float), np.asarray(a2, float), t)

    def __iter__(self) -> Iterator[Frame]:
        while self._pipeline is not None or self.K is None:
            frame = self.read()
            if frame is not None:
                yield frame
