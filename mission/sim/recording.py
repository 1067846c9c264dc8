"""What a simulated flight leaves behind: time series of the true and planned state, and events.

World frame W for every position (m); angles in rad; forces in N. `Recorder.add` takes one sample of
named values (arrays or floats) per recorded step; `Recorder.finish` stacks them into arrays of shape
(N, ...). Events (state changes, captures, aborts) carry the time [s from the plan's start],
the robot and the reason.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: the recorded channels, what they hold and their shapes per sample
CHANNELS = {
    "t": "time since the plan's start [s] ()",
    "p1": "robot 1 true position [m] (3)", "p2": "robot 2 true position [m] (3)",
    "p1_plan": "robot 1 planned position [m] (3)", "p2_plan": "robot 2 planned position [m] (3)",
    "p1_cmd": "robot 1 commanded position = plan + correction [m] (3)",
    "p2_cmd": "robot 2 commanded position [m] (3)",
    "dp1": "robot 1 servo correction [m] (3)", "dp2": "robot 2 servo correction [m] (3)",
    "hook": "rope middle point, true [m] (3)", "hook_ref": "planned hook p_hook(t) [m] (3)",
    "a_ref": "planned a in P [1/m] ()", "b_ref": "planned b in P ()", "psi_ref": "planned yaw [rad] ()",
    "d_ref": "planned separation [m] ()",
    "a_true": "parabola fitted to the true rope, frame P [1/m] ()", "b_true": "same, b ()",
    "psi_true": "yaw of the true attachments [rad] ()", "d_true": "true horizontal separation of the attachments [m] ()",
    "a_est": "estimated a (NaN: none) ()", "b_est": "estimated b ()", "psi_est": "estimated yaw [rad] ()",
    "est_a1": "A1 used by the estimate [m] (3)",
    "tension1": "rope tension at robot 1 [N] ()", "tension2": "rope tension at robot 2 [N] ()",
    "roll1": "robot 1 roll [rad] ()", "roll2": "robot 2 roll [rad] ()",
    "separation": "distance between the robots' centres [m] ()",
    "litter": "litter position [m] (3)", "captured": "litter on the hooks (0/1) ()",
    "litter_est": "re-planning: the first litter track's position now [m] (2)",
    "hook_ref_offline": "re-planning: the hook of the plan as pushed, before amendments [m] (3)",
    "pieces": "every piece of litter's position [m] (K,3)", "caught": "pieces on the hooks ()",
    "rope": "rope points A1 -> A2 [m] (n,3)",
    "gps_err1": "robot 1 GPS error [m] (3)", "gps_err2": "robot 2 GPS error [m] (3)",
}


@dataclass
class Recording:
    data: dict[str, np.ndarray]
    events: list[dict[str, Any]] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.data[key]

    def __len__(self) -> int:
        return len(self.data["t"])


class Recorder:
    def __init__(self, meta: dict[str, Any] | None = None):
        self._rows: dict[str, list] = {}
        self.events: list[dict[str, Any]] = []
        self.meta = dict(meta or {})

    def add(self, **values: Any) -> None:
        for key, value in values.items():
            self._rows.setdefault(key, []).append(np.array(value, dtype=float, copy=True))

    def event(self, t: float, robot: str | None, what: str, reason: str = "") -> None:
        self.events.append({"t": round(float(t), 3), "robot": robot, "what": what, "reason": reason})

    def finish(self) -> Recording:
        return Recording({k: np.stack(v) for k, v in self._rows.items()}, list(self.events), dict(self.meta))
