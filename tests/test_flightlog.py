"""Flight log: readable by mcap's own readers, JSON-schema channels, never overwritten, and a
SIGKILL of the writer loses at most the last flush interval."""
import json
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from mission.flightlog import FlightLog, read_records

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_records_round_trip_through_mcap_reader_with_valid_json_schemas(tmp_path):
    written = []
    with FlightLog(tmp_path, prefix="robot1", metadata={"robot": 1, "plan": "abc"}) as log:
        for i in range(30):
            t = 1.7e9 + 0.02 * i
            tel = {"position": np.array([i, -0.5, 2.0]), "yaw": np.float64(0.1 * i), "mode": "OFFBOARD",
                   "armed": True, "battery_percent": None if i == 3 else 80.0 - i}
            log.log("telemetry", t, tel)
            written.append(("telemetry", t, tel))
            if i % 10 == 0:
                ev = {"kind": "state", "state": "executing", "reasons": ["a", "b"]}
                log.log("events", t, ev)
                written.append(("events", t, ev))
        path = log.path
    assert path.parent == tmp_path and path.name.startswith("robot1-") and path.suffix == ".mcap"

    with open(path, "rb") as f:
        reader = make_reader(f)          # the seeking reader: the file has a complete summary
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(written)
        got = [(c.topic, m.log_time, json.loads(m.data), s) for s, c, m in reader.iter_messages(log_time_order=False)]
        meta = list(reader.iter_metadata())
    assert [(m.name, m.metadata) for m in meta] == [("run", {"robot": "1", "plan": "abc"})]
    assert len(got) == len(written)
    for (topic, t, rec), (gtopic, gns, grec, schema) in zip(written, got):
        assert gtopic == topic and gns == round(t * 1e9)
        assert schema.encoding == "jsonschema"
        jsonschema.Draft202012Validator.check_schema(json.loads(schema.data))
        jsonschema.validate(grec, json.loads(schema.data))
        expect = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in rec.items()}
        assert grec == expect                # JSON keeps floats exactly (shortest repr)
    with open(path, "rb") as f:
        channels = {c.topic: c.message_encoding for c in make_reader(f).get_summary().channels.values()}
    assert channels == {"telemetry": "json", "events": "json"}


def test_a_new_run_never_overwrites_an_old_log(tmp_path):
    with FlightLog(tmp_path, prefix="r", wall_time=1.7e9) as a:
        a.log("x", 1.0, {"v": 1})
    first = a.path.read_bytes()
    with FlightLog(tmp_path, prefix="r", wall_time=1.7e9) as b:   # same second: name clash
        b.log("x", 2.0, {"v": 2})
    with FlightLog(a.path) as c:                                   # explicit file name that exists
        c.log("x", 3.0, {"v": 3})
    assert len({a.path, b.path, c.path}) == 3
    assert a.path.read_bytes() == first
    assert [r for _, _, r in read_records(b.path)] == [{"v": 2}]
    assert [r for _, _, r in read_records(c.path)] == [{"v": 3}]


def test_non_finite_numbers_are_logged_as_null(tmp_path):
    with FlightLog(tmp_path / "a.mcap") as log:
        log.log("x", 0.0, {"v": float("nan"), "w": [1.0, float("inf")]})
    assert [r for _, _, r in read_records(log.path)] == [{"v": None, "w": [1.0, None]}]


CHILD = textwrap.dedent("""
    import sys, time
    from mission.flightlog import FlightLog
    clock = [0.0]
    log = FlightLog(sys.argv[1], prefix="kill", flush_interval=0.5, monotonic=lambda: clock[0])
    n = int(sys.argv[2])
    for i in range(n):
        clock[0] = 0.02 * i                  # 50 Hz on the writer's own (simulated) clock
        log.log("telemetry", 1.7e9 + 0.02 * i, {"seq": i, "position": [0.02 * i, 0.0, 2.0]})
        if i == n // 2:
            log.log("events", 1.7e9 + 0.02 * i, {"kind": "abort", "reason": "test", "seq": i})
    print(n, flush=True)
    if sys.argv[3] == "wait":
        time.sleep(60)                       # killed here
    else:
        while True:                          # killed somewhere in the middle of writing
            i += 1
            clock[0] = 0.02 * i
            log.log("telemetry", 1.7e9 + 0.02 * i, {"seq": i, "position": [0.0, 0.0, 2.0]})
""")


def _kill_child(tmp_path, n, mode):
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path), str(n), mode],
                            cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert int(proc.stdout.readline()) == n
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
    (path,) = tmp_path.glob("kill-*.mcap")
    return list(read_records(path))


@pytest.mark.slow
def test_sigkill_loses_at_most_the_last_flush_interval(tmp_path):
    n = 200
    records = _kill_child(tmp_path, n, "wait")
    seqs = [r["seq"] for topic, _, r in records if topic == "telemetry"]
    assert seqs == list(range(len(seqs)))                       # a clean prefix, in order
    last_t = 0.02 * (n - 1)
    lost = last_t - 0.02 * seqs[-1]
    assert lost <= 1.0                                          # the bound
    assert lost <= 0.5 + 0.02 + 1e-9                            # flush_interval + one record
    aborts = [r for topic, _, r in records if topic == "events"]
    assert aborts == [{"kind": "abort", "reason": "test", "seq": n // 2}]   # urgent: written at once


@pytest.mark.slow
def test_sigkill_while_writing_leaves_a_readable_prefix(tmp_path):
    records = _kill_child(tmp_path, 400, "spin")
    seqs = [r["seq"] for topic, _, r in records if topic == "telemetry"]
    assert len(seqs) >= 400 - 26 and seqs == list(range(len(seqs)))


def test_the_periodic_fsync_runs_off_the_loggers_thread_and_its_error_is_reported(tmp_path, monkeypatch):
    """An fsync on a busy disk (or an SD card) can take a second: in the tick it stalled the control
    loop 0.99 s. It runs in a thread of its own; a failed fsync ends the log with the error named."""
    import os
    import threading

    real_fsync, calls, release = os.fsync, [], threading.Event()

    def slow_fsync(fd):
        calls.append(threading.current_thread())
        release.wait(10.0)           # a disk that takes its time
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", slow_fsync)
    clock = [0.0]
    with FlightLog(tmp_path / "a.mcap", fsync_interval=5.0, monotonic=lambda: clock[0]) as flog:
        flog.log("telemetry", 1.0, {"x": 1.0})
        clock[0] = 6.0
        flog.flush()                 # returns while the fsync still waits
        assert len(calls) == 1 and calls[0] is not threading.current_thread()
        clock[0] = 12.0
        flog.flush()                 # one fsync at a time
        assert len(calls) == 1
        release.set()
    assert flog.error is None and [r for r in read_records(tmp_path / "a.mcap") if r[0] == "telemetry"]

    def failing_fsync(fd):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "fsync", failing_fsync)
    clock[0] = 0.0
    flog = FlightLog(tmp_path / "b.mcap", fsync_interval=5.0, monotonic=lambda: clock[0])
    errors = []
    flog.on_error = errors.append
    clock[0] = 6.0
    flog.flush()
    flog._fsync_thread.join()
    flog.flush()
    assert flog.error is not None and "Input/output error" in flog.error and errors == [flog.error]
    monkeypatch.setattr(os, "fsync", real_fsync)
    flog.close()
