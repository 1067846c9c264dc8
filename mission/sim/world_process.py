"""The world of the real-time simulation, as its own process: two mock PX4s coupled by the rope.

    python -m mission.sim.world_process --config RUN/world.yaml [--event 5.0:rc_switch:robot1]

runs, in real time, until SIGINT/SIGTERM:

- two `mission.sim.autopilot.MockAutopilot`s speaking MAVLink on the ports of the robot configs,
  reporting the GPS fix of the scenario's receiver (``simulation.gps.<robot>.fix``, RTK fixed for
  kind rtk), so a field config's ``gps_fix_min: rtk_float`` is rehearsed
  (``autopilot_url: udpin://HOST:PORT`` of each), each with its OWN home = EKF origin: the geodetic
  point below its start pose (as a real PX4 sets home where it boots), so the runners' world <-> NED
  conversion through two different origins is exercised (DESIGN.md §2);
- the coupling (`CoupledWorld`, pure): every physics step the catenary through both TRUE attachment
  points (`mission.sim.rope_coupling`) gives the force on each vehicle (handed to the autopilot
  threads through their external-force hooks, at most one step old — the rope is quasi-static), the
  wind (`disturbances.Wind`) acts through drag, each robot's GPS error process
  (`disturbances.Gps`) becomes its autopilot's estimator bias (the vehicle flies its estimate onto
  the setpoint; the reported position is truth + error), and the litter drifts and may be caught
  (`mission.sim.litter`);
- the TRUE world state published on Zenoh under ``{prefix}/sim/truth`` (JSON, `truth_rate_hz`,
  default 50 Hz; see `encode_truth`) for robot 1's simulated camera (`mission.sim.camera_feed`) and
  anything else that wants to watch;
- scripted faults: an RC mode switch of robot k (PX4 goes POSCTL at once, as when the pilot flips
  the switch) at plan time t — from the scenario's ``simulation.events`` and ``--event`` flags,
  timed from t0 once the orchestrator announces it on ``{prefix}/sim/control`` (JSON ``{"t0": UNIX_S}``),
  or at once on ``{"rc_switch": "robot1"}``. (A killed robot is the orchestrator's business: it kills
  that runner's process.)
- the recorded ground truth (25 Hz) as ``record`` (.npz, `RECORD_KEYS`, plus a JSON ``meta``: events,
  t0, closest approach, the physics loop's rate and lateness) for the report, rewritten every
  `CHECKPOINT_S` and at the stop, so a crash of this process loses at most the last 2 s.

World config (YAML, every key checked; relative paths against the file's folder)::

    scenario: scenario.yaml        # rope, robots, litter and the simulation: section
    plan: plan.json                # the robots start on the ground below the plan's first poses
    robots: {robot1: robot1.yaml, robot2: robot2.yaml}   # autopilot ports and world_origin from these
    link: {prefix: litter, listen: [tcp/127.0.0.1:7453], connect: [...], key_file: link.key}
    truth_rate_hz: 50
    record: world.npz

Frames: world W (x north, y west, z up, origin the RTK base = ``world_origin`` of the robot configs);
each vehicle's local NED through `mission.frames.WorldNedTransform` with its own origin. SI units.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np

from mission.frames import GeoPoint, WorldNedTransform, world_to_geodetic
from mission.sim.disturbances import Current, Gps, Wind
from mission.sim.litter import Litter
from mission.sim.rope_coupling import RopeState, attachment_point, rope_state
from mission.sim.settings import ROBOTS, Event, SimSettings, parse_event_flag, parse_simulation
from planner.validate import InputError, Section

log = logging.getLogger(__name__)

#: what the .npz record holds, per sample (N samples): name -> meaning
RECORD_KEYS = {
    "t": "wall clock [s, Unix] ()",
    "p1": "robot 1 true position [m, W] (3)", "p2": "robot 2 true position [m, W] (3)",
    "v1": "robot 1 true velocity [m/s, W] (3)", "v2": "robot 2 true velocity (3)",
    "yaw1": "robot 1 true yaw ψ [rad] ()", "yaw2": "robot 2 true yaw ()",
    "roll1": "robot 1 roll [rad] ()", "roll2": "robot 2 roll ()",
    "att1": "robot 1 true attachment point [m, W] (3)", "att2": "robot 2 attachment (3)",
    "gps_err1": "robot 1 GPS error = reported - true [m, W] (3)", "gps_err2": "robot 2 (3)",
    "hook": "rope middle point [m, W] (3)", "rope": "rope points A1 -> A2 [m, W] (n,3)",
    "tension1": "|F1| [N] ()", "tension2": "|F2| [N] ()",
    "litter": "litter position [m, W] (3)", "captured": "litter on the hooks 0/1 ()",
    "mode1": "robot 1 PX4 mode (str)", "mode2": "robot 2 PX4 mode (str)",
}
RECORD_RATE_HZ = 25.0
#: the record is rewritten this often [s], so that a crash of the world process loses at most this much
CHECKPOINT_S = 2.0


def truth_key(prefix: str) -> str:
    return f"{prefix}/sim/truth"


def control_key(prefix: str) -> str:
    return f"{prefix}/sim/control"


# -- the pure core --------------------------------------------------------------------------------
@dataclass
class VehicleTruth:
    """One vehicle's true state in W (m, m/s, rad); `body_up` the thrust axis (unit, W)."""
    position: np.ndarray
    velocity: np.ndarray
    yaw: float
    roll: float
    body_up: np.ndarray
    mode: str = ""
    armed: bool = False


class CoupledWorld:
    """Rope, wind, GPS errors and litter between two vehicles whose dynamics live elsewhere.

    `step(dt, vehicles)` takes both vehicles' TRUE states (W) and returns nothing; afterwards
    `forces[robot]` (N, W) is the rope's force on each, `wind` (m/s, W) the air velocity,
    `gps_error[robot]` (m, W) each estimator's error, `rope` the catenary and `litter` the item."""

    def __init__(self, settings: SimSettings, litter_position: np.ndarray, rope_length: float, rope_mass: float,
                 hook_length: float, attach_offset: float, rng: np.random.Generator):
        self.settings = settings
        self.L, self.m, self.z_att = float(rope_length), float(rope_mass), float(attach_offset)
        self.wind_model = Wind(settings.wind, rng)
        self.gps = {r: Gps(settings.gps[r], rng) for r in ROBOTS}
        self.current = Current(settings.current, rng)
        # several pieces as in mission.sim.world.World; `litter` is the first (the truth message's)
        self.pieces = [Litter(p, settings.litter, settings.downwash, settings.capture, self.current, hook_length,
                              floating=settings.surface == "water", released=settings.litter.release == "takeoff")
                       for p in np.atleast_2d(np.asarray(litter_position, float))]
        self.litter = self.pieces[0]
        self.t = 0.0
        self.rope: Optional[RopeState] = None
        self.forces = {r: np.zeros(3) for r in ROBOTS}
        self.attachments = {r: np.zeros(3) for r in ROBOTS}
        self.captured_at: Optional[float] = None

    @property
    def wind(self) -> np.ndarray:
        return self.wind_model.velocity

    @property
    def gps_error(self) -> dict[str, np.ndarray]:
        return {r: g.error for r, g in self.gps.items()}

    def solve_rope(self, vehicles: dict[str, VehicleTruth]) -> RopeState:
        for r in ROBOTS:
            v = vehicles[r]
            self.attachments[r] = attachment_point(v.position, v.body_up, self.z_att)
        self.rope = rope_state(self.attachments["robot1"], self.attachments["robot2"], self.L, self.m,
                               self.settings.rope)
        self.forces = {"robot1": self.rope.f1, "robot2": self.rope.f2}
        return self.rope

    def step(self, dt: float, vehicles: dict[str, VehicleTruth]) -> bool:
        """Advance the processes by dt [s] with the vehicles where they are now; True when caught now."""
        self.wind_model.step(dt)
        for g in self.gps.values():
            g.step(dt)
        rope = self.solve_rope(vehicles)
        robots = np.stack([vehicles[r].position for r in ROBOTS])
        self.current.step(dt)
        caught = any([p.step(self.t, dt, robots, self.wind, rope.points) for p in self.pieces])
        self.t += dt
        if caught and self.captured_at is None:
            self.captured_at = self.t
        return caught


def encode_truth(t: float, vehicles: dict[str, VehicleTruth], world: CoupledWorld, t0: Optional[float]) -> bytes:
    """The truth message (JSON, W frame, SI): {"t", "t0", "robots": {name: {"position", "velocity",
    "yaw", "roll", "attachment", "estimated", "mode", "armed"}}, "rope": {"points", "f1", "f2", "taut"},
    "litter": {"position", "captured"}, "wind"}. ``estimated`` is what that robot's autopilot reports."""
    rope = world.rope
    robots = {}
    for r in ROBOTS:
        v = vehicles[r]
        robots[r] = {"position": v.position.tolist(), "velocity": v.velocity.tolist(), "yaw": v.yaw,
                     "roll": v.roll, "attachment": world.attachments[r].tolist(),
                     "estimated": (v.position + world.gps_error[r]).tolist(), "mode": v.mode, "armed": v.armed}
    st = world.litter.state
    msg = {"t": t, "t0": t0, "robots": robots,
           "rope": {"points": np.round(rope.points, 5).tolist(), "f1": rope.f1.tolist(), "f2": rope.f2.tolist(),
                    "taut": bool(rope.taut)},
           "litter": {"position": np.asarray(st.position, float).tolist(), "captured": bool(st.captured)},
           "wind": world.wind.tolist()}
    return json.dumps(msg, separators=(",", ":")).encode()


def decode_truth(data: bytes) -> dict:
    """The truth message as a dict with numpy arrays for the vectors."""
    msg = json.loads(data)
    for v in msg["robots"].values():
        for k in ("position", "velocity", "attachment", "estimated"):
            v[k] = np.asarray(v[k], float)
    msg["rope"]["points"] = np.asarray(msg["rope"]["points"], float)
    msg["litter"]["position"] = np.asarray(msg["litter"]["position"], float)
    return msg


# -- configuration --------------------------------------------------------------------------------
@dataclass(frozen=True)
class WorldConfig:
    scenario: Path
    plan: Path
    robot_configs: dict[str, Path]
    link: Any                    # mission.link.settings.LinkSettings
    truth_rate_hz: float
    record: Path
    source: Path

    @classmethod
    def load(cls, path: str | Path) -> "WorldConfig":
        from mission.link.settings import LinkSettings

        path = Path(path)
        base = path.resolve().parent

        def resolve(s: Section, key: str) -> Path:
            p = Path(s.string(key)).expanduser()
            p = p if p.is_absolute() else base / p
            if key != "record" and not p.is_file():
                raise s.error(key, f"file not found: {p}")
            return p

        with Section.from_yaml(path) as s:
            scenario, plan = resolve(s, "scenario"), resolve(s, "plan")
            with s.section("robots") as r:
                robots = {name: resolve(r, name) for name in ROBOTS}
            link = LinkSettings.from_section(s.section("link"))
            rate = s.number("truth_rate_hz", 50.0, min=1.0, max=200.0)
            record = resolve(s, "record")
        return cls(scenario, plan, robots, link, rate, record, path)


# -- the shell ------------------------------------------------------------------------------------
def _port_of(url: str, key: str, source: Path) -> tuple[str, int]:
    if not url.startswith("udpin://"):
        raise InputError(f"the simulated autopilot needs a udpin://HOST:PORT url, got {url!r}", key, source)
    host, _, port = url[len("udpin://"):].rpartition(":")
    return ("127.0.0.1" if host in ("0.0.0.0", "") else host), int(port)


class WorldProcess:
    """Builds everything from a `WorldConfig`; `run(stop)` until the threading.Event is set."""

    def __init__(self, cfg: WorldConfig, extra_events: tuple[Event, ...] = ()):
        from mission.config import RobotConfig
        from mission.sim.autopilot import MockAutopilot
        from mission.sim.dynamics import VehicleParams
        from planner.plan import Plan
        from planner.scenario import load_scenario

        self.cfg = cfg
        self.scenario = load_scenario(cfg.scenario)
        self.settings = parse_simulation(self.scenario.simulation, cfg.scenario)
        self.plan = Plan.load(cfg.plan)
        robot_cfgs = {r: RobotConfig.load(p) for r, p in cfg.robot_configs.items()}
        self.base: GeoPoint = robot_cfgs["robot1"].world_origin
        if robot_cfgs["robot2"].world_origin != self.base:
            raise InputError("robot1 and robot2 configs name different world_origin", "world_origin",
                             cfg.robot_configs["robot2"])
        rng = np.random.default_rng(self.settings.seed)
        pieces = np.array(self.scenario.litter_true, float).reshape(-1, 3)
        if self.settings.litter.randomize_radius > 0:   # as the fast simulation does
            for litter in pieces:
                rad = self.settings.litter.randomize_radius * math.sqrt(rng.uniform())
                ang = rng.uniform(0, 2 * math.pi)
                litter[:2] += rad * np.array([math.cos(ang), math.sin(ang)])
        self.litter_true = pieces[0]
        litter = pieces
        rope = self.scenario.rope
        self.world = CoupledWorld(self.settings, litter, rope.length, rope.mass, rope.hook_length,
                                  rope.attach_offset, rng)
        self.events = sorted(list(self.settings.events) + list(extra_events), key=lambda e: e.at)
        self.events = [e for e in self.events if e.kind == "rc_switch"]
        self.tf: dict[str, WorldNedTransform] = {}
        self.aps: dict[str, Any] = {}
        params = VehicleParams(mass_kg=self.scenario.robots.mass, drag_coeff=self.settings.wind.drag)
        for i, r in enumerate(ROBOTS, 1):
            p0, _, yaw0 = self.plan.robot(i).sample(0.0)
            ground = np.array([p0[0], p0[1], 0.0])
            home = world_to_geodetic(ground, self.base)     # its own EKF origin, below its start pose
            self.tf[r] = WorldNedTransform(self.base, home)
            host, port = _port_of(robot_cfgs[r].autopilot_url, "autopilot_url", cfg.robot_configs[r])
            self.aps[r] = MockAutopilot(port, home, sysid=i, host=host, vehicle_params=params,
                                        yaw_ned=float(-yaw0), physics_rate_hz=self.settings.physics_rate_hz,
                                        seed=self.settings.seed + i, name=f"{r}-px4",
                                        gps_fix=self.settings.gps[r].fix)
        self._forces_ned = {r: np.zeros(3) for r in ROBOTS}
        self.t0: Optional[float] = None
        self._control: list[dict] = []
        self._control_lock = threading.Lock()
        self.rows: dict[str, list] = {k: [] for k in RECORD_KEYS}
        self.events_log: list[dict] = []
        self.late: list[float] = []              # how late each physics step started [s]
        self.steps = 0
        self._wall0: Optional[float] = None

    # -- vehicles ----------------------------------------------------------------------------------
    def truth(self, r: str) -> VehicleTruth:
        ap, tf = self.aps[r], self.tf[r]
        with ap.lock:
            s = ap.true_state()
            mode, armed = ap.mode, ap.armed
        a = np.asarray(s.thrust_accel, float)
        n = float(np.linalg.norm(a))
        up = np.array([0.0, 0.0, 1.0]) if n < 1e-6 else tf.ned_vec_to_world(a) / n
        return VehicleTruth(tf.ned_to_world(s.position), tf.ned_vec_to_world(s.velocity),
                            float(tf.yaw_ned_to_world(s.yaw)), float(s.attitude()[0]), up, mode, armed)

    def _provider(self, r: str):
        def force(_state) -> np.ndarray:
            return self._forces_ned[r]          # one reference read: set by the world loop
        return force

    def _apply(self) -> None:
        w = self.world
        for r in ROBOTS:
            tf, ap = self.tf[r], self.aps[r]
            self._forces_ned[r] = tf.world_vec_to_ned(w.forces[r])
            with ap.lock:
                model = ap.px4_vehicle.model
                model.position_bias = tf.world_vec_to_ned(w.gps_error[r])
                model.wind_velocity = tf.world_vec_to_ned(w.wind)

    # -- control -----------------------------------------------------------------------------------
    def _on_control(self, sample) -> None:
        try:
            msg = json.loads(bytes(sample.payload.to_bytes()))
        except (ValueError, AttributeError):
            log.warning("sim control: not JSON, ignored")
            return
        with self._control_lock:
            self._control.append(msg)

    def _handle_control(self, now: float) -> None:
        with self._control_lock:
            msgs, self._control = self._control, []
        for msg in msgs:
            if isinstance(msg, dict) and isinstance(msg.get("t0"), (int, float)):
                self.t0 = float(msg["t0"])
                log.info("t0 announced: plan starts in %.2f s", self.t0 - now)
        if self.t0 is not None and now >= self.t0 and not self.world.litter.released:
            for piece in self.world.pieces:         # simulation.litter.release: start
                piece.released = True
            robot = msg.get("rc_switch") if isinstance(msg, dict) else None
            if robot in ROBOTS:
                self.rc_switch(robot, now)
        while self.events and self.t0 is not None and now - self.t0 >= self.events[0].at:
            ev = self.events.pop(0)
            self.rc_switch(ev.robot, now)

    def rc_switch(self, robot: str, now: float) -> None:
        self.aps[robot].rc_mode_switch("POSCTL")
        log.warning("%s: pilot RC mode switch to POSCTL", robot)
        self.events_log.append({"t": now, "robot": robot, "what": "fault", "reason": "pilot RC switch to POSCTL"})

    # -- the loop ----------------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        import zenoh

        dt = 1.0 / self.settings.physics_rate_hz
        record_every = max(1, int(round(self.settings.physics_rate_hz / RECORD_RATE_HZ)))
        publish_every = max(1, int(round(self.settings.physics_rate_hz / self.cfg.truth_rate_hz)))
        prefix = self.cfg.link.prefix
        session = zenoh.open(self.cfg.link.to_zenoh_config())
        try:
            pub = session.declare_publisher(truth_key(prefix), congestion_control=zenoh.CongestionControl.DROP,
                                            express=True)
            sub = session.declare_subscriber(control_key(prefix), self._on_control)
            for r in ROBOTS:
                self.aps[r].set_external_force_provider(self._provider(r))
                self.aps[r].start()
            try:
                k = 0
                next_t = time.monotonic()
                last = next_t
                self._wall0 = next_t
                next_checkpoint = next_t + CHECKPOINT_S
                while not stop.is_set():
                    now_m = time.monotonic()
                    self.late.append(now_m - next_t)
                    step = min(max(now_m - last, 0.0), 0.2)     # a stalled process must not blow up the physics
                    last = now_m
                    now = time.time()
                    self._handle_control(now)
                    veh = {r: self.truth(r) for r in ROBOTS}
                    caught = self.world.step(step if k else dt, veh)
                    self._apply()
                    if caught:
                        self.events_log.append({"t": now, "robot": None, "what": "captured",
                                                "reason": "litter on the hooks"})
                        log.info("litter captured")
                    if k % publish_every == 0:
                        pub.put(encode_truth(now, veh, self.world, self.t0))
                    if k % record_every == 0 or caught:
                        self._record(now, veh)
                    for r, ap in self.aps.items():
                        if not ap.running:
                            raise RuntimeError(f"{r}: the mock autopilot thread stopped: {ap.error!r}")
                    k += 1
                    self.steps = k
                    if now_m >= next_checkpoint:
                        self.write_record()
                        next_checkpoint = now_m + CHECKPOINT_S
                    next_t += dt
                    delay = next_t - time.monotonic()
                    if delay < -0.5:
                        next_t = time.monotonic()           # far behind: skip rather than burst
                    elif delay > 0:
                        stop.wait(delay)
            finally:
                for ap in self.aps.values():
                    try:
                        ap.stop()
                    except RuntimeError as exc:
                        log.error("%s", exc)
                sub.undeclare()
                pub.undeclare()
        finally:
            session.close()
            self.write_record()

    def _record(self, now: float, veh: dict[str, VehicleTruth]) -> None:
        w, rope = self.world, self.world.rope
        st = w.litter.state
        vals = {"t": now, "hook": rope.middle, "rope": rope.points, "tension1": rope.tension[0],
                "tension2": rope.tension[1], "litter": np.asarray(st.position, float), "captured": float(st.captured)}
        for i, r in enumerate(ROBOTS, 1):
            v = veh[r]
            vals.update({f"p{i}": v.position, f"v{i}": v.velocity, f"yaw{i}": v.yaw, f"roll{i}": v.roll,
                         f"att{i}": w.attachments[r], f"gps_err{i}": w.gps_error[r], f"mode{i}": v.mode})
        for key, value in vals.items():
            self.rows[key].append(value if isinstance(value, str) else np.array(value, float, copy=True))

    def write_record(self) -> Path:
        """The ground truth as .npz (RECORD_KEYS, plus `meta`: JSON with events, t0, capture)."""
        data = {}
        for key, rows in self.rows.items():
            if key.startswith("mode"):
                data[key] = np.array(rows, dtype="U24")
            elif rows:
                data[key] = np.stack(rows)
            else:
                data[key] = np.zeros((0,))
        late = np.asarray(self.late[1:], float) * 1e3
        elapsed = time.monotonic() - self._wall0 if self._wall0 is not None else 0.0
        loop = {"steps": self.steps, "rate_hz": round(self.steps / elapsed, 2) if elapsed > 0 else None,
                "target_hz": self.settings.physics_rate_hz,
                "late_p50_ms": round(float(np.percentile(late, 50)), 3) if late.size else None,
                "late_p99_ms": round(float(np.percentile(late, 99)), 3) if late.size else None,
                "late_max_ms": round(float(late.max()), 3) if late.size else None}
        meta = {"t0": self.t0, "events": self.events_log, "litter_true": self.litter_true.tolist(),
                "world_loop": loop,
                "litter_min_distance": float(self.world.litter.min_distance),
                "homes": {r: [tf.ekf_origin.lat_deg, tf.ekf_origin.lon_deg, tf.ekf_origin.alt_m]
                          for r, tf in self.tf.items()}}
        path = self.cfg.record
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, meta=np.array(json.dumps(meta)), **data)
        tmp.replace(path)
        log.debug("ground truth (%d samples) written to %s", len(self.rows["t"]), path)
        return path


def main(argv: Optional[list[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mission.sim.world_process", description=__doc__.split("\n")[0])
    parser.add_argument("--config", required=True, help="world config (YAML, see the module docstring)")
    parser.add_argument("--event", action="append", default=[], metavar="AT:rc_switch:ROBOT",
                        help="RC switch of a robot AT s after t0 (repeatable)")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s world: %(message)s")
    stop = threading.Event()

    def on_signal(signum, _frame) -> None:
        log.info("%s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        events = tuple(parse_event_flag(e) for e in args.event)
        if any(e.kind != "rc_switch" for e in events):
            raise InputError("the world process injects rc_switch only (a kill is the orchestrator's)", "--event")
        proc = WorldProcess(WorldConfig.load(args.config), events)
    except InputError as exc:
        print(f"world: {exc}", file=sys.stderr)
        return 2
    try:
        proc.run(stop)
    except Exception:
        log.exception("the world process failed")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
