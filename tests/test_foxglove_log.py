"""Logs Foxglove can show: flight logs and sim.mcap carry Foxglove's well-known schemas.

Checked the way Foxglove reads a file: the MCAP's schema names must be Foxglove's
(https://docs.foxglove.dev/docs/visualization/message-schemas: foxglove.FrameTransform,
foxglove.LocationFix, foxglove.SceneUpdate) and every message decodes with the protobuf
FileDescriptorSet stored in the file itself (mcap-protobuf-support's decoder, independent of the SDK
that wrote it)."""
import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from mission.flightlog import FlightLog, read_records
from mission.foxglove_scene import FoxgloveMirror, parabola_world
from mission.frames import GeoPoint, geodetic_to_world

ROOT = Path(__file__).resolve().parents[1]
ORIGIN = GeoPoint(37.4125, -6.0011, 10.0)
FOXGLOVE = {"/tf": "foxglove.FrameTransform", "/robot1/fix": "foxglove.LocationFix",
            "/scene/rope_estimate": "foxglove.SceneUpdate", "/scene/plan": "foxglove.SceneUpdate"}


def decoded(path: Path) -> dict[str, list]:
    """topic -> [(log time s, schema name, decoded protobuf message)] of the protobuf channels."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics = [c.topic for c in reader.get_summary().channels.values() if c.message_encoding == "protobuf"]
        for schema, channel, message, msg in reader.iter_decoded_messages(topics=topics, log_time_order=True):
            assert schema.encoding == "protobuf"
            out.setdefault(channel.topic, []).append((message.log_time * 1e-9, schema.name, msg))
    return out


class _Plan:
    """The parts of planner.plan.Plan the mirror draws (a straight 10 s pass)."""
    duration, attach_offset = 10.0, 0.12
    hook = np.array([[0.0, 0.0, 0.5], [5.0, 0.0, 0.5]])

    def robot(self, i):
        y = 0.75 if i == 1 else -0.75
        return type("R", (), {"sample": staticmethod(lambda t: (np.array([0.5 * t, y, 2.0]), None, 0.0))})()


def test_a_flight_log_carries_foxglove_frames_fixes_rope_and_plan(tmp_path):
    plan = _Plan()
    mirror = FoxgloveMirror(1, ORIGIN, plan=lambda: plan, T_body_camera=np.eye(4))
    with FlightLog(tmp_path / "robot1.mcap", mirror=mirror) as log:
        for k in range(50):
            t = 1.8e9 + 0.02 * k
            log.log("telemetry", t, {"position": [0.01 * k, 0.75, 2.0], "yaw": math.pi / 2, "flight_mode": "OFFBOARD"})
            log.log("peer", t, {"position": [0.01 * k, -0.75, 2.0], "yaw": math.pi / 2})
            log.log("estimate", t, {"t": t, "a": 1.0, "b": 1.5, "c": 0.0, "psi": 0.0, "ok": True})   # ψ of A1 -> A2 along -y
    got = decoded(tmp_path / "robot1.mcap")
    for topic, name in FOXGLOVE.items():
        assert topic in got and {s for _, s, _ in got[topic]} == {name}, topic
    # our own JSON records are still there, and read_records skips Foxglove's channels
    assert {t for t, _, _ in read_records(tmp_path / "robot1.mcap")} == {"telemetry", "peer", "estimate"}

    tf = [m for _, _, m in got["/tf"]]
    body = [m for m in tf if m.child_frame_id == "robot1"]
    cam = [m for m in tf if m.child_frame_id == "robot1_camera"]
    assert 16 <= len(body) <= 21 and all(m.parent_frame_id == "world" for m in body)   # <= 20 Hz
    assert len(cam) == 1                                                               # the mount: 1 Hz
    last = body[-1]
    t_last = last.timestamp.seconds + last.timestamp.nanos * 1e-9
    k_last = round((t_last - 1.8e9) / 0.02)
    assert (last.translation.x, last.translation.y, last.translation.z) == pytest.approx((0.01 * k_last, 0.75, 2.0))
    assert 2 * math.atan2(last.rotation.z, last.rotation.w) == pytest.approx(math.pi / 2)   # the yaw
    assert cam[0].parent_frame_id == "robot1" and cam[0].rotation.w == pytest.approx(1.0)
    # the Map panel's fix is the telemetry position on WGS-84 (at most 5 Hz)
    fixes = got["/robot1/fix"]
    assert 2 <= len(fixes) <= 6
    t_fix, _, fix = fixes[-1]
    p = geodetic_to_world(GeoPoint(fix.latitude, fix.longitude, fix.altitude), ORIGIN)
    assert np.asarray(p) == pytest.approx([0.01 * round((t_fix - 1.8e9) / 0.02), 0.75, 2.0], abs=1e-6)
    assert fix.timestamp.seconds + fix.timestamp.nanos * 1e-9 == pytest.approx(t_fix, abs=1e-6)
    # the plan once, as three line strips in world
    assert len(got["/scene/plan"]) == 1
    ents = got["/scene/plan"][0][2].entities
    assert [e.id for e in ents] == ["plan/robot1", "plan/robot2", "plan/hook"]
    assert all(e.frame_id == "world" and len(e.lines[0].points) >= 2 for e in ents)
    # the estimated rope goes from A1 (robot 1 - z_att) to A2 (the peer - z_att)
    rope = got["/scene/rope_estimate"][-1][2].entities[0].lines[0].points
    ends = np.array([[rope[0].x, rope[0].y, rope[0].z], [rope[-1].x, rope[-1].y, rope[-1].z]])
    np.testing.assert_allclose(ends[:, 1:], [[0.75, 1.88], [-0.75, 1.88]], atol=1e-9)
    assert ends[0, 0] == pytest.approx(ends[1, 0])
    assert 8 <= len(got["/scene/rope_estimate"]) <= 11                                 # <= 10 Hz


def test_parabola_world_is_the_estimate_of_frame_P():
    """z = a y² + b y in P (origin A1, ψ): with b = a·d both ends sit at A1's height and the sag is a d²/4."""
    a1, d, a = np.array([1.0, 2.0, 3.0]), 1.5, 0.8
    pts = parabola_world(a, a * d, 0.0, a1, d, n=41)
    np.testing.assert_allclose(pts[0], a1)
    np.testing.assert_allclose(pts[-1], a1 + [0.0, -d, 0.0], atol=1e-12)
    assert pts[20, 2] == pytest.approx(a1[2] - a * d ** 2 / 4)


@pytest.mark.slow
def test_a_simulated_flight_writes_foxglove_schemas_on_the_robot_logs_time_axis(tmp_path):
    """`mission simulate --fast` (field configs): sim.mcap opens with Foxglove's schemas, each decodes."""
    from mission.cli import main

    out = tmp_path / "sim"
    main(["simulate", str(ROOT / "tests" / "data" / "sim_channel_short.yaml"), "--fast", "--no-camera",
          "--no-figures", "--no-progress", "--out", str(out)])
    got = decoded(out / "sim.mcap")
    names = {topic: {s for _, s, _ in v} for topic, v in got.items()}
    assert names["/tf"] == {"foxglove.FrameTransform"}
    assert names["/robot1/fix"] == names["/robot2/fix"] == {"foxglove.LocationFix"}
    for topic in ("/scene/plan", "/scene/rope_true", "/scene/litter"):
        assert names[topic] == {"foxglove.SceneUpdate"}, topic
    frames = {m.child_frame_id for _, _, m in got["/tf"]}
    assert frames == {"robot1", "robot2"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] in ("captured", "missed", "aborted", "not_started")
