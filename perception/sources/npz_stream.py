"""Recorded frames streamed to disk: the DESIGN.md §8 ``.npz`` layout with bounded memory, all or nothing.

    with NpzStreamWriter("frames.npz", rope_length=2.8) as rec:    # nothing at frames.npz yet
        for frame in camera:
            rec.add(frame)                                       # to disk at once, ~0 B kept per frame
    # here frames.npz exists, complete; after an exception or Ctrl-C it does not (and no part of it)

Same file as `perception.sources.recorded.write_npz` writes (keys ``rgb``, ``depth``, ``depth_scale``,
``K``, ``T_world_camera``, ``a1``, ``a2``, ``t``, ``rope_length``; zip-deflated), read back by
`RecordedSource`. How: each frame's image bytes are appended to two raw spill files next to the
output; the small per-frame arrays stay in memory (~200 B a frame); on `close()` the .npz is
assembled in a hidden temporary file — for each big array a ``.npy`` header (`numpy.lib.format`,
shape known only now) followed by the spill file copied in 4 MiB chunks — fsynced, and renamed over
the output (`os.replace`, atomic on POSIX). Memory stays at one frame plus a chunk whatever the
count; the disk needs about twice the uncompressed size while closing.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Optional

import numpy as np

CHUNK = 4 << 20


class NpzStreamWriter:
    """Append `Frame`s (perception.sources.Frame) to a recording written atomically on `close()`."""

    def __init__(self, path: str | Path, rope_length: float, compress: bool = True):
        self.path = Path(path)
        self.rope_length = float(rope_length)
        self.compress = compress
        folder = self.path.parent if str(self.path.parent) else Path(".")
        self._dir = tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".part", dir=folder)
        self._rgb = open(os.path.join(self._dir, "rgb.raw"), "wb")
        self._depth = open(os.path.join(self._dir, "depth.raw"), "wb")
        self._small: dict[str, list] = {"T_world_camera": [], "a1": [], "a2": [], "t": []}
        self._shape: Optional[tuple] = None
        self._K: Optional[np.ndarray] = None
        self._depth_scale = 0.001
        self.count = 0
        self.bytes = 0              # uncompressed image bytes written so far
        self._done = False

    def add(self, frame) -> None:
        """Write one frame (same image size as the first) to the spill files."""
        rgb = np.ascontiguousarray(frame.rgb, dtype=np.uint8)
        depth = np.ascontiguousarray(frame.depth, dtype=np.uint16)
        if self._shape is None:
            self._shape = (rgb.shape, depth.shape)
            self._K = np.asarray(frame.K, float)
            self._depth_scale = float(frame.depth_scale)
        elif (rgb.shape, depth.shape) != self._shape:
            raise ValueError(f"frame {self.count} has another size than frame 0")
        self._rgb.write(rgb.tobytes())
        self._depth.write(depth.tobytes())
        self._small["T_world_camera"].append(np.asarray(frame.T_world_camera, float))
        self._small["a1"].append(np.asarray(frame.a1, float))
        self._small["a2"].append(np.asarray(frame.a2, float))
        self._small["t"].append(float(frame.t))
        self.count += 1
        self.bytes += rgb.nbytes + depth.nbytes

    def close(self) -> Path:
        """Assemble the .npz and move it into place; returns its path. No frame: ValueError, no file."""
        if self._done:
            return self.path
        try:
            if self.count == 0:
                raise ValueError("no frames to write")
            self._rgb.close()
            self._depth.close()
            tmp = os.path.join(self._dir, "out.npz")
            method = zipfile.ZIP_DEFLATED if self.compress else zipfile.ZIP_STORED
            with zipfile.ZipFile(tmp, "w", compression=method, allowZip64=True) as z:
                (rgb_shape, depth_shape) = self._shape
                self._big(z, "rgb", np.uint8, (self.count, *rgb_shape), "rgb.raw")
                self._big(z, "depth", np.uint16, (self.count, *depth_shape), "depth.raw")
                small = {"depth_scale": np.float64(self._depth_scale), "K": self._K,
                         "T_world_camera": np.stack(self._small["T_world_camera"]),
                         "a1": np.stack(self._small["a1"]), "a2": np.stack(self._small["a2"]),
                         "t": np.array(self._small["t"], float), "rope_length": np.float64(self.rope_length)}
                for key, arr in small.items():
                    with z.open(f"{key}.npy", "w", force_zip64=True) as f:
                        np.lib.format.write_array(f, np.asanyarray(arr), allow_pickle=False)
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
            return self.path
        finally:
            self._done = True
            self._cleanup()

    def abort(self) -> None:
        """Drop everything written so far: no output file, no spill files."""
        self._done = True
        self._cleanup()

    def _big(self, z: zipfile.ZipFile, key: str, dtype, shape: tuple, spill: str) -> None:
        header = {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False, "shape": shape}
        with z.open(f"{key}.npy", "w", force_zip64=True) as out, open(os.path.join(self._dir, spill), "rb") as src:
            np.lib.format.write_array_header_1_0(out, header)
            while chunk := src.read(CHUNK):
                out.write(chunk)

    def _cleanup(self) -> None:
        for f in (self._rgb, self._depth):
            with contextlib.suppress(Exception):
                f.close()
        for name in ("rgb.raw", "depth.raw", "out.npz"):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(os.path.join(self._dir, name))
        with contextlib.suppress(OSError):
            os.rmdir(self._dir)

    def __enter__(self) -> "NpzStreamWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
