"""`mission estimate` and `mission record`: JSON lines, overlays, point clouds, file errors naming the key."""
import json

import cv2
import numpy as np
import open3d as o3d
import pytest

from mission.cli import main
from perception.sources.recorded import RecordedSource, write_npz
from perception.sources.synthetic import SyntheticCamera, attachments_for, robot1_position, true_shape

pytestmark = pytest.mark.slow  # real processes / MAVSDK / Zenoh sessions / flights

L = 2.8
KEYS = {"t", "a", "b", "c", "psi", "roll", "n_points", "ok", "ms"}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    cam = SyntheticCamera()
    frames, truths = [], []
    for k in range(3):
        a1, a2 = attachments_for([0.3 * k, 0, 0.1], 1.5, 0.4, L)
        frames.append(cam.render(cam.camera_pose(robot1_position(a1), 0.4), a1, a2, L, t=k / 30, rng=k,
                                 litter=[[0.3 * k + 0.3, 0.2, 0.0]]))
        truths.append(true_shape(a1, a2, L))
    path = tmp_path_factory.mktemp("rec") / "frames.npz"
    write_npz(path, frames, L)
    return path, frames, truths


def test_round_trip_keeps_every_field(recorded):
    path, frames, _ = recorded
    with RecordedSource(path) as src:
        assert len(src) == 3 and src.rope_length == L and src.depth_scale == 0.001
        for a, b in zip(src, frames):
            assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
            np.testing.assert_array_equal(a.T_world_camera, b.T_world_camera)
            np.testing.assert_array_equal(a.a1, b.a1)
            assert a.t == b.t


def test_estimate_prints_one_json_object_per_frame_and_writes_figures(recorded, tmp_path, capsys):
    path, _, truths = recorded
    rc = main(["estimate", str(path), "--overlay", str(tmp_path / "ov"), "--ply", str(tmp_path / "ply"), "--select", "0,2"])
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3
    for line, truth in zip(lines, truths):
        rec = json.loads(line)
        assert KEYS <= set(rec) and rec["ok"] and rec["n_points"] > 50
        assert abs(rec["a"] / truth["a"] - 1) < 0.05 and abs(rec["psi"] - truth["psi"]) < 0.01
        assert set(rec["filtered"]) == {"a", "b", "psi"}
    pngs = sorted((tmp_path / "ov").glob("*.png"))
    assert [p.name for p in pngs] == ["frame_00000.png", "frame_00002.png"]
    img = cv2.imread(str(pngs[0]))
    assert img is not None and img.shape[1] > 1000 and img.std() > 10
    cloud = o3d.io.read_point_cloud(str(tmp_path / "ply" / "frame_00000.ply"))
    assert len(cloud.points) == json.loads(lines[0])["n_points"]


def _npz_without(tmp_path, path, drop=None, **replace):
    data = dict(np.load(path))
    if drop:
        del data[drop]
    data.update(replace)
    out = tmp_path / "bad.npz"
    np.savez(out, **data)
    return out


@pytest.mark.parametrize("drop,replace,key", [
    ("a2", {}, "a2"),
    ("rope_length", {}, "rope_length"),
    (None, {"depth": np.zeros((3, 10, 10), np.uint16)}, "depth"),
    (None, {"rgb": np.zeros((3, 480, 640, 3), np.float32)}, "rgb"),
    (None, {"t": np.zeros(2)}, "t"),
])
def test_bad_files_exit_2_naming_the_key(recorded, tmp_path, capsys, drop, replace, key):
    bad = _npz_without(tmp_path, recorded[0], drop, **replace)
    assert main(["estimate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"bad.npz: {key}:" in err


def test_missing_file_bad_select_and_bad_config(recorded, tmp_path, capsys):
    assert main(["estimate", str(tmp_path / "nope.npz")]) == 2
    assert "file not found" in capsys.readouterr().err
    assert main(["estimate", str(recorded[0]), "--overlay", str(tmp_path), "--select", "7"]) == 2
    assert "frame 7 does not exist" in capsys.readouterr().err
    cfg = tmp_path / "robot1.yaml"
    cfg.write_text("perception:\n  gate: {ellipsoid_margn: 0.1}\n")
    assert main(["estimate", str(recorded[0]), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "perception.gate.ellipsoid_margn: unknown key (did you mean 'ellipsoid_margin'?)" in err


def test_record_synthetic_then_estimate(tmp_path, capsys):
    out = tmp_path / "synthetic.npz"
    rc = main(["record", "-o", str(out), "--frames", "2", "--separation", "1.6", "--yaw-deg", "-30",
               "--background", "grass", "--velocity", "0.5", "0", "0", "--misalign-px", "1"])
    assert rc == 0
    with RecordedSource(out) as src:
        frames = list(src)
    assert len(frames) == 2 and frames[1].t == pytest.approx(1 / 30)
    assert frames[1].a1[0] - frames[0].a1[0] == pytest.approx(0.5 / 30)
    capsys.readouterr()
    assert main(["estimate", str(out)]) == 0
    recs = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert all(r["ok"] and abs(r["psi"] + 0.5236) < 0.01 for r in recs)


def test_record_from_realsense_without_the_library_fails_clearly(tmp_path, caplog):
    rc = main(["record", "-o", str(tmp_path / "rs.npz"), "--source", "realsense",
               "--robot1", "0", "0", "1.5", "--robot2", "0", "-1.5", "1.5"])
    assert rc == 1
    assert "pyrealsense2 is not installed" in caplog.text or "cannot start the RealSense" in caplog.text
    assert not (tmp_path / "rs.npz").exists()
