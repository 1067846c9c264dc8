"""Write docs/foxglove/litter-rope-layout.json: the Foxglove layout for our flight logs and sim.mcap.

    .venv/bin/python scripts/make_foxglove_layout.py       # regenerate after changing a topic name

Built with Foxglove's SDK (`foxglove.layouts`) so the file is in the format Foxglove imports
(Layouts -> Import from file). Panels: the 3D scene in the world frame (both robots' frames, the
camera, the true and estimated rope, the plan, the litter: `mission.foxglove_scene` topics), the Map
(both robots' geographic fixes), robot 1's estimated a and its servo reference, the separation of
the robots in the simulation, and the state transitions of both runners.
"""
from __future__ import annotations

import sys
from pathlib import Path

import foxglove.layouts as fl

OUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove" / "litter-rope-layout.json"


def layout() -> fl.Layout:
    scene = fl.ThreeDeePanel(config=fl.ThreeDeeConfig(
        follow_tf="world",
        topics={t: {"visible": True} for t in ("/scene/rope_estimate", "/scene/rope_true", "/scene/plan",
                                               "/scene/litter")}))
    world_map = fl.MapPanel(config=fl.MapConfig(layer="satellite", zoom_level=20, follow_topic="/robot1/fix"))
    shape = fl.PlotPanel(config=fl.PlotConfig(paths=[
        fl.PlotSeries(value="estimate.a", label="robot 1: estimated a [1/m]"),
        fl.PlotSeries(value="robot1/estimate.a", label="sim: estimated a [1/m]"),
        fl.PlotSeries(value="sim/rope.a", label="sim: true a [1/m]"),
        fl.PlotSeries(value="sim/rope.a_ref", label="sim: planned a [1/m]"),
    ], show_legend=True))
    states = fl.StateTransitionsPanel(config=fl.StateTransitionsConfig(paths=[
        fl.StateTransitionsSeries(value="state.state", label="runner state"),
        fl.StateTransitionsSeries(value="robot1/state.state", label="sim: robot 1"),
        fl.StateTransitionsSeries(value="robot2/state.state", label="sim: robot 2"),
    ]))
    left = fl.SplitContainer(direction="column", items=[fl.SplitItem(proportion=2, content=scene),
                                                         fl.SplitItem(proportion=1, content=states)])
    right = fl.SplitContainer(direction="column", items=[fl.SplitItem(proportion=1, content=world_map),
                                                          fl.SplitItem(proportion=1, content=shape)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[fl.SplitItem(proportion=3, content=left),
                                                                        fl.SplitItem(proportion=2, content=right)]))


def main() -> int:
    OUT.parent.mkdir(parents=True, exist_ok=True)
    import json
    OUT.write_text(json.dumps(json.loads(layout().to_json()), indent=2) + "\n")
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
