"""`mission simulate --fast`: whole missions in-process, faults, the report and the ablation."""
import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from mission.cli import main
from mission.sim.ablation import parse_sweep, run_ablation, table
from mission.sim.fast import FastOptions, run_fast
from mission.sim.settings import Event, parse_simulation
from planner.scenario import load_scenario
from planner.shape import plan_scenario

pytestmark = pytest.mark.slow  # real processes / MAVSDK / Zenoh sessions / flights

DATA = Path(__file__).parent / "data"
CHANNEL = DATA / "sim_channel_short.yaml"
GRASS = DATA / "sim_grass_short.yaml"


@pytest.fixture(scope="module")
def channel():
    sc = load_scenario(CHANNEL)
    return sc, plan_scenario(sc)


@pytest.mark.parametrize("path", [CHANNEL, GRASS], ids=["water_channel", "grass"])
def test_nominal_mission_catches_and_lifts_the_litter(path):
    sc = load_scenario(path)
    rec = run_fast(sc, plan_scenario(sc))
    assert rec.meta["outcome"] == "captured", rec.events
    assert rec.meta["states"] == {"robot1": "finished", "robot2": "finished"}
    # Caught near the place the plan said (the litter's position), then lifted with the rope.
    k = int(np.searchsorted(rec["t"], rec.meta["captured_at"]))
    assert np.linalg.norm(rec["hook_ref"][k, :2] - sc.litter_prior[:2]) < 0.6
    assert rec["litter"][-1, 2] > 0.2
    np.testing.assert_allclose(rec["litter"][-1], rec["hook"][-1], atol=1e-9)
    # The hook followed p_hook(t) (the PX4 lag makes it trail by a few tens of cm at most).
    active = (rec["t"] >= 0) & (rec["t"] <= rec.meta["plan_duration"])
    assert np.max(np.linalg.norm(rec["hook"] - rec["hook_ref"], axis=1)[active]) < 0.4


def test_grass_litter_stays_put_until_caught():
    sc = load_scenario(GRASS)
    rec = run_fast(sc, plan_scenario(sc))
    before = rec["captured"] < 0.5
    assert np.ptp(rec["litter"][before], axis=0).max() == 0.0


def test_perception_in_the_loop_with_the_synthetic_camera(channel):
    sc, plan = channel
    sim = dict(sc.simulation, camera_rate_hz=10, camera={"enabled": True, "width": 160, "height": 120})
    rec = run_fast(sc, plan, parse_simulation(sim))
    assert rec.meta["camera"] and rec.meta["outcome"] == "captured"
    ok = np.isfinite(rec["a_est"]) & (rec["t"] > 0.5)
    assert ok.sum() > 20
    # The camera estimate agrees with the rope model through the true attachment points.
    assert np.median(np.abs(rec["psi_est"][ok] - rec["psi_true"][ok])) < math.radians(3)
    assert np.median(np.abs(rec["a_est"][ok] - rec["a_true"][ok]) / rec["a_true"][ok]) < 0.15


@pytest.mark.parametrize("event, who, reason", [
    (Event(2.0, "rc_switch", "robot1"), "robot1", "left OFFBOARD for POSCTL (pilot or failsafe)"),
    (Event(2.0, "kill", "robot2"), "robot1", "peer silent"),
])
def test_pilot_switch_or_dead_robot_ends_in_a_safe_hold_with_the_reason(channel, event, who, reason):
    sc, plan = channel
    rec = run_fast(sc, plan, options=FastOptions(extra_events=(event,)))
    assert rec.meta["outcome"] == "aborted"
    stops = [e for e in rec.events if e["what"] in ("hold", "pilot") and e["robot"] == who]
    assert stops and reason in stops[0]["reason"] and stops[0]["t"] >= event.at
    # Nobody flies the plan any more: the robots stay where they stopped (PX4 HOLD / pilot POSCTL).
    k_stop = int(np.searchsorted(rec["t"], rec.meta["stopped_at"] + 0.5))
    for p in ("p1", "p2"):
        drift = np.linalg.norm(rec[p][k_stop:] - rec[p][k_stop], axis=1).max()
        assert drift < 0.3
    states = rec.meta["states"]
    assert set(states.values()) <= {"aborted", "passive", "executing"}   # the killed runner stays as it died


def test_sweep_is_reproducible_for_a_seed_and_varies_with_it(channel):
    sc, _ = channel
    a = run_ablation(sc, plan_scenario, weights=[0.0, 1.5], servo=[True], runs=2, seed=5)
    b = run_ablation(sc, plan_scenario, weights=[0.0, 1.5], servo=[True], runs=1, seed=5)
    assert b == [a[0], a[2]]               # the same seed flies the same runs, to the last number
    # run i flies seed + i (the same for every weight: common random numbers); another seed, another litter
    assert [r.seed for r in a] == [5, 6, 5, 6]
    assert a[0].litter_offset == a[2].litter_offset != a[1].litter_offset
    rows = table(a)
    assert [(r.w, r.runs) for r in rows] == [(0.0, 2), (1.5, 2)]
    assert all(r.successes + r.failures == 2 for r in rows)
    assert parse_sweep("w=0,1.0,1.5") == ("w", [0.0, 1.0, 1.5])


def test_command_writes_summary_log_and_figures(tmp_path, capsys):
    out = tmp_path / "sim"
    code = main(["simulate", str(CHANNEL), "--fast", "--out", str(out), "--no-progress"])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in ("hook_tracking", "shape_error", "correction", "min_separation", "max_roll_deg", "tension",
                "captured", "captured_at", "aborts"):
        assert key in summary
    assert summary["captured"] is True and summary["aborts"] == []
    for png in ("trajectories_3d.png", "trajectories_top.png", "shape.png", "hook.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with open(out / "sim.mcap", "rb") as f:
        topics = {ch.topic for _, ch, _ in make_reader(f).iter_messages()}
    assert {"sim/robot1", "sim/rope", "sim/litter", "robot1/setpoint", "robot2/state"} <= topics
    assert "CAPTURED" in capsys.readouterr().out


def test_command_reports_a_bad_simulation_key(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(CHANNEL.read_text().replace("duration_margin: 1.0", "duration_margin: 1.0\n  wind: {gust: 1}"))
    assert main(["simulate", str(bad), "--fast", "--no-progress"]) == 2
    assert "simulation.wind.gust" in capsys.readouterr().err


def test_fast_only_flags_are_refused_in_real_time_before_anything_starts(capsys):
    assert main(["simulate", str(CHANNEL), "--no-camera", "--no-progress"]) == 2
    assert "--fast" in capsys.readouterr().err


def test_progress_bar_draws_on_its_stream_and_ends_the_line():
    import io

    from mission.sim.report import Progress

    buf = io.StringIO()
    bar = Progress(10.0, "simulate", stream=buf, width=10)
    bar.update(10.0, "done")
    bar.close()
    text = buf.getvalue()
    assert "[##########] 100%" in text and text.endswith("\n")


def test_command_sweep_prints_the_table_and_writes_the_runs(tmp_path, capsys):
    code = main(["simulate", str(CHANNEL), "--fast", "--sweep", "w=0,1.5", "--runs", "1", "--seed", "3",
                 "--out", str(tmp_path), "--no-progress"])
    assert code == 0
    out = capsys.readouterr().out
    assert "success rate" in out and "seeds 3..3" in out
    data = json.loads((tmp_path / "ablation.json").read_text())
    assert [row["w"] for row in data["table"]] == [0.0, 1.5]
    assert all(row["successes"] + row["failures"] == row["runs"] == 1 for row in data["table"])
    assert [r["seed"] for r in data["runs"]] == [3, 3]       # common random numbers across weights
