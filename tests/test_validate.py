"""Input validation: every error names the file, the key and the cause."""
import numpy as np
import pytest

from planner.validate import InputError, Section, check_array, load_yaml


def test_errors_name_file_and_dotted_key(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("robots:\n  max_roll_deg: 75\n  mass: 2.0\n")
    cfg = Section.from_yaml(f)
    robots = cfg.section("robots")
    assert robots.number("mass", min=0, min_exclusive=True) == 2.0
    with pytest.raises(InputError) as err:
        robots.number("max_roll_deg", max=60)
    assert str(err.value) == f"{f}: robots.max_roll_deg: must be <= 60, got 75"
    assert err.value.key == "robots.max_roll_deg"


def test_unknown_key_is_rejected_with_a_suggestion():
    sec = Section({"length": 2.8, "lenght": 3.0}, "rope")
    sec.number("length")
    with pytest.raises(InputError, match=r"rope\.lenght: unknown key \(did you mean 'length'\?\)"):
        sec.done()


def test_context_manager_checks_unknown_keys_only_on_success():
    with pytest.raises(InputError, match="typo: unknown key"):
        with Section({"a": 1, "typo": 2}) as sec:
            sec.number("a")
    with pytest.raises(KeyError):  # the original error is not masked by done()
        with Section({"a": 1, "typo": 2}):
            raise KeyError("x")


def test_types_ranges_and_defaults():
    sec = Section({"n": True, "x": float("nan"), "v": [1, 2], "s": 3, "i": 2.5, "none": None}, "top")
    with pytest.raises(InputError, match="top.n: must be a number"):
        sec.number("n")
    with pytest.raises(InputError, match="top.x: must be finite"):
        sec.number("x")
    with pytest.raises(InputError, match=r"top.v: must be a list of 3 numbers"):
        sec.vector("v")
    with pytest.raises(InputError, match="top.s: must be a string"):
        sec.string("s")
    with pytest.raises(InputError, match="top.i: must be an integer"):
        sec.number("i", integer=True)
    assert sec.number("none", allow_none=True) is None
    assert sec.number("absent", 1.5) == 1.5
    with pytest.raises(InputError, match="top.required: missing"):
        sec.number("required")
    with pytest.raises(InputError, match="must be one of 'a', 'b'"):
        Section({"k": "c"}).string("k", choices=["a", "b"])


def test_yaml_errors(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_yaml(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\nb: 3\n")
    with pytest.raises(InputError, match=r"bad.yaml: not valid YAML at line \d+"):
        load_yaml(bad)
    with pytest.raises(InputError, match="must be a mapping"):
        Section([1, 2], "top")


def test_check_array_shape_and_finiteness():
    assert check_array([[1, 2, 3]], (None, 3), "p").shape == (1, 3)
    with pytest.raises(InputError, match="p: must have shape Nx3, got 2x2"):
        check_array([[1, 2], [3, 4]], (None, 3), "p")
    with pytest.raises(InputError, match="p: contains NaN"):
        check_array([np.nan], (None,), "p")
