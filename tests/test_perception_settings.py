"""PerceptionSettings from YAML: the documented example parses, errors name the dotted key."""
import math
import textwrap

import numpy as np
import pytest
import yaml

import perception.settings as ps
from perception.settings import PerceptionSettings
from planner.validate import InputError, Section


def _documented_example() -> dict:
    doc = ps.__doc__
    block = doc[doc.index("    perception:"):doc.index("\nFrames:")]
    return yaml.safe_load(textwrap.dedent(block))


def test_the_documented_example_parses_to_the_defaults():
    s = PerceptionSettings.from_section(Section(_documented_example()["perception"], "perception"))
    d = PerceptionSettings()
    for name in ("rope_length", "segmentation", "depth_min", "depth_max", "voxel_size", "gate", "weights",
                 "length_band", "kalman", "realsense", "synthetic"):
        assert getattr(s, name) == getattr(d, name), name
    np.testing.assert_allclose(s.T_body_camera, d.T_body_camera)


def test_camera_from_pan_tilt_and_from_a_matrix():
    s = PerceptionSettings.from_section(Section({"camera": {"pan_deg": 0.0, "tilt_deg": 30.0}}, "perception"))
    forward = s.T_body_camera[:3, 2]
    np.testing.assert_allclose(forward, [math.cos(math.radians(30)), 0.0, -math.sin(math.radians(30))], atol=1e-12)
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.0, -0.1]
    s = PerceptionSettings.from_section(Section({"camera": {"matrix": T.tolist()}}, "perception"))
    np.testing.assert_array_equal(s.T_body_camera, T)


@pytest.mark.parametrize("data,key,message", [
    ({"camera": {"matrix": (2 * np.eye(4)).tolist()}}, "perception.camera.matrix", "rigid transform"),
    ({"camera": {"matrix": np.eye(4).tolist(), "tilt_deg": 10}}, "perception.camera.tilt_deg", "cannot be combined"),
    ({"depth": {"min": 2.0, "max": 1.0}}, "perception.depth.max", "must be > depth.min"),
    ({"length_band": [1.1, 0.9]}, "perception.length_band", "0 < low <= 1 <= high"),
    ({"weights": {"w_d": 0}}, "perception.weights.w_d", "must be > 0"),
    ({"weights": {"a2_sigma": 0}}, "perception.weights.a2_sigma", "must be > 0"),
    ({"weights": {"depth_sigma": -0.01}}, "perception.weights.depth_sigma", "must be > 0"),
    ({"gate": {"max_roll_deg": 95}}, "perception.gate.max_roll_deg", "must be <= 89"),
    ({"segmentation": {"stride": 1.5}}, "perception.segmentation.stride", "must be an integer"),
    ({"voxel_siz": 0.01}, "perception.voxel_siz", "did you mean 'voxel_size'"),
])
def test_bad_values_name_the_key(data, key, message):
    with pytest.raises(InputError) as exc:
        PerceptionSettings.from_section(Section(data, "perception", "robot1.yaml"))
    assert exc.value.key == key and message in str(exc.value) and "robot1.yaml" in str(exc.value)


def test_from_yaml_needs_the_perception_key(tmp_path):
    p = tmp_path / "robot1.yaml"
    p.write_text("name: robot1\n")
    with pytest.raises(InputError, match="has no 'perception' key"):
        PerceptionSettings.from_yaml(p)
    p.write_text("name: robot1\nperception:\n  rope_length: 3.0\n")
    assert PerceptionSettings.from_yaml(p).rope_length == 3.0
