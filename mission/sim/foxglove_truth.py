"""Foxglove's well-known schemas for a simulation's recording (sim.mcap): truth, estimate, plan, litter.

    fox = TruthScene(rec)                      # rec: mission.sim.recording.Recording
    for topic, msg in fox.sample(k, t_wall):   # sample k of the recording, at MCAP time t_wall [s]
        flog.log_message(topic, t_wall, msg)

The topics and frames of `mission.foxglove_scene` (/tf world -> robotN from the TRUE positions, with
the rope's true yaw ψ as heading; /robotN/fix when ``rec.meta["world_origin"]`` [lat°, lon°, alt m]
is known; /scene/rope_true through the true rope points; /scene/rope_estimate from robot 1's
estimate (a, b, ψ) at the GPS-estimated A1 and A2; /scene/plan: the planned paths of both robots
and the hook, once; /scene/litter). SI units, world frame W.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from mission import foxglove_scene as fx


class TruthScene:
    def __init__(self, rec: Any):
        self.rec = rec
        origin = rec.meta.get("world_origin")
        if origin is not None:
            from mission.frames import GeoPoint
            origin = GeoPoint(*(float(v) for v in origin))
        self.origin = origin
        self.attach = float(rec.meta.get("attach_offset") or 0.12)
        self._plan_done = False
        self._last_fix = -math.inf

    def sample(self, k: int, t: float) -> list[tuple[str, Any]]:
        rec, out = self.rec, []
        psi = float(rec["psi_true"][k]) if math.isfinite(float(rec["psi_true"][k])) else 0.0
        for i in (1, 2):
            p = rec[f"p{i}"][k]
            if np.all(np.isfinite(p)):
                out.append(("/tf", fx.frame_transform(t, fx.WORLD, f"robot{i}", p, fx.quat_yaw(psi))))
        if self.origin is not None and t - self._last_fix >= 1.0 / fx.FIX_RATE_HZ:
            self._last_fix = t
            for i in (1, 2):
                if np.all(np.isfinite(rec[f"p{i}"][k])):
                    out.append((f"/robot{i}/fix", fx.location_fix(t, f"robot{i}", rec[f"p{i}"][k], self.origin,
                                                                  fx.COLORS[f"robot{i}"])))
        if not self._plan_done:
            self._plan_done = True
            out.append(("/scene/plan", fx.scene([fx.line_entity(t, "plan/robot1", rec["p1_plan"], "robot1", 0.02),
                                                 fx.line_entity(t, "plan/robot2", rec["p2_plan"], "robot2", 0.02),
                                                 fx.line_entity(t, "plan/hook", rec["hook_ref"], "hook", 0.02)])))
        rope = np.asarray(rec["rope"][k], float).reshape(-1, 3)
        out.append(("/scene/rope_true", fx.scene([fx.line_entity(t, "rope/true", rope, "true")])))
        a, b, pe = (float(rec[x][k]) for x in ("a_est", "b_est", "psi_est"))
        if all(math.isfinite(v) for v in (a, b, pe)):
            a1 = rec["est_a1"][k]
            a2 = rec["p2"][k] + rec["gps_err2"][k] - np.array([0.0, 0.0, self.attach])
            d = float(np.hypot(*(a1 - a2)[:2]))
            out.append(("/scene/rope_estimate", fx.scene([fx.line_entity(t, "rope/estimate",
                                                                         fx.parabola_world(a, b, pe, a1, d), "estimate")])))
        out.append(("/scene/litter", fx.scene([fx.sphere_entity(t, "litter", rec["litter"][k], 0.15, "litter")])))
        return out
