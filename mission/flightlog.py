"""The flight log of one run: an MCAP file with JSON channels that Foxglove opens directly.

    with FlightLog(cfg.log_dir, prefix="robot1") as log:       # logs/robot1-20261214T154217Z.mcap
        log.log("telemetry", now, {"position": [x, y, z], "flight_mode": "OFFBOARD", ...})

- One channel per topic, message encoding ``json``, with a JSON Schema (``jsonschema`` encoding)
  inferred from the topic's first record (or given with `schema=`), so Foxglove's plots and
  message paths know the fields. ``t`` (s, wall clock) becomes the MCAP log/publish time in ns.
- Foxglove's well-known schemas next to them (`log_message`, and a `mirror` that derives them from
  the records: `mission.foxglove_scene`): frame transforms, geographic fixes, the rope and the plan
  as scene entities, protobuf-encoded by Foxglove's SDK, so its 3D and Map panels show the flight.
- Crash safety: the writer is chunked; every `flush_interval` s (default 0.5 s), and at once for
  the urgent topics (state changes, events/aborts), the open chunk is closed, written and the file
  flushed to the OS. A crash or SIGKILL of the process therefore loses at most the records of the
  last `flush_interval` s (an OS crash or power loss can lose more: no fsync at every flush, which
  would wear a Pi's SD card; `fsync_interval` sets a slower fsync). A truncated log has no summary:
  mcap's readers and Foxglove read it linearly up to the last complete chunk (``mcap recover``
  from the mcap CLI rewrites it with an index).
- One file per run, never overwritten: given a directory, the name is
  ``<prefix>-<UTC time>.mcap``; an existing name gets ``-1``, ``-2``, ... (the file is opened with
  O_EXCL, so two runners cannot share one).
- The writer does not consult the clock for record times (those are arguments); the flush schedule
  uses `time.monotonic` (an I/O shell concern, not the core's).
- A write error (disk full, file-size limit, read-only or vanished medium: any OSError) never
  propagates: the log stops writing for good, `error` says why (naming the file), `on_error(error)`
  is called once (the runner then holds and publishes the abort), and later `log` calls are dropped.
  What was flushed before stays readable with `read_records`.

Requires mcap >= 1.6 (``Writer.flush``).
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Optional

import numpy as np
from mcap.writer import CompressionType, Writer

#: Topics whose records are flushed to the file at once (rare and important).
URGENT_TOPICS = frozenset({"state", "events"})


def _jsonable(value: Any) -> Any:
    """numpy scalars/arrays, tuples and enums -> plain JSON; NaN/inf -> None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, str) or value is None:
        return value
    if hasattr(value, "value") and isinstance(value.value, (str, int)):  # enums
        return value.value
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot log a {type(value).__name__} as JSON")


def infer_schema(record: Any) -> dict:
    """A JSON Schema describing `record` (already JSON-able): types of its fields, recursively.

    Numbers and strings may also be null (NaN is logged as null; readings can be missing); fields
    that are None in the first record may later hold anything, so they get no type.
    """
    if isinstance(record, dict):
        return {"type": "object", "properties": {k: infer_schema(v) for k, v in record.items()}}
    if isinstance(record, list):
        return {"type": "array", "items": infer_schema(record[0])} if record else {"type": "array"}
    if isinstance(record, bool):
        return {"type": "boolean"}
    if isinstance(record, (int, float)):
        return {"type": ["number", "null"]}
    if isinstance(record, str):
        return {"type": ["string", "null"]}
    return {}


def run_log_path(directory: Path, prefix: str, wall_time: float) -> Path:
    """``<directory>/<prefix>-YYYYmmddTHHMMSSZ.mcap`` for the UTC time `wall_time` (unix s)."""
    stamp = _dt.datetime.fromtimestamp(wall_time, _dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return Path(directory) / f"{prefix}-{stamp}.mcap"


def _open_exclusive(path: Path):
    """Open `path` for writing without ever replacing a file: on a clash try path-1, path-2, ..."""
    path.parent.mkdir(parents=True, exist_ok=True)
    stem, suffix = path.stem, path.suffix or ".mcap"
    for i in range(0, 10000):
        candidate = path if i == 0 else path.with_name(f"{stem}-{i}{suffix}")
        try:
            return candidate, open(candidate, "xb")
        except FileExistsError:
            continue
    raise FileExistsError(f"no free log name next to {path}")


class FlightLog:
    """MCAP flight log writer (context manager). Not thread-safe: log from one thread (the loop)."""

    def __init__(self, path: str | Path, *, prefix: str = "run", flush_interval: float = 0.5,
                 fsync_interval: Optional[float] = 5.0, metadata: Optional[dict] = None,
                 monotonic: Callable[[], float] = time.monotonic, wall_time: Optional[float] = None,
                 mirror: Any = None):
        """`path`: a directory (a timestamped file is created in it) or a ``.mcap`` file name.
        `mirror`: a `mission.foxglove_scene.FoxgloveMirror` (or anything with its ``on_record``) whose
        Foxglove messages are written next to each JSON record."""
        path = Path(path)
        if path.suffix != ".mcap":
            path = run_log_path(path, prefix, time.time() if wall_time is None else wall_time)
        self.path, self._file = _open_exclusive(path)
        self._writer = Writer(self._file, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="litter-rope flightlog")
        self._channels: dict[str, int] = {}
        self._fox_channels: dict[str, int] = {}
        self._fox_schemas: dict[str, int] = {}
        self.mirror = mirror
        self._flush_interval = flush_interval
        self._fsync_interval = fsync_interval
        self._monotonic = monotonic
        self._last_flush = self._last_fsync = monotonic()
        self._pending = 0
        self._closed = False
        # fsync off the loop: on a busy disk (or a Pi's SD card) one fsync can take a second, and in
        # the tick it stalled the control loop 0.99 s (CI's real-time flight); its error is raised by
        # the next flush
        self._fsync_thread: Optional[threading.Thread] = None
        self._fsync_error: Optional[OSError] = None
        #: why writing stopped (an OSError's message naming the file), None while it works
        self.error: Optional[str] = None
        #: called once with `error` when a write fails (set by the runner)
        self.on_error: Optional[Callable[[str], None]] = None
        if metadata:
            self.metadata("run", metadata)

    # -- writing -------------------------------------------------------------------------------
    def channel(self, topic: str, schema: Optional[dict] = None, example: Any = None) -> int:
        """The channel id of `topic`, registering it (with `schema` or one inferred from `example`)."""
        if topic in self._channels:
            return self._channels[topic]
        if schema is None:
            schema = infer_schema(_jsonable(example) if example is not None else {})
        schema = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": topic, **schema}
        sid = self._writer.register_schema(name=topic, encoding="jsonschema",
                                           data=json.dumps(schema).encode())
        cid = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self._channels[topic] = cid
        return cid

    def _failed(self, exc: OSError) -> None:
        """A write failed: stop writing for good, keep what is on disk, tell `on_error` once."""
        if self.error is not None:
            return
        self.error = f"cannot write the flight log {self.path}: {exc.strerror or exc}"
        self._closed = True
        try:
            self._file.close()
        except OSError:
            pass                  # the buffered tail that could not be written is lost, nothing more
        if self.on_error is not None:
            self.on_error(self.error)

    def log(self, topic: str, t: float, record: dict) -> None:
        """Write one record on `topic` at wall time `t` (s since the unix epoch); dropped after a
        write error (`error`)."""
        if self.error is not None:
            return
        if self._closed:
            raise ValueError("flight log is closed")
        data = _jsonable(record)
        try:
            cid = self.channel(topic, example=data)
            ns = int(round(t * 1e9))
            self._writer.add_message(channel_id=cid, log_time=ns, publish_time=ns,
                                     data=json.dumps(data, separators=(",", ":")).encode())
        except OSError as exc:    # the writer wrote a full chunk
            self._failed(exc)
            return
        self._pending += 1
        if self.mirror is not None:
            for fox_topic, message in self.mirror.on_record(topic, t, data):
                self.log_message(fox_topic, t, message)
        if topic in URGENT_TOPICS:
            self.flush()
        else:
            self.maybe_flush()

    def log_message(self, topic: str, t: float, message: Any) -> None:
        """Write a message of Foxglove's SDK (`foxglove.messages`, e.g. FrameTransform) on `topic` at
        wall time `t` [s]: protobuf encoding, its schema (a FileDescriptorSet) taken from the SDK,
        so Foxglove's 3D and Map panels decode it as their own. Dropped after a write error (`error`)."""
        if self.error is not None:
            return
        if self._closed:
            raise ValueError("flight log is closed")
        try:
            cid = self._fox_channels.get(topic)
            if cid is None:
                schema = message.get_schema()
                sid = self._fox_schemas.get(schema.name)
                if sid is None:
                    sid = self._writer.register_schema(name=schema.name, encoding=schema.encoding,
                                                       data=bytes(schema.data))
                    self._fox_schemas[schema.name] = sid
                cid = self._writer.register_channel(topic=topic, message_encoding=schema.encoding, schema_id=sid)
                self._fox_channels[topic] = cid
            ns = int(round(t * 1e9))
            self._writer.add_message(channel_id=cid, log_time=ns, publish_time=ns, data=bytes(message.encode()))
        except OSError as exc:    # the writer wrote a full chunk
            self._failed(exc)
            return
        self._pending += 1
        self.maybe_flush()

    def log_many(self, t: float, records: Iterable[tuple[str, dict]]) -> None:
        """Write (topic, record) pairs, e.g. a runner `Decision.log`, all at time t."""
        for topic, record in records:
            self.log(topic, t, record)

    def metadata(self, name: str, data: dict) -> None:
        """A key/value metadata record (values become strings), e.g. the config and the plan digest."""
        if self.error is not None:
            return
        try:
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        except OSError as exc:
            self._failed(exc)
            return
        self.flush()

    def maybe_flush(self) -> None:
        """Flush when `flush_interval` has passed; the shell may call it when idle."""
        if self._pending and self._monotonic() - self._last_flush >= self._flush_interval:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS (survives a kill of this process)."""
        if self._closed:
            return
        try:
            self._writer.flush()
            self._pending = 0
            now = self._monotonic()
            self._last_flush = now
            if self._fsync_error is not None:
                raise self._fsync_error
            if (self._fsync_interval is not None and now - self._last_fsync >= self._fsync_interval
                    and not (self._fsync_thread is not None and self._fsync_thread.is_alive())):
                self._last_fsync = now
                self._fsync_thread = threading.Thread(target=self._fsync, args=(self._file.fileno(),),
                                                      name="flightlog-fsync", daemon=True)
                self._fsync_thread.start()
        except OSError as exc:
            self._failed(exc)

    def _fsync(self, fd: int) -> None:
        try:
            os.fsync(fd)
        except OSError as exc:
            self._fsync_error = exc

    def close(self) -> None:
        """Write the summary (index, statistics) and close the file."""
        if self._closed:
            return
        self._closed = True
        if self._fsync_thread is not None:
            self._fsync_thread.join()     # the file stays open until its last background fsync ends
        try:
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as exc:
            self._closed = False
            self._failed(exc)
        finally:
            if not self._file.closed:
                self._file.close()

    def __enter__(self) -> "FlightLog":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


def read_records(path: str | Path) -> Iterable[tuple[str, float, dict]]:
    """(topic, t s, record) of a flight log in file order, also of one cut short by a crash.

    Uses mcap's linear reader (a truncated file has no summary to seek with) and stops at the end
    of the last complete record. Only the JSON channels (our records); Foxglove's protobuf channels
    (`log_message`) are for Foxglove.
    """
    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader

    with open(path, "rb") as f:
        try:
            for _schema, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                if channel.message_encoding != "json":
                    continue
                yield channel.topic, message.log_time * 1e-9, json.loads(message.data)
        except EndOfFile:
            return


__all__ = ["FlightLog", "URGENT_TOPICS", "infer_schema", "read_records", "run_log_path"]
