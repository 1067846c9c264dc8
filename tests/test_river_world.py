"""Rivers in the simulator: the current's profile across the channel and its eddies, litter released
at the plan's start, several pieces in one world, and the shipped river scenario."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mission.sim.disturbances import Current
from mission.sim.litter import Litter
from mission.sim.settings import (CaptureSettings, CurrentSettings, DownwashSettings, LitterSettings,
                                  parse_simulation)
from mission.sim.world import World
from planner.scenario import load_scenario
from planner.validate import InputError

ROOT = Path(__file__).resolve().parents[1]
RIVER = ROOT / "config" / "scenarios" / "river.yaml"
FAR_ROPE = np.array([[50, 0, 5.0], [50, 1, 5.0]])         # nowhere near the litter, not wet
FAR_ROBOTS = np.array([[100, 0, 2.0], [100, 1, 2.0]])     # no downwash on the litter


def _river(profile: str, **kw) -> Current:
    return Current(CurrentSettings(velocity=np.array([-0.3, 0.0, 0.0]), profile=profile,
                                   centerline=np.array([0.0, 2.0]), width=12.0, **kw), np.random.default_rng(1))


def test_the_current_across_the_channel_follows_its_profile():
    # the channel runs along x through y = 2; the flow e = -x, so e_perp (e turned +90 deg about z) = -y
    # and a point is n = 2 - y across the centreline
    uni, par, lin = _river("uniform"), _river("parabolic"), _river("linear")
    for y in (-6.0, 2.0, 5.0, 30.0):
        np.testing.assert_allclose(uni.velocity([3.0, y]), [-0.3, 0.0, 0.0])
    np.testing.assert_allclose(par.velocity([7.0, 2.0]), [-0.3, 0.0, 0.0])          # fastest mid-channel
    np.testing.assert_allclose(par.velocity([7.0, 5.0]), [-0.3 * 0.75, 0.0, 0.0])   # half-way to a bank
    for bank in (-4.0, 8.0, 20.0):                                               # still at and beyond the banks
        np.testing.assert_allclose(par.velocity([0.0, bank]), [0.0, 0.0, 0.0], atol=1e-12)
    # the shear: c0 mid-channel, 0 at one bank (n = -W/2: y = 8), 2 c0 at the other (n = +W/2: y = -4)
    np.testing.assert_allclose(lin.velocity([0.0, 2.0]), [-0.3, 0.0, 0.0])
    np.testing.assert_allclose(lin.velocity([0.0, 8.0]), [0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(lin.velocity([0.0, -4.0]), [-0.6, 0.0, 0.0])


def test_eddies_have_the_stated_std_and_stay_on_the_surface():
    cur = _river("uniform", eddy_std=0.05, eddy_time_constant=2.0)
    vs = []
    for _ in range(20000):
        cur.step(0.1)
        vs.append(cur.velocity([0.0, 0.0]))
    vs = np.array(vs)
    assert np.mean(vs[:, 0]) == pytest.approx(-0.3, abs=0.01)
    assert np.std(vs[:, :2], axis=0) == pytest.approx([0.05, 0.05], rel=0.1)
    assert np.all(vs[:, 2] == 0.0)


def test_litter_in_a_parabolic_river_drifts_at_the_local_speed():
    cur = _river("parabolic")
    mid = Litter([0, 2.0, 0], LitterSettings(), DownwashSettings(), CaptureSettings(), cur, 0.3)
    side = Litter([0, 5.0, 0], LitterSettings(), DownwashSettings(), CaptureSettings(), cur, 0.3)
    for k in range(2000):                                         # 20 s, >> the relaxation time 1.5 s
        for lit in (mid, side):
            lit.step(k * 0.01, 0.01, FAR_ROBOTS, np.zeros(3), FAR_ROPE)
    assert mid.state.velocity[0] == pytest.approx(-0.3, rel=1e-3)
    assert side.state.velocity[0] == pytest.approx(-0.225, rel=1e-3)
    assert side.state.position[1] == pytest.approx(5.0)           # a parallel flow: no drift across


def test_litter_not_released_stays_put_until_released():
    lit = Litter([1.0, 1.0, 0], LitterSettings(), DownwashSettings(), CaptureSettings(), _river("uniform"), 0.3,
                 released=False)
    for k in range(300):
        lit.step(k * 0.01, 0.01, FAR_ROBOTS, np.zeros(3), FAR_ROPE)
    np.testing.assert_allclose(lit.state.position, [1.0, 1.0, 0.0])
    lit.released = True
    for k in range(300):
        lit.step(k * 0.01, 0.01, FAR_ROBOTS, np.zeros(3), FAR_ROPE)
    assert lit.state.position[0] < 0.5


def test_a_uniform_vector_current_is_read_as_before_and_a_river_as_a_mapping():
    s = parse_simulation({"current": [0.2, -0.1, 0.7]})
    assert s.current.profile == "uniform" and s.current.velocity.tolist() == [0.2, -0.1, 0.0]
    s = parse_simulation({"current": {"velocity": [-0.3, 0.0, 0.0], "profile": "parabolic", "width": 12}})
    assert s.current.profile == "parabolic" and s.current.width == 12.0
    assert parse_simulation({}).current.velocity.tolist() == [0.0, 0.0, 0.0]
    for bad, key in (({"current": {"profile": "river"}}, "simulation.current.profile"),
                     ({"current": {"widht": 3}}, "simulation.current.widht"),
                     ({"current": [1, 2]}, "simulation.current"),
                     ({"litter": {"release": "later"}}, "simulation.litter.release")):
        with pytest.raises(InputError) as err:
            parse_simulation(bad)
        assert err.value.key == key, str(err.value)


def test_several_pieces_float_in_one_world_and_each_is_counted_when_caught():
    settings = parse_simulation({"current": [-0.3, 0.0, 0.0], "litter": {"release": "start"}})
    starts = {"robot1": np.array([10.0, 1.0, 0.0]), "robot2": np.array([10.0, -1.0, 0.0])}
    pieces = np.array([[0.0, 0.0, 0.0], [2.0, 1.0, 0.0], [4.0, -1.0, 0.0]])
    w = World(settings, starts, pieces, 2.8, 0.25, 0.3, 0.12, 2.0, np.random.default_rng(0))
    assert len(w.pieces) == 3 and w.litter is w.pieces[0] and w.caught_count == 0
    for _ in range(50):
        w.step(0.02)
    np.testing.assert_allclose([p.state.position for p in w.pieces], pieces)      # held until the start
    w.release_litter()
    for _ in range(250):
        w.step(0.02)
    moved = np.array([p.state.position for p in w.pieces]) - pieces
    assert np.all(moved[:, 0] < -1.0)                                              # 5 s downstream
    w.pieces[1].state.captured = True
    assert w.caught_count == 1


def test_the_shipped_river_has_a_current_a_stated_prior_and_a_sweep_radius():
    sc = load_scenario(RIVER)
    s = parse_simulation(sc.simulation, sc.source)
    assert np.hypot(*s.current.velocity[:2]) == pytest.approx(0.3)
    assert s.litter.release == "start" and s.litter.sweep_radius == 1.0
    assert [p.sigma for p in sc.litter] == [0.5]


# -- re-planning in the fast simulation -------------------------------------------------------------
ASIDE = ROOT / "tests" / "data" / "sim_river_aside.yaml"


@pytest.mark.slow
def test_replanned_in_flight_the_hooks_catch_what_the_offline_plan_misses():
    from mission.sim.fast import FastOptions, run_fast
    from planner.shape import plan_scenario

    sc = load_scenario(ASIDE)                    # the offline path passes 0.4 m beside the drifting litter
    plan = plan_scenario(sc)
    off = run_fast(sc, plan, options=FastOptions(replan=False))
    assert off.meta["outcome"] == "missed" and off.meta["litter_min_distance"] > 0.25
    on = run_fast(sc, plan, options=FastOptions(replan=True))
    assert on.meta["outcome"] == "captured", on.events
    (sent,) = on.meta["amendments"][:1]
    assert abs(sent["shift"][1] + 0.4) < 0.05                  # re-aimed across, onto the litter's track
    # both robots vetted it, committed with the peer's vote, and switched at the same plan time
    switched = [e for e in on.events if e["what"] == "amendment_switched"]
    assert sorted(e["robot"] for e in switched) == ["robot1", "robot2"]
    assert len({e["t"] for e in switched}) == 1
    assert on.meta["states"] == {"robot1": "finished", "robot2": "finished"}
    # the recording shows the tracked litter and the plan as pushed next to the amended one
    assert np.isfinite(on["litter_est"][on["t"] > 0.1]).all() and on["hook_ref_offline"].shape == on["hook_ref"].shape
    k = -1
    assert abs(on["hook_ref"][k, 1] - on["hook_ref_offline"][k, 1] + 0.4) < 0.05


@pytest.mark.slow
def test_several_pieces_in_one_sortie_are_counted():
    from mission.sim.fast import FastOptions, run_fast
    from planner.scenario import Scenario
    from planner.shape import plan_scenario

    d = load_scenario(ROOT / "tests" / "data" / "sim_channel_short.yaml").raw
    # two pieces on the sweep's line (y = 3 -> 5 at x = -3.6): the second one is where it ends
    d["litter"] = [{"prior": [-3.6, 5.0, 0.0]}, {"prior": [-3.6, 4.0, 0.0]}, {"prior": [0.0, 9.0, 0.0]}]
    sc = Scenario.from_dict(d, "three.yaml")
    rec = run_fast(sc, plan_scenario(sc), options=FastOptions())
    assert rec.meta["pieces"] == 3 and rec.meta["caught"] == 2          # the third floats far off the path
    assert rec.meta["outcome"] == "missed"                              # a sortie succeeds with every piece
    assert sorted(rec.meta["pieces_captured_at"]) == ["0", "1"]
    assert rec.meta["pieces_captured_at"]["1"] < rec.meta["pieces_captured_at"]["0"]   # met first on the way
    assert rec["pieces"].shape[1:] == (3, 3) and rec["caught"][-1] == 2
