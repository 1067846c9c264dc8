"""Recorded RGB-D frames in one ``.npz`` file (DESIGN.md §8) — read by `mission estimate`, written by `mission record`.

Keys: ``rgb`` [N,H,W,3] uint8 (RGB order), ``depth`` [N,H,W] uint16, ``depth_scale`` (m per unit,
default 0.001 when absent), ``K`` [3,3], ``T_world_camera`` [N,4,4] (camera axes as OpenCV),
``a1`` [N,3], ``a2`` [N,3] (attachment points, world), ``t`` [N], ``rope_length`` (m).

`RecordedSource` checks the file's structure when opened (a missing key or a wrong shape is an
`InputError` naming the file and the key) and yields `Frame`s lazily. Per-frame content (NaN poses,
a saturated image) is not rejected here: the pipeline flags it per frame.
"""
from __future__ import annotations

import logging
import zipfile
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from perception.sources import Frame
from planner.validate import InputError

REQUIRED = ("rgb", "depth", "K", "T_world_camera", "a1", "a2", "t", "rope_length")


class RecordedSource:
    """Iterate the frames of a recorded .npz file; ``len()`` is the frame count."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            self._npz = np.load(self.path, allow_pickle=False)
        except FileNotFoundError:
            raise InputError("file not found", source=self.path) from None
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise InputError(f"not a readable .npz file ({exc})", source=self.path) from None
        keys = set(self._npz.files)
        for key in REQUIRED:
            if key not in keys:
                raise InputError(f"missing key (a recorded file needs {', '.join(REQUIRED)})", key, self.path)
        z = self._npz
        rgb, depth = z["rgb"], z["depth"]
        if rgb.ndim != 4 or rgb.shape[3] != 3:
            raise InputError(f"must have shape N x H x W x 3, got {' x '.join(map(str, rgb.shape))}", "rgb", self.path)
        if rgb.dtype != np.uint8:
            raise InputError(f"must be uint8, got {rgb.dtype}", "rgb", self.path)
        n = rgb.shape[0]
        if depth.shape != rgb.shape[:3]:
            raise InputError(f"must have shape {' x '.join(map(str, rgb.shape[:3]))} (as rgb), got "
                             f"{' x '.join(map(str, depth.shape))}", "depth", self.path)
        if depth.dtype != np.uint16:
            raise InputError(f"must be uint16, got {depth.dtype}", "depth", self.path)
        for key, shape in (("K", (3, 3)), ("T_world_camera", (n, 4, 4)), ("a1", (n, 3)), ("a2", (n, 3)), ("t", (n,))):
            if z[key].shape != shape:
                raise InputError(f"must have shape {' x '.join(map(str, shape)) or 'scalar'}, got "
                                 f"{' x '.join(map(str, z[key].shape)) or 'scalar'}", key, self.path)
        self.rope_length = self._scalar("rope_length", None)
        if not (self.rope_length > 0):
            raise InputError(f"must be > 0, got {self.rope_length}", "rope_length", self.path)
        self.depth_scale = self._scalar("depth_scale", 0.001)
        if not (self.depth_scale > 0):
            raise InputError(f"must be > 0, got {self.depth_scale}", "depth_scale", self.path)
        self.K = z["K"].astype(float)
        self.n = n

    def _scalar(self, key: str, default):
        if key not in self._npz.files:
            return default
        value = self._npz[key]
        if value.size != 1:
            raise InputError(f"must be a single number, got shape {value.shape}", key, self.path)
        try:
            return float(value.reshape(()))
        except (TypeError, ValueError):
            raise InputError(f"must be a number, got {value!r}", key, self.path) from None

    def __len__(self) -> int:
        return self.n

    def frame(self, i: int) -> Frame:
        z = self._npz
        return Frame(z["rgb"][i], z["depth"][i], self.depth_scale, self.K, z["T_world_camera"][i].astype(float),
                     z["a1"][i].astype(float), z["a2"][i].astype(float), float(z["t"][i]))

    def __iter__(self) -> Iterator[Frame]:
        # load each big array once: npz members are decompressed on every access
        z = self._npz
        rgb, depth, T, a1, a2, t = (z[k] for k in ("rgb", "depth", "T_world_camera", "a1", "a2", "t"))
        for i in range(self.n):
            yield Frame(rgb[i], depth[i], self.depth_scale, self.K, T[i].astype(float), a1[i].astype(float),
                        a2[i].astype(float), float(t[i]))

    def close(self) -> None:
        self._npz.close()

    def __enter__(self) -> "RecordedSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_npz(path: str | Path, frames: Iterable[Frame], rope_length: float | None = None, compress: bool = True) -> int:
    """Write frames (same size and intrinsics) to `path` in the DESIGN.md §8 layout; returns the count.
    `rope_length` [m] is stored with them (default: the PerceptionSettings default, with a warning)."""
    if rope_length is None:
        from perception.settings import PerceptionSettings

        rope_length = PerceptionSettings().rope_length
        logging.getLogger(__name__).warning("write_npz: no rope_length given, recording %.2f m", rope_length)
    frames = list(frames)
    if not frames:
        raise ValueError("write_npz: no frames to write")
    f0 = frames[0]
    for i, f in enumerate(frames):
        if f.rgb.shape != f0.rgb.shape or f.depth.shape != f0.depth.shape:
            raise ValueError(f"write_npz: frame {i} has another size than frame 0")
    data = dict(
        rgb=np.stack([f.rgb for f in frames]).astype(np.uint8),
        depth=np.stack([f.depth for f in frames]).astype(np.uint16),
        depth_scale=np.float64(f0.depth_scale),
        K=np.asarray(f0.K, float),
        T_world_camera=np.stack([np.asarray(f.T_world_camera, float) for f in frames]),
        a1=np.stack([np.asarray(f.a1, float) for f in frames]),
        a2=np.stack([np.asarray(f.a2, float) for f in frames]),
        t=np.array([float(f.t) for f in frames]),
        rope_length=np.float64(rope_length),
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:  # a file object: numpy would otherwise append ".npz" to other names
        (np.savez_compressed if compress else np.savez)(fh, **data)
    return len(frames)


class FrameRecorder:
    """Keeps every `every`-th frame (at most `max_frames`, the oldest dropped) and writes them with
    `save()`; the estimator worker feeds it in flight. Memory: ~1.2 MB per 640x480 frame."""

    def __init__(self, path: str | Path, rope_length: float, every: int = 10, max_frames: int = 300):
        if every < 1 or max_frames < 1:
            raise ValueError("FrameRecorder: every and max_frames must be >= 1")
        from collections import deque

        self.path, self.rope_length, self.every = Path(path), float(rope_length), int(every)
        self._frames: deque = deque(maxlen=int(max_frames))
        self._seen = 0

    def add(self, frame: Frame) -> None:
        if self._seen % self.every == 0:
            self._frames.append(frame)
        self._seen += 1

    def __len__(self) -> int:
        return len(self._frames)

    def save(self) -> int:
        """Write the kept frames (nothing when there are none); returns the count."""
        return write_npz(self.path, list(self._frames), self.rope_length) if self._frames else 0
