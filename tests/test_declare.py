"""The generic settings reader: one declaration gives the keys, defaults, ranges, the errors and the docs."""
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
import pytest

from planner.declare import REQUIRED, explain, markdown_table, read_settings, setting
from planner.validate import InputError, Section


@dataclass(frozen=True)
class Inner:
    width: int = setting(320, "image width", unit="px", min=64, max=1920)
    enabled: bool = setting(True, "render frames")


@dataclass(frozen=True)
class Outer:
    length: float = setting(REQUIRED, "rope length L", unit="m", min=0.0, min_exclusive=True)
    yaw_rate: float = setting(math.radians(30.0), "yaw rate bound", unit="deg/s", key="yaw_rate_deg", deg=True,
                              min=0.0, max=180.0)
    mode: str = setting("water", "surface", choices=("water", "grass"))
    start: np.ndarray = setting(doc="start point", unit="m", factory=lambda: np.zeros(3))
    band: tuple[float, float] = setting((0.9, 1.1), "length band", n=2)
    tracking_max: float = setting(1.5, "tracking error bound", unit="m", key="tracking_error.max", min=0.05)
    tracking_time: float = setting(2.0, "for this long", unit="s", key="tracking_error.duration", min=0.0)
    rate: Optional[float] = setting(None, "optional rate limit", unit="m/s", min=0.0, min_exclusive=True)
    camera: Inner = setting(doc="the camera", factory=Inner)
    derived: float = 0.0                  # not a key: set by the hook

    @classmethod
    def _check(cls, values, section):
        if values["tracking_time"] > 10 * values["length"]:
            raise section.error("tracking_error.duration", "too long for this rope")
        values["derived"] = 2 * values["length"]


def read(data, path="top"):
    return read_settings(Outer, Section(data, path, "f.yaml"))


def test_defaults_units_nesting_and_hooks():
    o = read({"length": 2.8, "yaw_rate_deg": 90, "tracking_error": {"max": 0.5}, "camera": {"width": 640}})
    assert o.length == 2.8 and o.yaw_rate == pytest.approx(math.pi / 2) and o.mode == "water"
    assert o.tracking_max == 0.5 and o.tracking_time == 2.0 and o.rate is None
    assert o.band == (0.9, 1.1) and isinstance(o.band, tuple) and np.array_equal(o.start, np.zeros(3))
    assert o.camera == Inner(640, True) and o.derived == 5.6
    assert read({"length": 1.0, "rate": None}).rate is None
    assert read({"length": 1.0, "rate": 0.2, "band": [0.8, 1.2]}).band == (0.8, 1.2)


@pytest.mark.parametrize("data, message", [
    ({"length": 2.8, "mod": "water"}, "f.yaml: top.mod: unknown key (did you mean 'mode'?)"),
    ({"lenght": 2.8}, "f.yaml: top.lenght: unknown key (did you mean 'length'? it is required)"),
    ({}, "f.yaml: top.length: missing (required)"),
    ({"length": -1}, "f.yaml: top.length: must be > 0, got -1"),
    ({"length": 1, "mode": "sand"}, "f.yaml: top.mode: must be one of 'water', 'grass', got 'sand'"),
    ({"length": 1, "camera": {"widht": 3}}, "f.yaml: top.camera.widht: unknown key (did you mean 'width'?)"),
    ({"length": 1, "camera": {"width": 10}}, "f.yaml: top.camera.width: must be >= 64, got 10"),
    ({"length": 1, "tracking_error": {"mx": 1}}, "f.yaml: top.tracking_error.mx: unknown key (did you mean 'max'?)"),
    ({"length": 1, "yaw_rate_deg": 200}, "f.yaml: top.yaw_rate_deg: must be <= 180, got 200"),
    ({"length": 1, "tracking_error": {"duration": 11}}, "f.yaml: top.tracking_error.duration: too long for this rope"),
    ({"length": 1, "derived": 3}, "f.yaml: top.derived: unknown key"),
])
def test_errors_name_the_file_the_key_and_the_cause(data, message):
    with pytest.raises(InputError) as err:
        read(data)
    assert str(err.value).startswith(message), str(err.value)


def test_a_misspelt_required_key_is_named_even_without_a_declaration():
    sec = Section({"hook_refernce": {}}, "", "s.yaml")
    with pytest.raises(InputError, match=r"hook_refernce: unknown key \(did you mean 'hook_reference'\? it is required\)"):
        sec.section("hook_reference")
    # a present key that merely resembles the missing one is not taken for a typo
    with pytest.raises(InputError, match="z_min: missing"):
        Section({"z_max": 3.0}, "geofence").number("z_min")


def test_explain_documents_every_key_from_the_declaration():
    rows = {r.key: r for r in explain(Outer, "top")}
    assert list(rows) == ["top.length", "top.yaw_rate_deg", "top.mode", "top.start", "top.band",
                          "top.tracking_error.max", "top.tracking_error.duration", "top.rate", "top.camera",
                          "top.camera.width", "top.camera.enabled"]
    assert rows["top.length"].default == "required" and rows["top.length"].range == "> 0"
    assert rows["top.yaw_rate_deg"].default == "30" and rows["top.yaw_rate_deg"].unit == "deg/s"
    assert rows["top.mode"].type == "water | grass" and rows["top.rate"].type == "number or null"
    assert rows["top.start"].default == "[0, 0, 0]" and rows["top.band"].type == "list of 2 numbers"
    assert rows["top.camera.width"].range == ">= 64, <= 1920"
    table = markdown_table(list(rows.values()))
    assert table.count("\n") == len(rows) + 1 and "| `top.camera.width` | integer | `320` |" in table
