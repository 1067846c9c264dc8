"""The replanner's settings (planner/replan.py), in a module of their own: the ground config declares
them (`replan:` in config/ground.yaml) and the ground's quick commands must not import numpy."""
from __future__ import annotations

from dataclasses import dataclass

from planner.declare import setting


@dataclass(frozen=True)
class ReplanSettings:
    """The replanner's settings (SI units)."""

    lead: float = setting(1.0, "the switch is at least this far after the observation: time for the amendment "
                               "to reach both robots and for both to check it and vote", unit="s", min=0.1, max=30.0)
    max_accel: float = setting(0.5, "peak horizontal acceleration of the re-aim added to the hook", unit="m/s²",
                               min=0.0, min_exclusive=True, max=4.0)
    settle: float = setting(1.0, "the re-aim ends this long before the predicted catch when time allows",
                            unit="s", min=0.0, max=30.0)
    min_shift: float = setting(0.05, "a smaller predicted miss is not worth an amendment", unit="m", min=0.0,
                               max=1.0)
    max_shift: float = setting(3.0, "a larger predicted miss is refused (a wrong track, or another piece)",
                               unit="m", min=0.0, min_exclusive=True, max=20.0)
    blend: float = setting(2.0, "the rope's shape moves from the current plan's to the new one over this",
                           unit="s", min=0.1, max=30.0)
    water_band: float = setting(0.03, "the catch is where the hook is this close to its lowest (the sweep "
                                      "on the water), not in the lift after it", unit="m", min=0.0, max=1.0)
    max_sigma: float = setting(1.0, "a prediction more uncertain than this (1-σ at the catch) is not acted on",
                               unit="m", min=0.0, min_exclusive=True, max=10.0)


__all__ = ["ReplanSettings"]
