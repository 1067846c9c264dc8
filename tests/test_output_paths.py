"""Output that survives mistakes: every output path is checked before work starts (exit 2 naming it),
and `mission record` streams frames to disk with bounded memory, all or nothing (Ctrl-C leaves no file).

The paths that cannot be written are the kernel's, not ours: /proc refuses to create anything even
for root (these tests may run as root, for whom permission bits mean nothing)."""
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mission.cli import main
from mission.outputs import atomic_file, writable_dir, writable_file
from perception.sources.npz_stream import NpzStreamWriter
from perception.sources.recorded import RecordedSource, write_npz
from planner.validate import InputError

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "tests" / "data" / "sim_channel_short.yaml"


@pytest.fixture(scope="module")
def frames_file(tmp_path_factory):
    """Three small random RGB-D frames in the recorded layout (their content does not matter here)."""
    from perception.sources import Frame

    rng = np.random.default_rng(0)
    frames = [Frame(rgb=rng.integers(0, 255, (48, 64, 3), dtype=np.uint8),
                    depth=rng.integers(0, 3000, (48, 64), dtype=np.uint16), depth_scale=0.001,
                    K=np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]]), T_world_camera=np.eye(4),
                    a1=np.array([0.0, 0.7, 1.9]), a2=np.array([0.0, -0.7, 1.9]), t=k / 30) for k in range(3)]
    path = tmp_path_factory.mktemp("rec") / "frames.npz"
    write_npz(path, frames, 2.8)
    return path


def _fails_naming(capsys, argv: list[str], *names: str) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    for name in names:
        assert name in err, (name, err)


def test_estimate_refuses_overlay_and_ply_folders_it_cannot_write(frames_file, capsys):
    _fails_naming(capsys, ["estimate", str(frames_file), "--overlay", "/proc/nope"], "--overlay", "/proc/nope")
    _fails_naming(capsys, ["estimate", str(frames_file), "--ply", str(frames_file)], "--ply", str(frames_file),
                  "is a file")


def test_log_refuses_a_plots_path_that_is_a_file(frames_file, tmp_path, capsys):
    log = tmp_path / "robot1.mcap"
    log.write_bytes(b"")
    _fails_naming(capsys, ["log", str(log), "--plots", str(frames_file)], "--plots", str(frames_file))


def test_record_refuses_an_unwritable_path_or_a_folder_before_the_camera_opens(tmp_path, capsys):
    _fails_naming(capsys, ["record", "-o", "/proc/nope/f.npz"], "--output", "/proc/nope")
    _fails_naming(capsys, ["record", "-o", str(tmp_path)], "--output", str(tmp_path), "is a folder")


def test_simulate_refuses_an_out_that_is_a_file_before_flying(frames_file, capsys):
    t = time.monotonic()
    _fails_naming(capsys, ["simulate", str(SCENARIO), "--fast", "--out", str(frames_file)], "--out",
                  str(frames_file), "is a file")
    assert time.monotonic() - t < 20                 # refused up front, not after the flight


def test_run_refuses_a_log_dir_it_cannot_write(tmp_path, capsys):
    cfg = (ROOT / "config" / "robot2-sim.yaml").read_text().replace("log_dir: ../out/logs", "log_dir: /proc/nope/logs")
    path = tmp_path / "robot2.yaml"
    path.write_text(cfg)
    _fails_naming(capsys, ["run", str(path), "--connect-timeout", "1"], "log_dir", "/proc/nope/logs", str(path))


def test_the_shipped_log_dir_is_a_normal_users(tmp_path, monkeypatch):
    from mission.config import RobotConfig

    monkeypatch.setenv("HOME", str(tmp_path))
    for i in (1, 2):
        cfg = RobotConfig.load(ROOT / "config" / f"robot{i}.yaml")
        assert cfg.log_dir == tmp_path / "litter" / "logs"
        assert writable_dir(cfg.log_dir, "log_dir").is_dir()


def test_writable_helpers_name_the_cause(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(InputError, match="--x: .*is a file, not a folder"):
        writable_dir(f, "--x")
    with pytest.raises(InputError, match="cannot create the folder /proc/a"):
        writable_dir("/proc/a/b", "--x")
    with pytest.raises(InputError, match="is a folder; give a file name"):
        writable_file(tmp_path, "--x")
    assert writable_file(tmp_path / "new" / "f.npz", "--x") == tmp_path / "new" / "f.npz"
    assert not (tmp_path / "new" / "f.npz").exists()


def test_atomic_file_leaves_the_old_file_or_the_new_one(tmp_path):
    path = tmp_path / "out.json"
    path.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_file(path, "w") as f:
            f.write("half")
            raise KeyboardInterrupt
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]
    with atomic_file(path, "w") as f:
        f.write("new")
    assert path.read_text() == "new"


def test_streamed_recording_is_the_same_file_as_write_npz(frames_file, tmp_path):
    with RecordedSource(frames_file) as src:
        frames = list(src)
    write_npz(tmp_path / "a.npz", frames, 2.8)
    with NpzStreamWriter(tmp_path / "b.npz", 2.8) as rec:
        for fr in frames:
            rec.add(fr)
    assert rec.count == 3
    za, zb = np.load(tmp_path / "a.npz"), np.load(tmp_path / "b.npz")
    assert set(za.files) == set(zb.files)
    for k in za.files:
        assert za[k].dtype == zb[k].dtype and np.array_equal(za[k], zb[k]), k
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz", "b.npz"]     # no spill files left


def test_a_failed_stream_leaves_nothing(frames_file, tmp_path):
    with RecordedSource(frames_file) as src:
        frame = next(iter(src))
    with pytest.raises(RuntimeError):
        with NpzStreamWriter(tmp_path / "c.npz", 2.8) as rec:
            rec.add(frame)
            raise RuntimeError("camera died")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_ctrl_c_in_record_leaves_no_file_and_memory_stays_bounded(tmp_path):
    """A real `mission record` process: a progress line while it streams, its memory does not grow
    with the frames written, and SIGINT (Ctrl-C) leaves neither the output nor a part of it."""
    import psutil

    out = tmp_path / "frames.npz"
    proc = subprocess.Popen([sys.executable, "-m", "mission", "record", "-o", str(out), "--frames", "100"],
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        ps = psutil.Process(proc.pid)
        rss, lines = [], []
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            if line.startswith("record "):
                lines.append(line)
                rss.append(ps.memory_info().rss)
            if len(lines) >= 5:          # 5 progress lines (every 10 %): 50 frames (~75 MB raw) streamed
                break
        assert len(lines) >= 5, lines
        assert "50/100 frames" in lines[-1]
        assert rss[-1] - rss[0] < 30e6, rss        # held in memory: 40 frames x 1.5 MB = 60 MB more
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert list(tmp_path.iterdir()) == [], list(tmp_path.iterdir())
