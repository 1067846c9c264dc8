"""EstimatorWorker: runs off the event loop's thread, hands estimates to asyncio, survives bad frames."""
import asyncio
import threading

import numpy as np
import pytest

from perception.pipeline import RopePipeline
from perception.sources.synthetic import SyntheticCamera, attachments_for, robot1_position
from perception.worker import EstimatorWorker, Latest

L = 2.8


def _frames(n):
    cam = SyntheticCamera()
    a1, a2 = attachments_for([0, 0, 0.1], 1.5, 0.2, L)
    T = cam.camera_pose(robot1_position(a1), 0.2)
    return [cam.render(T, a1, a2, L, t=k / 30, rng=k) for k in range(n)]


@pytest.mark.slow
async def test_worker_delivers_estimates_to_the_loop_from_its_own_thread():
    frames = _frames(3)
    bad = "garbage"  # a source yielding junk must not stop the worker
    loop = asyncio.get_running_loop()
    got, callback_threads, source_threads = [], set(), set()
    done = asyncio.Event()

    def on_estimate(est):
        got.append(est)
        callback_threads.add(threading.get_ident())
        if len(got) == 4:
            done.set()

    def source():
        for f in frames[:2]:
            source_threads.add(threading.get_ident())
            yield f
        yield bad
        yield frames[2]

    worker = EstimatorWorker(source(), RopePipeline(), loop=loop, callback=on_estimate)
    with worker:
        await asyncio.wait_for(done.wait(), timeout=60)  # the loop runs freely while frames are processed
    assert not worker.running
    assert callback_threads == {threading.get_ident()}  # callbacks run on the loop's thread
    assert len(source_threads) == 1 and threading.get_ident() not in source_threads  # frames on the worker's
    assert [e.ok for e in got] == [True, True, False, True]
    assert worker.frames == 4 and worker.errors == 0 and worker.error is None
    est, seq = worker.latest.get()
    assert seq == 4 and est.ok and abs(est.t - frames[2].t) < 1e-12


def test_latest_slot_waits_for_a_newer_value():
    slot = Latest()
    assert slot.get() == (None, 0)
    t = threading.Timer(0.05, slot.set, args=("x",))
    t.start()
    value, seq = slot.wait_newer(0, timeout=5.0)
    t.join()
    assert (value, seq) == ("x", 1)
    assert slot.wait_newer(1, timeout=0.01) == ("x", 1)  # timeout: unchanged


def test_worker_records_a_failing_source_and_stops():
    def source():
        yield from _frames(1)
        raise OSError("camera unplugged")

    worker = EstimatorWorker(source(), RopePipeline()).start()
    assert worker.join(10)
    assert not worker.running and isinstance(worker.error, OSError) and worker.frames == 1
    assert np.isfinite(worker.latest.get()[0].a)


@pytest.mark.slow
def test_worker_records_every_nth_frame_for_mission_estimate(tmp_path):
    from perception.sources.recorded import FrameRecorder, RecordedSource

    frames = _frames(5)
    rec = FrameRecorder(tmp_path / "flight.npz", L, every=2, max_frames=10)
    worker = EstimatorWorker(iter(frames), RopePipeline(), recorder=rec).start()
    assert worker.join(30)
    worker.stop()
    with RecordedSource(tmp_path / "flight.npz") as src:
        kept = list(src)
    assert [f.t for f in kept] == [frames[0].t, frames[2].t, frames[4].t] and src.rope_length == L
    assert np.array_equal(kept[1].depth, frames[2].depth)
