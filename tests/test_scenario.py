"""Scenario files: the shipped ones load; bad input is an InputError naming the file and the key."""
import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from planner.reference import ArcSpec, LineSpec, WaypointsSpec
from planner.scenario import Scenario, load_scenario
from planner.validate import InputError

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"
PAPER = ["grass_straight", "grass_semicircle", "water_channel"]


def base() -> dict:
    return yaml.safe_load((SCENARIOS / "grass_straight.yaml").read_text())


@pytest.mark.parametrize("name", PAPER)
def test_paper_scenarios_load(name):
    sc = load_scenario(SCENARIOS / f"{name}.yaml")
    assert (sc.rope.length, sc.rope.mass, sc.rope.hook_length, sc.rope.attach_offset) == (2.8, 0.25, 0.30, 0.12)
    assert (sc.weights.w, sc.weights.k_gr, sc.weights.k_pos) == (1.0, 1.0, 1.0)
    assert sc.hook_reference.start[2] == 0.0  # the hook touches the water
    assert sc.source.endswith(f"{name}.yaml")
    assert sc.raw["litter"] == sc.litter_prior.tolist()
    assert len(sc.litter) == 1 and sc.litter[0].sigma == 0.5 and sc.litter_true.tolist() == [sc.raw["litter"]]


def test_paper_scenario_contents():
    straight = load_scenario(SCENARIOS / "grass_straight.yaml")
    assert straight.litter_prior.tolist() == [-3.6, 7.0, 0.0] and straight.hook_reference.start.tolist() == [-3.6, 3.0, 0.0]
    first, second = straight.hook_reference.segments
    assert isinstance(first, LineSpec) and first.until_litter and first.velocity.tolist() == [0.0, 0.5, 0.0]
    assert second.velocity[2] == 0.1
    semi = load_scenario(SCENARIOS / "grass_semicircle.yaml")
    arc = semi.hook_reference.segments[0]
    assert isinstance(arc, ArcSpec) and arc.until_litter and arc.speed == 0.5 and arc.direction == 1
    assert semi.litter_prior.tolist() == [0.0, 4.0, 0.0] and semi.hook_reference.start.tolist() == [4.0, 0.0, 0.0]
    channel = load_scenario(SCENARIOS / "water_channel.yaml")
    assert channel.litter_prior.tolist() == [0.0, 0.0, 0.0]
    assert channel.hook_reference.segments[0].velocity.tolist() == [0.24, 0.0, 0.0]
    assert channel.hook_reference.segments[1].velocity[2] == 0.1


def _error(data, source="s.yaml") -> InputError:
    with pytest.raises(InputError) as err:
        Scenario.from_dict(data, source)
    return err.value


def test_unknown_keys_are_named_with_a_hint():
    d = base()
    d["robots"]["max_rol_deg"] = 10
    e = _error(d)
    assert e.key == "robots.max_rol_deg" and "max_roll_deg" in str(e) and "s.yaml" in str(e)
    d = base()
    d["hook_reference"]["segments"][0]["line"]["speed"] = 1
    assert _error(d).key == "hook_reference.segments[0].line.speed"
    d = base()
    d["extra"] = 1
    assert _error(d).key == "extra"


@pytest.mark.parametrize("section,key,value", [
    ("rope", "mass", -0.25), ("robots", "mass", 0.0), ("rope", "length", -1.0), ("robots", "max_roll_deg", 75),
    ("robots", "max_separation_rate", -0.1), ("weights", "w", -1.0), ("rope", "hook_length", 3.0),
    ("robots", "min_separation", "far"),
])
def test_out_of_range_values_are_named(section, key, value):
    d = base()
    d[section][key] = value
    assert _error(d).key == f"{section}.{key}"


def test_rope_shorter_than_the_minimum_separation():
    d = base()
    d["robots"]["min_separation"] = 3.0
    e = _error(d)
    assert e.key == "rope.length" and "min_separation" in e.message


@pytest.mark.parametrize("segment,key", [
    ({"line": {"velocity": [0, 1, 0], "duration": 2, "until": "litter"}}, "hook_reference.segments[0].line.duration"),
    ({"line": {"velocity": [0, 1, 0]}}, "hook_reference.segments[0].line"),
    ({"arc": {"center": [0, 0], "speed": 0.5, "angle_deg": 90, "until": "litter"}},
     "hook_reference.segments[0].arc.angle_deg"),
    ({"arc": {"center": [0, 0], "speed": 0.5}}, "hook_reference.segments[0].arc"),
    ({"line": {"velocity": [0, 1, 0], "until": "bottle"}}, "hook_reference.segments[0].line.until"),
    ({"circle": {"center": [0, 0]}}, "hook_reference.segments[0]"),
    ({"line": {"velocity": [0, 1], "duration": 1}}, "hook_reference.segments[0].line.velocity"),
    ({"arc": {"center": [0, 0], "speed": 0.5, "angle_deg": 90, "direction": "left"}}, "hook_reference.segments[0].arc.direction"),
    ({"waypoints": {"points": [[0, 1]], "speed": 0.5}}, "hook_reference.segments[0].waypoints.points[0]"),
])
def test_bad_segments_are_named(segment, key):
    d = base()
    d["hook_reference"]["segments"] = [segment]
    assert _error(d).key == key


def test_segment_kinds_and_optional_keys():
    d = base()
    d["hook_reference"]["segments"] = [
        {"arc": {"center": [0, 0, 5], "speed": 0.5, "angle_deg": 90, "direction": "cw"}},
        {"waypoints": {"points": [[1, 2, 0], [2, 2, 0]], "speed": 0.3, "until": "litter"}},
    ]
    d["robots"]["max_separation_rate"] = 0.2
    del d["robots"]["max_yaw_rate_deg"]
    sc = Scenario.from_dict(d)
    arc, wp = sc.hook_reference.segments
    assert arc.direction == -1 and arc.angle == pytest.approx(math.pi / 2) and arc.center.tolist() == [0, 0]
    assert isinstance(wp, WaypointsSpec) and wp.until_litter and wp.points.shape == (2, 3)
    assert sc.robots.max_separation_rate == 0.2 and sc.robots.max_yaw_rate_deg == 30.0
    assert sc.robots.max_roll == pytest.approx(math.radians(15))


def test_simulation_section_is_kept_raw_and_everything_is_echoed():
    d = base()
    d["simulation"] = {"wind": {"speed": 3.0, "anything": [1, 2]}, "seed": 7}
    sc = Scenario.from_dict(copy.deepcopy(d))
    assert sc.simulation == d["simulation"]
    assert sc.raw == d and sc.raw is not d
    d["simulation"] = [1, 2]
    assert _error(d).key == "simulation"
    without = base()
    without.pop("simulation", None)
    assert Scenario.from_dict(without).simulation == {}


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_scenario(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("rope: [1, 2\n")
    with pytest.raises(InputError, match="not valid YAML"):
        load_scenario(bad)


def test_arrays_are_numpy():
    sc = Scenario.from_dict(base())
    assert isinstance(sc.litter_prior, np.ndarray) and sc.litter_prior.shape == (3,)
    assert sc.litter_priors.shape == (1, 3) and sc.litter_true.shape == (1, 3)


def test_several_pieces_of_litter_each_with_prior_sigma_and_truth():
    d = base()
    d["litter"] = [{"prior": [1.0, 2.0, 0.0], "sigma": 0.3, "true": [1.5, 2.2, 0.0]}, {"prior": [3.0, 2.0, 0.0]}]
    sc = Scenario.from_dict(d)
    assert [p.sigma for p in sc.litter] == [0.3, 0.5]          # the default stated uncertainty
    assert sc.litter_priors.tolist() == [[1.0, 2.0, 0.0], [3.0, 2.0, 0.0]]
    assert sc.litter_true.tolist() == [[1.5, 2.2, 0.0], [3.0, 2.0, 0.0]]     # absent truth: the prior
    assert sc.litter_prior.tolist() == [1.0, 2.0, 0.0]           # `until: litter` aims at the first
    one = base()
    one["litter"] = {"prior": [1.0, 2.0, 0.0]}                   # a single mapping is one piece
    assert len(Scenario.from_dict(one).litter) == 1


@pytest.mark.parametrize("litter, key, match", [
    ([{"prior": [1, 2]}], "litter[0].prior", "3"),
    ([{"prior": [1, 2, 0], "sigma": -1}], "litter[0].sigma", "> 0"),
    ([{"prior": [1, 2, 0], "sigmma": 1}], "litter[0].sigmma", "did you mean 'sigma'"),
    ([{"sigma": 1}], "litter[0].prior", "missing"),
    ([], "litter", "list of"),
    ("here", "litter", "list of"),
])
def test_bad_litter_pieces_name_the_key(litter, key, match):
    d = base()
    d["litter"] = litter
    err = _error(d)
    assert err.key == key and match in str(err), str(err)


def test_max_accel_default_null_and_bad_values():
    assert Scenario.from_dict(base()).hook_reference.max_accel == 0.25
    d = base()
    d["hook_reference"]["max_accel"] = None
    assert Scenario.from_dict(d).hook_reference.max_accel is None
    d["hook_reference"]["max_accel"] = 0.4
    assert Scenario.from_dict(d).hook_reference.max_accel == 0.4
    for bad in (0.0, -1.0, "fast", [1]):
        d["hook_reference"]["max_accel"] = bad
        with pytest.raises(InputError) as err:
            Scenario.from_dict(d, "s.yaml")
        assert err.value.key == "hook_reference.max_accel" and err.value.source == "s.yaml"
