"""A live Foxglove view of a running real-time simulation: Foxglove's WebSocket server on loopback.

    view = LiveView(8765, world_origin, plan)      # Foxglove: Open connection -> ws://127.0.0.1:8765
    view.on_truth(decode_truth(payload))           # from the world's {prefix}/sim/truth
    view.close()

Served with Foxglove's SDK (`foxglove.start_server`, its own Context, so nothing else this process
logs reaches it) on the topics and frames of `mission.foxglove_scene`: /tf (world -> robot1,
robot2: the TRUE poses), /robotN/fix, /scene/rope_true, /scene/litter and /scene/plan (re-sent
every `PLAN_EVERY_S`, so a client that connects late still sees it). At most `RATE_HZ` updates a
second: the world publishes at 50 Hz and the view must not load the machine the simulation runs on.
The server binds 127.0.0.1 only.
"""
from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np

from mission import foxglove_scene as fx

RATE_HZ = 10.0
PLAN_EVERY_S = 2.0


class LiveView:
    def __init__(self, port: int, world_origin: Any, plan: Any, host: str = "127.0.0.1"):
        import foxglove
        from foxglove import channels as ch

        self.origin, self.plan = world_origin, plan
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name="litter-rope simulation", host=host, port=port, context=self.context)
        c = self.context
        self._tf = ch.FrameTransformChannel("/tf", context=c)
        self._fix = {i: ch.LocationFixChannel(f"/robot{i}/fix", context=c) for i in (1, 2)}
        self._scene = {name: ch.SceneUpdateChannel(f"/scene/{name}", context=c) for name in ("rope_true", "litter", "plan")}
        self._lock = threading.Lock()          # the truth arrives in Zenoh's thread
        self._last = -math.inf
        self._plan_at = -math.inf

    @property
    def port(self) -> int:
        return int(self.server.port)

    def on_truth(self, msg: dict) -> None:
        """One truth message (`mission.sim.world_process.decode_truth`): logged when due."""
        now = time.monotonic()
        with self._lock:
            if now - self._last < 1.0 / RATE_HZ:
                return
            self._last = now
            t = float(msg["t"])
            psi = 0.0
            pts = np.asarray(msg["rope"]["points"], float)
            if len(pts) >= 2:
                from planner.frames import psi_from_attachments
                psi = float(psi_from_attachments(pts[0], pts[-1]))
            for i in (1, 2):
                r = msg["robots"][f"robot{i}"]
                p = np.asarray(r["position"], float)
                self._tf.log(fx.frame_transform(t, fx.WORLD, f"robot{i}", p, fx.quat_yaw(float(r.get("yaw", psi)))))
                self._fix[i].log(fx.location_fix(t, f"robot{i}", p, self.origin, fx.COLORS[f"robot{i}"]))
            self._scene["rope_true"].log(fx.scene([fx.line_entity(t, "rope/true", pts, "true")]))
            self._scene["litter"].log(fx.scene([fx.sphere_entity(t, "litter", msg["litter"]["position"], 0.15,
                                                                 "litter")]))
            if now - self._plan_at >= PLAN_EVERY_S:
                self._plan_at = now
                self._scene["plan"].log(fx.scene(fx.plan_entities(t, self.plan)))

    def close(self) -> None:
        self.server.stop()
