"""Bad plans for the plan-rule tests, each made from a good plan dict (`litter-plan/1`) by the
mistake a careless user or a faulty tool would make, with the rule that must refuse it.

`BAD[name] = (mutate(plan_dict) -> plan_dict, rules)`: the robots must name one of `rules`
(mission/plan_rules.py's rule names; the plan file's own parser names the key for NaN and the time
base: "NaN", "t", "rate_hz"). Mutations keep every position inside the test rig's geofences unless
the fence is the point."""
from __future__ import annotations

import copy
import math

import numpy as np


def _copy(plan: dict) -> dict:
    return copy.deepcopy(plan)


def jump(plan: dict, k: int = 200, by: float = 8.0) -> dict:
    """One sample of robot 1 moved `by` m north (400 m/s at 50 Hz) -- inside the fence."""
    out = _copy(plan)
    out["robot1"]["position"][k][0] += by
    return out


def apart(plan: dict, span: float = 8.0) -> dict:
    """The robots `span` m apart on the same rope: robot 2 moved away from robot 1 along their line."""
    out = _copy(plan)
    p1, p2 = np.asarray(out["robot1"]["position"]), np.asarray(out["robot2"]["position"])
    u = (p2 - p1) / np.linalg.norm(p2 - p1, axis=1, keepdims=True)
    out["robot2"]["position"] = (p1 + span * u).tolist()
    return out


def fast_velocities(plan: dict, factor: float = 20.0) -> dict:
    out = _copy(plan)
    for r in ("robot1", "robot2"):
        out[r]["velocity"] = (np.asarray(out[r]["velocity"]) * factor).tolist()
    return out


def rope_length(plan: dict, length: float = 28.0) -> dict:
    out = _copy(plan)
    out["rope_length"] = length
    return out


def time_backwards(plan: dict, k: int = 100) -> dict:
    out = _copy(plan)
    out["t"][k], out["t"][k + 1] = out["t"][k + 1], out["t"][k]
    return out


def wrong_rate(plan: dict) -> dict:
    out = _copy(plan)
    out["rate_hz"] = plan["rate_hz"] / 2
    return out


def nan(plan: dict, k: int = 150) -> dict:
    out = _copy(plan)
    out["robot2"]["position"][k][2] = math.nan
    return out


def over_stretch(plan: dict) -> dict:
    """The robots 2.75 m apart on the 2.8 m rope (within the slack margin of taut), the rope's shape
    and hook made to agree (a = its parabola over that span is nearly flat)."""
    from planner.rope import u_from_separation

    out = apart(plan, 2.75)
    d = 2.75
    a = float(u_from_separation(d, float(plan["rope_length"]))) / d
    n = len(plan["t"])
    p1, p2 = np.asarray(out["robot1"]["position"]), np.asarray(out["robot2"]["position"])
    mid = 0.5 * (p1 + p2) - [0.0, 0.0, float(plan["attach_offset"])]
    out["hook"] = (mid - [0.0, 0.0, a * d * d / 4]).tolist()
    out["d"], out["a"] = [d] * n, [a] * n
    out["servo_reference"]["a"], out["servo_reference"]["b"] = [a] * n, [a * d] * n
    return out


def velocity_mismatch(plan: dict, dv=(0.4, 0.0, 0.0)) -> dict:
    out = _copy(plan)
    out["robot2"]["velocity"] = (np.asarray(out["robot2"]["velocity"]) + dv).tolist()
    return out


def rope_mismatch(plan: dict, length: float = 3.0) -> dict:
    """A plan for a 3.0 m rope (the robots' configs state 2.8 m)."""
    return rope_length(plan, length)


def moved(plan: dict, dx: float) -> dict:
    """The whole plan dx m north (hook and both robots)."""
    out = _copy(plan)
    for path in (out["hook"], out["robot1"]["position"], out["robot2"]["position"]):
        for p in path:
            p[0] += dx
    return out


#: the core's rule names (mission/plan_rules.py); other strings are matched in the parser's sentence
RULES = {"finite", "time", "geofence", "separation", "slack", "speed", "acceleration", "velocity", "hook",
         "rope_model", "rope"}

#: name -> (mutation, rules either robot may name: a core rule, or the plan parser's sentence)
BAD = {
    "jump": (jump, {"speed", "acceleration", "velocity"}),
    "8 m apart": (apart, {"slack", "hook"}),
    "x20 velocities": (fast_velocities, {"speed", "velocity"}),
    "rope_length 28": (rope_length, {"rope_model", "rope"}),
    "NaN": (nan, {"contains NaN or infinite values (first robot2.position[150][2]"}),
    "time backwards": (time_backwards, {"t: must increase strictly (t[101])"}),
    "wrong rate": (wrong_rate, {"samples must be 1/rate_hz"}),
    "over-stretch": (over_stretch, {"slack"}),
    "velocity mismatch": (velocity_mismatch, {"velocity"}),
    "rope mismatch": (rope_mismatch, {"rope", "rope_model"}),
}


def names_rule(reason: str, rules: set[str]) -> bool:
    """Whether a refusal sentence names one of `rules`: a core rule as "RULE at t = ..." (or "RULE: "
    for the whole plan), a parser sentence as itself."""
    for rule in rules:
        if rule in RULES:
            if reason.startswith((f"{rule} at t = ", f"{rule}: ")):
                return True
        elif rule in reason:
            return True
    return False


__all__ = ["BAD", "moved", "names_rule", "jump", "apart", "fast_velocities", "rope_length", "time_backwards",
           "wrong_rate", "nan", "over_stretch", "velocity_mismatch", "rope_mismatch"]
