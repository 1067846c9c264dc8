"""Foxglove's well-known schemas for our logs: frames, the rope, the plan, geographic fixes.

    mirror = FoxgloveMirror(robot=1, world_origin=cfg.world_origin, plan=lambda: core.plan,
                            T_body_camera=cfg.perception.T_body_camera)
    for topic, msg in mirror.on_record("telemetry", t, record): flog.log_message(topic, t, msg)

Foxglove's Plot and Raw Messages panels read our JSON channels; its 3D and Map panels need its own
schemas (https://docs.foxglove.dev/docs/visualization/message-schemas). The messages are built
with Foxglove's SDK (`foxglove.messages`, protobuf encoding, the schema carried in the file), not
hand-written schemas, so what we write is exactly what Foxglove decodes.

Topics (frame ids ``world``, ``robot1``, ``robot2``, ``robot1_camera``):

    /tf                   foxglove.FrameTransform   world -> robotN (position, yaw from telemetry
                                                    (<= 20 Hz) or truth); robot1 -> robot1_camera (the camera mount,
                                                    static: once a second)
    /robotN/fix           foxglove.LocationFix      robot N's position as WGS-84 (Map panel)
    /scene/rope_estimate  foxglove.SceneUpdate      robot 1's estimated parabola, in world (<= 10 Hz)
    /scene/rope_true      foxglove.SceneUpdate      the true rope (simulation only)
    /scene/plan           foxglove.SceneUpdate      the planned paths of both robots and the hook
    /scene/litter         foxglove.SceneUpdate      the litter (simulation only)

Frames are the project's (DESIGN.md §2, `planner.frames`): world W x north, y west, z up (right-
handed, as Foxglove expects); a robot's yaw ψ about z_W. Positions in m, times as MCAP log time.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Iterable, Optional

import numpy as np

WORLD = "world"
#: Foxglove's colours for our things (r, g, b, a in 0..1)
COLORS = {"robot1": (0.12, 0.47, 0.71, 1.0), "robot2": (1.0, 0.5, 0.05, 1.0), "hook": (0.2, 0.63, 0.17, 1.0),
          "estimate": (0.84, 0.15, 0.16, 1.0), "true": (0.1, 0.1, 0.1, 1.0), "litter": (0.9, 0.1, 0.1, 1.0),
          "litter_track": (0.58, 0.4, 0.74, 0.6)}
#: a litter track's drift is drawn as the path it predicts over this many seconds
LITTER_DRIFT_S = 2.0
#: at most this many geographic fixes per second and robot (the Map panel needs no more)
FIX_RATE_HZ = 5.0
#: robot frames at most this often (Foxglove interpolates transforms; each message costs the loop ~0.1 ms)
TF_RATE_HZ = 20.0
#: the rope estimate drawn at most this often (the camera gives 30 Hz; a Pi's loop has better to do)
ROPE_RATE_HZ = 10.0
#: the camera mount (static) re-sent this often, so a log opened anywhere has it
STATIC_RATE_HZ = 1.0


def _m():
    import foxglove.messages as m      # Foxglove's SDK (foxglove-sdk): schemas and protobuf encoding
    return m


def timestamp(t: float):
    """foxglove.Timestamp of unix time t [s]."""
    sec = math.floor(t)
    return _m().Timestamp(sec=int(sec), nsec=min(int(round((t - sec) * 1e9)), 999_999_999))


def quat_yaw(yaw: float):
    """The rotation by `yaw` [rad] about z as a foxglove.Quaternion."""
    return _m().Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def quat_matrix(R: np.ndarray):
    """A rotation matrix (3x3) as a foxglove.Quaternion."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, float)).as_quat()
    return _m().Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def frame_transform(t: float, parent: str, child: str, translation, rotation):
    m = _m()
    x, y, z = (float(v) for v in translation)
    return m.FrameTransform(timestamp=timestamp(t), parent_frame_id=parent, child_frame_id=child,
                            translation=m.Vector3(x=x, y=y, z=z), rotation=rotation)


def location_fix(t: float, frame: str, position_W, world_origin, color: Optional[tuple] = None):
    """A foxglove.LocationFix of the world point `position_W` [m] (origin: `world_origin`, a GeoPoint)."""
    from mission.frames import world_to_geodetic

    m = _m()
    g = world_to_geodetic(np.asarray(position_W, float), world_origin)
    extra = {} if color is None else {"color": m.Color(r=color[0], g=color[1], b=color[2], a=color[3])}
    return m.LocationFix(timestamp=timestamp(t), frame_id=frame, latitude=float(g.lat_deg),
                         longitude=float(g.lon_deg), altitude=float(g.alt_m), **extra)


def _color(name: str):
    r, g, b, a = COLORS[name]
    return _m().Color(r=r, g=g, b=b, a=a)


def line_entity(t: float, entity_id: str, points: np.ndarray, color: str, thickness: float = 0.03):
    """A SceneEntity in world: a line strip through `points` (N,3) [m]."""
    m = _m()
    arr = np.asarray(points, float).reshape(-1, 3)
    pts = [m.Point3(x=x, y=y, z=z) for x, y, z in arr[np.isfinite(arr).all(axis=1)].tolist()]
    line = m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip, thickness=thickness, points=pts,
                           color=_color(color))
    return m.SceneEntity(timestamp=timestamp(t), frame_id=WORLD, id=entity_id, lines=[line])


def sphere_entity(t: float, entity_id: str, center, diameter: float, color: str):
    m = _m()
    x, y, z = (float(v) for v in center)
    pose = m.Pose(position=m.Vector3(x=x, y=y, z=z), orientation=m.Quaternion(x=0, y=0, z=0, w=1))
    sphere = m.SpherePrimitive(pose=pose, size=m.Vector3(x=diameter, y=diameter, z=diameter), color=_color(color))
    return m.SceneEntity(timestamp=timestamp(t), frame_id=WORLD, id=entity_id, spheres=[sphere])


def scene(entities: Iterable[Any]):
    return _m().SceneUpdate(entities=list(entities))


def parabola_world(a: float, b: float, psi: float, a1_W, d: float, n: int = 20) -> np.ndarray:
    """The rope z = a y² + b y in frame P (origin A1, `planner.frames`) from A1 (y = 0) to A2 (y = -d),
    as (n,3) world points [m] (20 points: a smooth curve on screen)."""
    from planner.frames import parabola_to_world

    y = np.linspace(0.0, -float(d), n)
    pts_P = np.stack([np.zeros(n), y, a * y ** 2 + b * y], axis=1)
    return parabola_to_world(pts_P, np.asarray(a1_W, float), float(psi))


def _path(traj: Any, ts: np.ndarray) -> np.ndarray:
    """A trajectory's positions at times ts: interpolated in its own samples at once (a plan that
    changes in flight, an amendment, is drawn within the runner's tick), else sampled one by one."""
    t, pos = getattr(traj, "t", None), getattr(traj, "position", None)
    if t is not None and pos is not None:
        pos = np.asarray(pos, float)
        return np.stack([np.interp(ts, t, pos[:, k]) for k in range(3)], axis=1)
    return np.array([traj.sample(x)[0] for x in ts])


def plan_entities(t: float, plan: Any, samples: int = 200) -> list:
    """The plan's paths: robot 1, robot 2 and the hook, as world line strips."""
    ts = np.linspace(0.0, float(plan.duration), samples)
    out = [line_entity(t, f"plan/robot{i}", _path(plan.robot(i), ts), f"robot{i}", 0.02) for i in (1, 2)]
    hook = np.asarray(plan.hook, float)
    out.append(line_entity(t, "plan/hook", hook[:: max(1, len(hook) // samples)], "hook", 0.02))
    return out


class FoxgloveMirror:
    """Foxglove messages derived from one robot's flight-log records (`on_record`), for `FlightLog`.

    robot: 1 or 2; world_origin: the RTK base (mission.frames.GeoPoint); plan: returns the plan the
    runner holds (or None); T_body_camera: robot 1's camera mount (4x4, body -> camera), if any;
    attach_offset: z_att [m] before a plan (which carries its own) is held."""

    def __init__(self, robot: int, world_origin: Any, plan: Callable[[], Any] = lambda: None,
                 T_body_camera: Optional[np.ndarray] = None, attach_offset: float = 0.12):
        self.robot, self.origin, self._plan = int(robot), world_origin, plan
        self.frame = f"robot{self.robot}"
        self.attach_offset = float(attach_offset)
        self._camera = None                      # (translation, quaternion) of the static mount
        if T_body_camera is not None:
            T = np.asarray(T_body_camera, float)
            self._camera = (T[:3, 3].copy(), quat_matrix(T[:3, :3]))
        self._own: Optional[np.ndarray] = None
        self._peer: Optional[np.ndarray] = None
        self._plan_shown: Any = None
        self._last_fix = self._last_rope = self._last_static = self._last_tf = -math.inf

    def _z_att(self) -> float:
        plan = self._plan()
        return float(getattr(plan, "attach_offset", self.attach_offset)) if plan is not None else self.attach_offset

    def on_record(self, topic: str, t: float, record: dict) -> list[tuple[str, Any]]:
        """The Foxglove (topic, message) pairs that `record` (JSON-able, logged on `topic`) gives."""
        out: list[tuple[str, Any]] = []
        if topic == "telemetry" and _finite(record.get("position")):
            p = np.asarray(record["position"], float)
            self._own = p
            if t - self._last_tf >= 1.0 / TF_RATE_HZ:
                self._last_tf = t
                out.append(("/tf", frame_transform(t, WORLD, self.frame, p, quat_yaw(float(record.get("yaw") or 0.0)))))
            if self._camera is not None and t - self._last_static >= 1.0 / STATIC_RATE_HZ:
                self._last_static = t
                out.append(("/tf", frame_transform(t, self.frame, f"{self.frame}_camera", *self._camera)))
            if t - self._last_fix >= 1.0 / FIX_RATE_HZ:
                self._last_fix = t
                out.append((f"/{self.frame}/fix", location_fix(t, self.frame, p, self.origin, COLORS[self.frame])))
            plan = self._plan()
            if plan is not None and plan is not self._plan_shown:
                self._plan_shown = plan
                out.append(("/scene/plan", scene(plan_entities(t, plan))))
        elif topic == "litter_tracks" and isinstance(record.get("tracks"), list):
            out.append(("/scene/litter_tracks", scene(litter_track_entities(t, record["tracks"]))))
        elif topic == "peer" and _finite(record.get("position")):
            self._peer = np.asarray(record["position"], float)
        elif topic == "estimate" and record.get("ok") and self._own is not None \
                and t - self._last_rope >= 1.0 / ROPE_RATE_HZ:
            a, b, psi = (record.get(k) for k in ("a", "b", "psi"))
            if None not in (a, b, psi):
                self._last_rope = t
                z = np.array([0.0, 0.0, self._z_att()])
                a1 = self._own - z
                d = float(np.hypot(*(a1 - (self._peer - z))[:2])) if self._peer is not None else (b / a if a else 0.0)
                pts = parabola_world(float(a), float(b), float(psi), a1, d)
                out.append(("/scene/rope_estimate", scene([line_entity(t, "rope/estimate", pts, "estimate")])))
        return out


def litter_track_entities(t: float, tracks: list) -> list:
    """Robot 1's confirmed litter tracks (mission.litter_tracker records): a sphere on the water, 2σ
    across (at least 10 cm), and the drift it predicts over LITTER_DRIFT_S as a line."""
    from mission.litter_status import sigma_xy

    out = []
    for tr in tracks:
        if not tr.get("confirmed", True):
            continue
        x, y = tr["xy"]
        vx, vy = tr["v"]
        out.append(sphere_entity(t, f"litter_track/{tr['id']}", (x, y, 0.0), max(2.0 * sigma_xy(tr["cov"]), 0.1),
                                 "litter_track"))
        out.append(line_entity(t, f"litter_track/{tr['id']}/drift",
                               np.array([[x, y, 0.0], [x + LITTER_DRIFT_S * vx, y + LITTER_DRIFT_S * vy, 0.0]]),
                               "litter_track", 0.02))
    return out


def _finite(v) -> bool:
    return v is not None and len(v) == 3 and all(x is not None and math.isfinite(x) for x in v)


__all__ = ["FoxgloveMirror", "litter_track_entities", "frame_transform", "location_fix", "line_entity", "sphere_entity", "scene",
           "parabola_world", "plan_entities", "timestamp", "quat_yaw", "WORLD"]
