"""Campaigns (mission/sim/campaign.py): a sweep's results are the same for a seed whatever the number
of workers or the engine (this machine's processes, Dask's local cluster), the Wilson interval, the
summary table and the figure, and re-planning compared with `--replan on,off`. Small N: a short river."""
from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import pytest

from mission.cli import main
from mission.sim.ablation import run_ablation, table
from mission.sim.campaign import dask_available, wilson
from planner.scenario import load_scenario
from planner.shape import plan_scenario

RIVER = Path(__file__).parent / "data" / "sim_river_short.yaml"


def _same(results) -> list[dict]:
    """The results without their wall times (which depend on the machine, nothing else may)."""
    return [{k: v for k, v in dataclasses.asdict(r).items() if k != "wall_time"} for r in results]


def test_wilson_interval_against_known_values():
    # Brown, Cai & DasGupta (2001): the Wilson interval; 0/10 and 10/10 stay inside [0, 1]
    assert wilson(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson(45, 50) == pytest.approx((0.7864, 0.9565), abs=1e-4)
    low, high = wilson(0, 0)
    assert low != low and high != high                       # NaN: no runs, no rate


@pytest.fixture(scope="module")
def one_worker():
    """Two re-planned runs of the short river on one worker (the reference the engines must match)."""
    sc = load_scenario(RIVER)
    return sc, run_ablation(sc, plan_scenario, [1.0], [True], runs=2, seed=3, replan=[True], workers=1)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_sweep_gives_the_same_results_on_one_or_two_worker_processes(one_worker):
    sc, one = one_worker
    two = run_ablation(sc, plan_scenario, [1.0], [True], runs=2, seed=3, replan=[True], workers=2)
    assert _same(one) == _same(two)
    assert [r.seed for r in one] == [3, 4] and len({r.litter_offset for r in one}) == 2   # the seed varies it


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_the_same_sweep_on_dask_local_cluster_gives_the_same_results(one_worker):
    if not dask_available():
        if os.environ.get("CI"):          # CI installs the campaign extra (Makefile setup): absent is a failure
            pytest.fail("Dask's distributed scheduler (the campaign extra) is not installed in CI")
        pytest.skip("the campaign extra (dask[distributed]) is not installed")
    sc, one = one_worker
    dask = run_ablation(sc, plan_scenario, [1.0], [True], runs=2, seed=3, replan=[True], workers=2, backend="dask")
    assert _same(one) == _same(dask)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_replan_on_off_prints_the_table_with_intervals_and_writes_the_figure(tmp_path, capsys):
    code = main(["simulate", str(RIVER), "--fast", "--replan", "on,off", "--runs", "1", "--no-progress",
                 "--out", str(tmp_path)])
    assert code == 0
    out = capsys.readouterr().out
    assert "replan" in out and "95 % CI" in out and "litter within 1 m of its prior" in out
    data = json.loads((tmp_path / "ablation.json").read_text())
    assert [(row["replan"], row["runs"]) for row in data["table"]] == [(True, 1), (False, 1)]
    assert len(data["table"][0]["ci95"]) == 2
    assert (tmp_path / "campaign.png").stat().st_size > 10_000
    assert {r["seed"] for r in data["runs"]} == {1}          # run 0 of both settings flies one world


def test_bad_campaign_flags_are_named(capsys):
    assert main(["simulate", str(RIVER), "--fast", "--replan", "on,maybe", "--runs", "2"]) == 2
    assert "--replan" in capsys.readouterr().err
    assert main(["simulate", str(RIVER), "--fast", "--replan", "on,off", "--workers", "0"]) == 2
    assert "--workers" in capsys.readouterr().err
    assert main(["simulate", str(RIVER), "--fast", "--replan", "on,off", "--dask-scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "--dask-scheduler" in capsys.readouterr().err


def test_table_counts_pieces_caught_and_the_interval():
    from mission.sim.ablation import RunResult, format_table

    rs = [RunResult(1.0, True, i, i, i < 3, "captured" if i < 3 else "missed", None, (0.0, 0.0), 0.1,
                    replan=True, caught=2 if i < 3 else 1, pieces=2) for i in range(4)]
    rows = table(rs)
    assert rows[0].successes == 3 and rows[0].caught_mean == pytest.approx(1.75)
    assert (rows[0].ci_low, rows[0].ci_high) == pytest.approx(wilson(3, 4))
    text = format_table(rows, show_replan=True)
    assert "1.75 of 2" in text and "75.0 %" in text
