"""`mission plan`: writes a loadable plan and figures, prints a summary; bad input exits 2 and writes nothing."""
from pathlib import Path

import numpy as np
import pytest
import yaml

from mission.cli import EXIT_BAD_INPUT, EXIT_OK, main
from planner.plan import Plan

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"


@pytest.mark.slow
def test_plan_with_figures(tmp_path, capsys):
    out = tmp_path / "new" / "dir" / "plan.json"
    figs = tmp_path / "figs"
    assert main(["plan", str(SCENARIOS / "grass_semicircle.yaml"), "-o", str(out), "--plots", str(figs)]) == EXIT_OK
    plan = Plan.load(out)
    text = capsys.readouterr().out
    assert str(out) in text and f"{plan.duration:.2f} s" in text and f"{plan.d.max():.3f}" in text
    assert f"max tension {plan.tension.max():.2f} N" in text
    for name in ("trajectories.png", "timeseries.png"):
        data = (figs / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert plan.scenario["litter"] == [0.0, 4.0, 0.0]
    assert sorted(p.name for p in out.parent.iterdir()) == ["plan.json"]


@pytest.mark.parametrize("name", ["grass_straight", "water_channel"])
def test_every_paper_scenario_plans(name, tmp_path, capsys):
    out = tmp_path / "plan.json"
    assert main(["plan", str(SCENARIOS / f"{name}.yaml"), "-o", str(out)]) == EXIT_OK
    plan = Plan.load(out)
    # near the litter the planner opens the rope, far from it the robots stay at the minimum separation
    litter = np.array(plan.scenario["litter"])
    near = int(np.argmin(np.linalg.norm(plan.hook - litter, axis=1)))
    assert plan.d[near] > plan.d_min + 0.1 and plan.d[0] == pytest.approx(plan.d_min)


def _bad(tmp_path, change) -> Path:
    d = yaml.safe_load((SCENARIOS / "water_channel.yaml").read_text())
    change(d)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


@pytest.mark.parametrize("change,key", [
    (lambda d: d["robots"].update(min_height=3.0), "robots.min_separation"),
    (lambda d: d["rope"].update(mass=-0.25), "rope.mass"),
    (lambda d: d["weights"].update(kgr=1.0), "weights.kgr"),
    (lambda d: d.update(litter=[0.0, 5.0, 0.0]), "hook_reference.segments[0].line"),
])
def test_bad_input_exits_2_names_the_key_and_writes_nothing(tmp_path, capsys, change, key):
    scenario = _bad(tmp_path, change)
    out = tmp_path / "out" / "plan.json"
    figs = tmp_path / "figs"
    assert main(["plan", str(scenario), "-o", str(out), "--plots", str(figs)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert key in err and str(scenario) in err
    assert not out.exists() and not out.parent.exists() and not figs.exists()


def test_missing_scenario_file(tmp_path, capsys):
    assert main(["plan", str(tmp_path / "none.yaml"), "-o", str(tmp_path / "p.json")]) == EXIT_BAD_INPUT
    assert "file not found" in capsys.readouterr().err
